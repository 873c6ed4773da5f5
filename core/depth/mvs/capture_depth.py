"""Multi-view stereo depth for the keyframes of a :class:`core.capture.Capture`."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ...capture import Capture, scale_intrinsics
from ...errors import EmptyResultError
from ...imageio import fit_width, load_color
from .params import MVSParams
from .stereo import StereoResult, stereo_depths, to_grey


def capture_mvs(capture: Capture, keep: list[int], width: int, device: str = "cpu",
                memory_budget_bytes: int | None = None,
                progress: Callable[[float, str], None] | None = None
                ) -> tuple[StereoResult, np.ndarray, tuple[int, int]]:
    """MVS depth of the frames ``keep`` of ``capture`` (sources from all its frames) at
    ``width``: (result, (K, 3, 3) keyframe intrinsics at that size, (w, h))."""
    if len(capture.frames) < 2:
        raise EmptyResultError(f"{capture.root}: multi-view stereo needs at least two frames")
    size = fit_width(capture.frames[0].color_size, width)  # the colour images' aspect ratio
    Ks = np.stack([scale_intrinsics(f.K, f.color_size, size) for f in capture.frames])
    params = MVSParams(memory_budget_bytes=memory_budget_bytes)
    names = [capture.frames[i].name for i in keep]
    result = stereo_depths(lambda i: to_grey(load_color(capture.frames[i], size)), Ks,
                           capture.poses(), size, keep, params, device, progress, names)
    check_confident(result, capture.root, params)
    return result, Ks[keep], size


def check_confident(result: StereoResult, root, params: MVSParams) -> None:
    """EmptyResultError naming why when no keyframe has confident stereo depth: a capture without
    texture, or whose cameras do not move (no source frame at ``min_baseline``)."""
    R = len(result.mask)
    empty = int((~result.mask.reshape(R, -1).any(1)).sum())
    if empty < R:
        return
    no_source = sum(len(s) == 0 for s in result.sources)
    if no_source == R:
        why = (f"no frame is at least {params.min_baseline * 100:.0f} cm from any keyframe with "
               "an overlapping view (the camera does not move: stereo needs a baseline)")
    elif no_source:
        why = (f"{no_source} have no source frame with a baseline, and the rest too little "
               "texture to match, or poses that do not match the images")
    else:
        why = ("the images have too little texture to match, or the poses do not match the "
               "images")
    raise EmptyResultError(f"{root}: no confident depth in {empty} of {R} keyframes: {why}")
