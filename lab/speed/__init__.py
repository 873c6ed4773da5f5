"""``python -m lab speed``: the product's stages timed against the tools a user would pick
instead (Open3D), on the same inputs in one run.

- timing.py: medians of repeated runs after a warm-up; peak memory of a process (VmHWM);
- inputs.py: evenly spaced frames of a capture, preloaded; the files handed to the peer;
- peer.py / open3d_peer.py: the Open3D side, run by another interpreter (``--peer-python``;
  Open3D is a benchmark-only extra, never a dependency of the product);
- stages.py: the product's stages, one timed call each;
- quality.py: VOI / RI / SC of per-vertex labels against a benchmark scene's ground truth;
- scaling.py: one fresh process per (capture, keyframes, voxel size): time and peak memory;
- plot.py, report.py: the scaling plot (OpenCV) and the markdown tables; cli.py wires them.
"""
