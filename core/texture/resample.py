"""One image for a merged plane, resampled from its parts' images (numpy only: Blender uses it).

Merge Planes fits one plane to several; each part's image lies on its own chart (its own plane
basis and grid). The merged plane gets a chart of its own, in its basis like a baked one
(:func:`merged_chart`), and every texel takes the colour of the parts' images at its centre
(:func:`resample_parts`): a part's chart maps any point to its UVs, so the texel's point needs no
projection onto the part's plane. Where parts overlap (their baked margins), texels a view saw
outweigh filled ones, and the parts are averaged by those weights.

Images here are (height, width, 4) float32 0..1 in UV-row order: row 0 is V = 0, the image's
bottom (Blender's ``Image.pixels``; a PNG read top row first is flipped).
"""

from __future__ import annotations

import math

import numpy as np

from ..polygons.outline import plane_basis

MARGIN = 0.15  # metres baked beyond a plane's triangles (BakeParams.margin)
MAX_SIDE = 8192  # texels per image side (BakeParams.max_side)
SEEN_ALPHA = 254.5 / 255  # alpha above this: a texel a view saw (255), below: filled (254)
ROWS = 256  # texel rows resampled at a time (bounds the scratch memory)


def merged_chart(normal, offset: float, points: np.ndarray, texel: float,
                 margin: float = MARGIN, max_side: int = MAX_SIDE) -> dict:
    """The chart (textures.json's fields: origin, u_axis, v_axis, size, texel) of the plane
    ``normal . x + offset = 0`` over ``points`` (N, 3) on it, plus ``margin``; the texel grows
    where the plane would need more than ``max_side`` texels a side."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    u, v = plane_basis(n)
    base = -float(offset) * n
    st = (np.asarray(points, np.float64).reshape(-1, 3) - base) @ np.stack([u, v], axis=1)
    span = st.max(axis=0) - st.min(axis=0) + 2 * margin
    texel = max(float(texel), float(span.max()) / (max_side - 5))  # 4 texels of padding
    lo = st.min(axis=0) - (margin + 2 * texel)
    width, height = (max(1, int(math.ceil(x))) for x in span / texel + 4)
    origin = base + lo[0] * u + lo[1] * v
    return {"origin": origin.tolist(), "u_axis": u.tolist(), "v_axis": v.tolist(),
            "normal": n.tolist(), "offset": float(offset), "size": [width, height],
            "texel": texel}


def resample_parts(parts: list[tuple[dict, np.ndarray]], chart: dict) -> np.ndarray:
    """The merged chart's image (height, width, 4) float32 from ``parts`` ((chart, image) each,
    images in UV-row order): per texel the parts' bilinear samples at its centre, weighted by
    their alpha and 100 times more where the part's nearest texel was seen."""
    width, height = chart["size"]
    out = np.zeros((height, width, 4), np.float32)
    origin = np.asarray(chart["origin"], np.float64)
    u_axis, v_axis = (np.asarray(chart[k], np.float64) for k in ("u_axis", "v_axis"))
    s = (np.arange(width) + 0.5) * chart["texel"]
    for r0 in range(0, height, ROWS):
        t = (np.arange(r0, min(height, r0 + ROWS)) + 0.5) * chart["texel"]
        points = (origin + s[None, :, None] * u_axis + t[:, None, None] * v_axis).reshape(-1, 3)
        color = np.zeros((len(points), 3), np.float64)
        weight = np.zeros(len(points), np.float64)
        alpha = np.zeros(len(points), np.float32)
        for part, image in parts:
            sample, seen = _sample_part(part, image, points)
            w = sample[:, 3] * np.where(seen, 100.0, 1.0)
            color += w[:, None] * sample[:, :3]
            weight += w
            alpha = np.maximum(alpha, sample[:, 3])
        ok = weight > 0
        color[ok] /= weight[ok, None]
        block = np.concatenate([color, alpha[:, None]], axis=1).astype(np.float32)
        out[r0:r0 + len(t)] = block.reshape(len(t), width, 4)
    return out


def _sample_part(chart: dict, image: np.ndarray, points: np.ndarray):
    """Bilinear RGBA (N, 4) of a part's image at world ``points`` (zero beyond its outermost
    texel centres), and whether the nearest texel is one a view saw."""
    h, w = image.shape[:2]
    d = points - np.asarray(chart["origin"], np.float64)
    x = d @ np.asarray(chart["u_axis"], np.float64) / chart["texel"] - 0.5
    y = d @ np.asarray(chart["v_axis"], np.float64) / chart["texel"] - 0.5
    inside = (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)  # between texel centres
    out = np.zeros((len(points), 4), np.float32)
    seen = np.zeros(len(points), bool)
    if not inside.any():
        return out, seen
    x, y = x[inside], y[inside]
    x0, y0 = np.minimum(x.astype(np.int64), w - 2 if w > 1 else 0), \
        np.minimum(y.astype(np.int64), h - 2 if h > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    out[inside] = ((image[y0, x0] * (1 - fx) + image[y0, x1] * fx) * (1 - fy)
                   + (image[y1, x0] * (1 - fx) + image[y1, x1] * fx) * fy)
    near = image[np.round(y).astype(np.int64), np.round(x).astype(np.int64), 3]
    seen[inside] = near > SEEN_ALPHA
    return out, seen
