"""TSDF fusion of keyframe depth, with optional per-voxel feature channels (tsdf.py), and the
marching-cubes mesh of the fused volume (meshing.py)."""
