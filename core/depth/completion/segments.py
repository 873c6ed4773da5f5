"""Colour-only 2-D plane segments of a keyframe, for the planar completion.

The training-free segmentation (core/cues/training_free.py) is called on a flat depth map: every
union of regions then fits one plane, so regions merge by colour and texture alone, which is all
a textureless wall offers. Its third phase (regions that share no border) is off: without depth
it would join any two walls of one colour; and its colour test is stricter (``segment_*`` in
:class:`.params.CompletionParams`). It runs at ``segment_width`` and the labels are
resized back (nearest), since superpixels need no more detail than that.
"""

from __future__ import annotations

import cv2
import numpy as np

from ...capture import scale_intrinsics
from ...cues.training_free import TrainingFreeParams, segment_planes
from .params import CompletionParams

FLAT_DEPTH = 2.0  # metres; any constant gives the same segments


def colour_segments(color: np.ndarray, K: np.ndarray, params: CompletionParams) -> np.ndarray:
    """(H, W) int32 segment labels (0..S-1, all pixels) of ``color`` (H, W, 3) from colour alone."""
    h, w = color.shape[:2]
    width = params.segment_width
    small_size = (min(width, w), max(1, round(h * min(width, w) / w)))
    small = cv2.resize(color, small_size, interpolation=cv2.INTER_AREA) if small_size != (w, h) \
        else color
    K_small = scale_intrinsics(K, (w, h), small_size)
    flat = np.full(small.shape[:2], FLAT_DEPTH, np.float32)
    seg_params = TrainingFreeParams(
        far_color_tol=0.0, n_segments=params.segment_superpixels,
        color_tol=params.segment_color_tol, color_texture=params.segment_color_texture,
        min_area=params.segment_min_area)
    labels = segment_planes(small, flat, K_small, seg_params)
    if small_size != (w, h):
        labels = cv2.resize(labels, (w, h), interpolation=cv2.INTER_NEAREST)
    return labels.astype(np.int32)
