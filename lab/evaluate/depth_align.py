"""How far a capture's depth images sit from its colour images: the edge misalignment.

RedKitchen's depth and colour come from two unregistered sensors. The shift that best lines the
depth map's discontinuities up with the colour image's edges (searched over whole-pixel shifts)
measures that; :func:`shift_error` then gives the depth error such a shift alone causes (the
sensor depth against itself, shifted), a floor for any colour-based depth scored against it.
"""

from __future__ import annotations

import cv2
import numpy as np

from .depth import depth_metrics


def edge_maps(grey: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(colour gradient magnitude, depth discontinuities) as float32 maps of one frame."""
    g = cv2.GaussianBlur(grey.astype(np.float32), (3, 3), 0)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    logd = np.log(np.where(depth > 0, depth, np.nan))
    jump = np.hypot(cv2.Sobel(logd, cv2.CV_32F, 1, 0), cv2.Sobel(logd, cv2.CV_32F, 0, 1))
    edges = np.nan_to_num(jump, nan=0.0) > 0.2  # > ~5% depth change per pixel
    return mag, edges.astype(np.float32)


def best_shift(greys: np.ndarray, depths: np.ndarray,
               radius: int = 8) -> tuple[tuple[int, int], np.ndarray]:
    """The (dx, dy) shift of the depth images that maximises the colour edge strength summed over
    their discontinuities, over all frames; and the (2r+1, 2r+1) score map (rows dy, cols dx)."""
    score = np.zeros((2 * radius + 1, 2 * radius + 1))
    for g, d in zip(greys, depths):  # one frame per step; the shifts are one correlation
        mag, edges = edge_maps(g, d)
        pad = cv2.copyMakeBorder(mag, radius, radius, radius, radius, cv2.BORDER_CONSTANT, value=0)
        score += cv2.matchTemplate(pad, edges, cv2.TM_CCORR)  # score[dy+r, dx+r]
    dy, dx = np.unravel_index(np.argmax(score), score.shape)
    return (int(dx - radius), int(dy - radius)), score


def shift_depth(depth: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """``depth`` moved by (dx, dy) pixels, 0 where nothing moves in."""
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(depth, M, depth.shape[::-1], flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def shift_error(depths: np.ndarray, dx: int, dy: int, max_depth: float = 5.0) -> dict:
    """Metrics of the depth images shifted by (dx, dy) against themselves unshifted."""
    shifted = np.stack([shift_depth(d, dx, dy) for d in depths])
    return depth_metrics(shifted, shifted > 0, depths, max_depth)
