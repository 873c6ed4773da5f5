"""Stable, distinct plane colours: the same plane id always gets the same colour."""

from __future__ import annotations

import colorsys

import numpy as np

_GOLDEN = 0.618033988749895


def plane_colors(n: int) -> np.ndarray:
    """(n, 3) float RGB in [0, 1]; hues stepped by the golden ratio so neighbours in id differ."""
    out = np.empty((n, 3), dtype=np.float64)
    for i in range(n):  # n is the number of planes (≤ a few hundred), not vertices
        hue = (0.11 + i * _GOLDEN) % 1.0
        sat = 0.55 + 0.25 * ((i // 7) % 2)
        val = 0.95 - 0.2 * ((i // 3) % 2)
        out[i] = colorsys.hsv_to_rgb(hue, sat, val)
    return out
