"""A merged plane's image resampled from its parts' (core/texture/resample.py): two parts of one
floor on charts of their own (other origins, other texel sizes), painted with a known colour of
world position, give the merged chart that colour wherever a part covers it."""

from __future__ import annotations

import numpy as np

from core.texture.resample import MAX_SIDE, merged_chart, resample_parts


def paint(points: np.ndarray) -> np.ndarray:
    x, y = points[..., 0], points[..., 1]
    return np.stack([0.5 + 0.4 * np.sin(x / 0.3), 0.5 + 0.4 * np.cos(y / 0.4),
                     0.2 + 0.1 * x], axis=-1)


def centres(chart: dict) -> np.ndarray:
    """(height, width, 3) world centres of a chart's texels, in UV-row order."""
    w, h = chart["size"]
    s = (np.arange(w) + 0.5) * chart["texel"]
    t = (np.arange(h) + 0.5) * chart["texel"]
    return (np.asarray(chart["origin"]) + s[None, :, None] * np.asarray(chart["u_axis"])
            + t[:, None, None] * np.asarray(chart["v_axis"]))


def painted(chart: dict, alpha: float = 1.0) -> np.ndarray:
    p = centres(chart)
    return np.concatenate([paint(p), np.full(p.shape[:2] + (1,), alpha)], axis=2).astype(
        np.float32)


FLOOR = (np.array([0.0, 0.0, 1.0]), -0.0)  # z = 0


def box(x0, x1, y0, y1) -> np.ndarray:
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], np.float64)


def test_parts_on_their_own_grids_give_the_merged_plane_their_colour():
    left = merged_chart(*FLOOR, box(0, 2, 0, 3), texel=0.02, margin=0.1)
    right = merged_chart(*FLOOR, box(2, 4.5, 0.5, 3), texel=0.013, margin=0.1)
    merged = merged_chart(*FLOOR, np.concatenate([box(0, 2, 0, 3), box(2, 4.5, 0.5, 3)]),
                          texel=0.01, margin=0.1)
    image = resample_parts([(left, painted(left)), (right, painted(right))], merged)
    w, h = merged["size"]
    assert image.shape == (h, w, 4)
    p = centres(merged)
    inside = (((p[..., 0] > 0.05) & (p[..., 0] < 1.95) & (p[..., 1] > 0.05)
               & (p[..., 1] < 2.95)) | ((p[..., 0] > 2.05) & (p[..., 0] < 4.45)
                                         & (p[..., 1] > 0.55) & (p[..., 1] < 2.95)))
    assert inside.sum() > 50_000
    err = np.abs(image[..., :3] - paint(p))[inside]
    assert err.max() < 2e-3  # bilinear on a smooth paint
    assert (image[..., 3][inside] == 1).all()
    nobody = (p[..., 0] > 2.2) & (p[..., 1] < 0.3)  # beyond both parts and their margins
    assert nobody.any() and (image[..., 3][nobody] == 0).all()


def test_seen_texels_outweigh_filled_ones_where_parts_overlap():
    pts = box(0, 1, 0, 1)
    a = merged_chart(*FLOOR, pts, texel=0.02, margin=0.0)
    b = merged_chart(*FLOOR, pts, texel=0.03, margin=0.0)
    filled = np.zeros(tuple(a["size"][::-1]) + (4,), np.float32)
    filled[..., 0], filled[..., 3] = 1.0, 254 / 255  # red, filled from neighbours
    seen = np.zeros(tuple(b["size"][::-1]) + (4,), np.float32)
    seen[..., 2], seen[..., 3] = 1.0, 1.0  # blue, seen by a view
    image = resample_parts([(a, filled), (b, seen)], merged_chart(*FLOOR, pts, 0.01, 0.0))
    core = image[10:-10, 10:-10]
    assert (core[..., 2] > 0.98).all() and (core[..., 0] < 0.02).all()
    assert (core[..., 3] == 1).all()


def test_a_merged_plane_too_large_for_the_side_limit_gets_larger_texels():
    chart = merged_chart(*FLOOR, box(0, 100, 0, 10), texel=0.01, margin=0.15)
    assert max(chart["size"]) <= MAX_SIDE
    assert chart["texel"] > 0.01
    covered = np.asarray(chart["size"]) * chart["texel"]
    assert covered[0] >= 100.3 and covered[1] >= 10.3  # the plane and its margins
