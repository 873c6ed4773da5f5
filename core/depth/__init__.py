"""Per-keyframe depth: the capture's sensor depth (sensor.py) or multi-view stereo from the colour
images (mvs/), at the working resolution (keyframes.py)."""
