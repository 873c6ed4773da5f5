"""Multi-view stereo depth for the keyframes of a :class:`core.capture.Capture`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..capture import Capture, scale_intrinsics
from ..cues.base import cue_size
from ..errors import EmptyResultError
from ..images import load_color
from .params import MVSParams
from .stereo import StereoResult, stereo_depths, to_grey


def depth_range(capture: Capture) -> tuple[float, float]:
    """The sweep's depth range: the capture's ``metadata["depth_range"]`` (metres, after
    scaling) when a reader knows it, else NOTES.md's 0.25-5 m."""
    known = capture.metadata.get("depth_range")
    if known is not None:
        lo, hi = (float(x) for x in known)
        scale = float(capture.metadata.get("scale_applied", 1.0))
        return lo * scale, hi * scale
    p = MVSParams()
    return p.min_depth, p.max_depth


def capture_mvs(capture: Capture, keep: list[int], width: int, device: str = "cpu",
                memory_budget_bytes: int | None = None,
                progress: Callable[[float, str], None] | None = None
                ) -> tuple[StereoResult, np.ndarray, tuple[int, int]]:
    """MVS depth of the frames ``keep`` of ``capture`` (sources from all its frames) at
    ``width``: (result, (K, 3, 3) keyframe intrinsics at that size, (w, h))."""
    if len(capture.frames) < 2:
        raise EmptyResultError(f"{capture.root}: multi-view stereo needs at least two frames")
    size = cue_size(capture.frames[0].color_size, width)  # the colour images' aspect ratio
    Ks = np.stack([scale_intrinsics(f.K, f.color_size, size) for f in capture.frames])
    lo, hi = depth_range(capture)
    params = MVSParams(min_depth=lo, max_depth=hi, memory_budget_bytes=memory_budget_bytes)
    names = [capture.frames[i].name for i in keep]
    result = stereo_depths(lambda i: to_grey(load_color(capture.frames[i], size)), Ks,
                           capture.poses(), size, keep, params, device, progress, names)
    if not result.mask.any():
        raise EmptyResultError(
            f"{capture.root}: multi-view stereo found no reliable depth in {len(keep)} keyframes "
            "(too little texture or camera motion, or poses that do not match the images)")
    return result, Ks[keep], size
