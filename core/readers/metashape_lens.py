"""Metashape's frame-camera lens model, as its manual's camera-model appendix defines it, as a
remap from the undistorted pinhole image to the source image.

With ``x, y`` a ray's pinhole coordinates (``X/Z, Y/Z``) and ``r^2 = x^2 + y^2``::

    x' = x (1 + K1 r^2 + K2 r^4 + K3 r^6 + K4 r^8) + P1 (r^2 + 2 x^2) + 2 P2 x y
    y' = y (1 + K1 r^2 + K2 r^4 + K3 r^6 + K4 r^8) + P2 (r^2 + 2 y^2) + 2 P1 x y
    u  = cx + x' (f + B1) + y' B2,   v = cy + y' f

OpenCV has no r^8 term and no skew in its distortion model, so this one is remapped here (in row
chunks, so that a 50-megapixel photo stays within a few hundred megabytes). The pinhole it maps
to has the same K without the skew: ``[[f + B1, 0, cx], [0, f, cy]]``.
"""

from __future__ import annotations

import numpy as np

_ROWS = 256  # rows per chunk: 256 x 8000 px x ~10 float32 temporaries = 80 MB


def metashape_maps(K: np.ndarray, size: tuple[int, int], coefficients) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """(map_x, map_y) float32 (h, w) for ``cv2.remap``: where each pixel of the pinhole image
    with intrinsics ``K`` lies in the source. ``coefficients`` = (B2, K1, K2, K3, K4, P1, P2)."""
    b2, k1, k2, k3, k4, p1, p2 = (float(c) for c in coefficients)
    w, h = size
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    map_x = np.empty((h, w), np.float32)
    map_y = np.empty((h, w), np.float32)
    x = ((np.arange(w, dtype=np.float64) - cx) / fx)[None, :]
    for top in range(0, h, _ROWS):
        y = ((np.arange(top, min(top + _ROWS, h), dtype=np.float64) - cy) / fy)[:, None]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
        xd = x * radial + p1 * (r2 + 2 * x * x) + 2 * p2 * x * y
        yd = y * radial + p2 * (r2 + 2 * y * y) + 2 * p1 * x * y
        map_x[top:top + len(y)] = cx + xd * fx + yd * b2
        map_y[top:top + len(y)] = cy + yd * fy
    return map_x, map_y
