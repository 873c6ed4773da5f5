"""Per-pixel TSDF weights for stereo depth (#15; docs/METHOD.md, Fusion).

Two factors, multiplied: the pixel's source (a completed pixel weighs ``completed_weight``
against a stereo pixel's 1), and its depth. A plane-sweep stereo's depth error grows with the
square of the depth (a fixed disparity error at a fixed baseline), so where near and far views
of one surface disagree, the near ones should decide: a pixel beyond ``ref_depth`` weighs
``(ref_depth / z) ** DEPTH_POWER``, at least ``MIN_DEPTH_WEIGHT`` (a surface that only far views
see still fuses). Sensor depth is not weighted (the pipeline passes no weights).
"""

from __future__ import annotations

import numpy as np

from ..depth.completion.params import COMPLETED

DEPTH_POWER = 2.0
MIN_DEPTH_WEIGHT = 0.05


def depth_factor(depth: np.ndarray, ref_depth: float) -> np.ndarray:
    """(H, W) float32 ``clip((ref_depth / depth) ** DEPTH_POWER, MIN_DEPTH_WEIGHT, 1)``; 1
    everywhere when ``ref_depth`` is 0 (off)."""
    if ref_depth <= 0:
        return np.ones(depth.shape, np.float32)
    z = np.maximum(depth.astype(np.float32), np.float32(1e-3))
    return np.clip((np.float32(ref_depth) / z) ** DEPTH_POWER, MIN_DEPTH_WEIGHT,
                   1.0).astype(np.float32)


def stereo_weights(depths: np.ndarray, source: np.ndarray, completed_weight: float,
                   ref_depth: float) -> list[np.ndarray] | None:
    """Each keyframe's (H, W) float32 TSDF weights from its stereo ``depths`` and per-pixel
    ``source`` (module doc); None when every pixel would weigh 1 (fuse without weights)."""
    if completed_weight == 1.0 and ref_depth <= 0:
        return None
    out = []
    for d, s in zip(depths, source):
        w = np.where(s == COMPLETED, np.float32(completed_weight), np.float32(1.0))
        out.append((w * depth_factor(d, ref_depth)).astype(np.float32))
    return out
