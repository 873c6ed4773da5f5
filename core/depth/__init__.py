"""Per-keyframe depth: the capture's sensor depth (sensor.py) or multi-view stereo from the colour
images (mvs/), at the working resolution (keyframes.py)."""

# Depth readings farther than this are ignored: the one default of `--max-depth` (core/config.py)
# and of the stages that take a max depth (fusion, the MLP's training pixels, the online mode).
MAX_DEPTH_M = 5.0
