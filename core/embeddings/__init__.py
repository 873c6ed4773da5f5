"""Plane embeddings in 3-D: the per-scene MLP (mlp.py) and the AirPlanes method's wiring of 2-D
cues into it, or into fused TSDF channels (airplanes.py)."""
