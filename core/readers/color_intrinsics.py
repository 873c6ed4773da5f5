"""A capture with its colour camera's intrinsics replaced (``--color-intrinsics``).

Some captures store the depth camera's intrinsics for both images: 7-Scenes gives the Kinect v1
depth camera's fx = fy = 585 for the colour images too, whose focal length is about 525 px
(README, Use, Colour images only). Multi-view stereo from such colour images is biased, and colour
is put on the sensor depth at the wrong place. The override sets the colour intrinsics and keeps
the depth images' own (their old K, scaled to their size), so the sensor depth is still
unprojected with the depth camera's intrinsics and colour is warped into its pixels
(:func:`core.depth.sensor.load_color_for_depth`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..capture import Capture, scale_intrinsics, validate_intrinsics
from ..config import parse_color_intrinsics
from ..errors import CaptureError


def with_color_intrinsics(capture: Capture, text: str) -> Capture:
    """``capture`` with every frame's colour intrinsics set to ``text`` ("FX,FY,CX,CY", pixels
    of the full-size colour images; empty: unchanged), its depth intrinsics kept."""
    try:
        given = parse_color_intrinsics(text)
    except ValueError as exc:
        raise CaptureError(str(exc)) from None
    if given is None:
        return capture
    fx, fy, cx, cy = given
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    frames = []
    for f in capture.frames:
        validate_intrinsics(K, f.color_size, f"--color-intrinsics {text} (frame {f.name}, "
                                             f"{f.color_size[0]}x{f.color_size[1]})")
        depth_K, depth_size = f.depth_K, f.depth_size
        if f.depth_path is not None and depth_K is None:  # depth shared the colour K: keep it
            depth_size = depth_size or f.color_size
            depth_K = scale_intrinsics(f.K, f.color_size, depth_size)
        frames.append(replace(f, K=K.copy(), depth_K=depth_K, depth_size=depth_size))
    if not frames:
        raise CaptureError(f"{capture.root}: no frames to set --color-intrinsics on")
    return replace(capture, frames=frames, metadata={
        **capture.metadata, "color_intrinsics": [fx, fy, cx, cy]})
