"""Keyframe selection by pose change.

A frame becomes a keyframe when, against the last keyframe, the camera has moved at least
``min_translation`` metres or turned at least ``min_rotation_deg`` degrees. The defaults (10 cm,
10 degrees) give roughly the keyframe density the paper's ScanNet keyframes have (one per ~10 cm).
The first frame is always a keyframe.
"""

from __future__ import annotations

import numpy as np

from .errors import EmptyResultError

MIN_TRANSLATION_M = 0.10
MIN_ROTATION_DEG = 10.0


def select_keyframes(poses: np.ndarray, min_translation: float = MIN_TRANSLATION_M,
                     min_rotation_deg: float = MIN_ROTATION_DEG, max_keyframes: int = 0
                     ) -> list[int]:
    """Indices of keyframes among ``poses`` (N, 4, 4) camera-to-world.

    The scan is sequential by nature (each decision depends on the last keyframe), so it is a loop
    over frames, each step vectorised; N is the number of frames, not pixels or vertices.
    With ``max_keyframes`` (0: no limit) the selection is thinned evenly to at most that many.
    """
    if len(poses) == 0:
        raise EmptyResultError("the capture has no frames")
    cos_min = np.cos(np.deg2rad(min_rotation_deg))
    keep = [0]
    last = poses[0]
    for i in range(1, len(poses)):
        moved = np.linalg.norm(poses[i, :3, 3] - last[:3, 3])
        # Angle between the two rotations: trace(R1^T R2) = 1 + 2 cos(theta).
        cos_theta = (np.trace(last[:3, :3].T @ poses[i, :3, :3]) - 1.0) / 2.0
        if moved >= min_translation or cos_theta <= cos_min:
            keep.append(i)
            last = poses[i]
    if max_keyframes and len(keep) > max_keyframes:
        pick = np.linspace(0, len(keep) - 1, max_keyframes).round().astype(int)
        keep = [keep[i] for i in np.unique(pick)]
    return keep
