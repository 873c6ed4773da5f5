"""Per-texel colour from the keyframes that see it.

A texel takes a weighted mean of the views where it is visible: the view's depth at the texel's
pixel must agree with the texel's own depth (nothing in front of it, and the plane really there),
and the weight grows with the cosine of the viewing angle, shrinks with distance, fades towards
the image border (so seams between views blend) and scales with the view's sharpness; raising it
to a power makes the best views dominate without hard seams. Per-view colour gains, fitted on a
sparse texel grid against the consensus, even out exposure. Texels no view saw take the nearest
seen colour within a limit (marked by alpha 254); beyond it they are transparent.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import MemoryBudgetError
from .charts import Chart
from .resample import MARGIN, MAX_SIDE
from .views import TextureViews

SEEN, FILLED = 255, 254  # alpha of a texel a view saw, and of one filled from its neighbours
BYTES_PER_TEXEL = 48  # point, colour sum, weight, image and fill scratch


@dataclass
class BakeParams:
    """Texture baking parameters (docs/METHOD.md, Photo textures)."""

    texel: float = 0.01  # metres per texel
    margin: float = MARGIN  # metres baked beyond a plane's triangles (Close Gaps reaches 15 cm)
    fill_limit: float = 0.05  # metres an unseen texel may be from a seen one to be filled
    max_side: int = MAX_SIDE  # texels per image side
    max_texels: int = 60_000_000  # texels over all planes
    depth_tolerance: float = 0.05  # metres between a texel and the view's depth...
    depth_tolerance_rel: float = 0.03  # ...or this fraction of the depth, whichever is larger
    min_cos: float = 0.2  # views more grazing than this are not used
    power: float = 4.0  # exponent of the view weight
    border: float = 0.08  # fraction of the image width over which weights fade at its border
    exposure: bool = True  # per-view colour gains
    exposure_stride: int = 4  # texel spacing of the grid the gains are fitted on
    exposure_iterations: int = 3
    max_gain: float = 1.5


TILE = 32  # texels per side of the tiles a view culls by their bounding boxes


@dataclass
class _Texels:
    """Texels of all charts sorted by tile: points, normals, where they go in their images."""

    points: tuple[np.ndarray, np.ndarray, np.ndarray]  # x, y, z columns (N,) float32
    chart_normals: np.ndarray  # (P, 3) per chart
    chart_offsets: np.ndarray  # (P,)
    chart: np.ndarray  # (N,) int32
    flat: np.ndarray  # (N,) int64 row-major index into the chart's image
    starts: np.ndarray  # (T + 1,) first texel of each tile
    lo: np.ndarray  # (T, 3) tile bounding boxes
    hi: np.ndarray


def bake(charts: list[Chart], views: TextureViews, params: BakeParams, budget_bytes: int,
         progress=None) -> tuple[list[np.ndarray], dict]:
    """RGBA images (height, width, 4) uint8, one per chart, and statistics (per-view gains,
    seen and filled fractions of the footprints)."""
    total = sum(int(c.region.sum()) for c in charts)
    if total * BYTES_PER_TEXEL > budget_bytes / 2:
        raise MemoryBudgetError(
            f"texture baking: {total / 1e6:.1f} M texels need "
            f"{total * BYTES_PER_TEXEL / 2**30:.2f} GiB, over half the memory budget; use a "
            "larger --texel")
    gains = np.ones((len(views), 3), np.float32)
    if params.exposure and len(views) > 1:
        gains = exposure_gains(charts, views, params)
    texels = _texels(charts, [c.region for c in charts])
    sums, weights = _accumulate(texels, views, params, gains, progress)
    images, stats = [], {"charts": []}
    for i, chart in enumerate(charts):
        color = np.zeros((chart.height * chart.width, 3), np.float32)
        wsum = np.zeros(chart.height * chart.width, np.float32)
        mine = texels.chart == i
        color[texels.flat[mine]] = sums[mine]
        wsum[texels.flat[mine]] = weights[mine]
        seen = wsum > 0
        color[seen] /= wsum[seen, None]
        image = finish_image(chart, color.reshape(chart.height, chart.width, 3),
                             seen.reshape(chart.height, chart.width), params)
        images.append(image)
        stats["charts"].append(coverage(chart, image))
    stats["gains"] = gains.tolist()
    return images, stats


def exposure_gains(charts: list[Chart], views: TextureViews, params: BakeParams) -> np.ndarray:
    """(N, 3) per-view colour gains that bring each view's samples closest (least squares) to
    the consensus colour, on a sparse texel grid; normalised to a geometric mean of 1."""
    s = params.exposure_stride
    masks = []
    for c in charts:
        grid = np.zeros_like(c.region)
        grid[::s, ::s] = True
        masks.append(c.region & grid)
    texels = _texels(charts, masks)
    gains = np.ones((len(views), 3))
    hits = [_sample(texels, views, v, params) for v in range(len(views))]
    for _ in range(params.exposure_iterations):  # consensus and gains, alternately
        sums = np.zeros((len(texels.chart), 3))
        weights = np.zeros(len(texels.chart))
        for v, hit in enumerate(hits):
            if hit is not None:
                sums[hit[0]] += hit[1][:, None] * gains[v] * hit[2]
                weights[hit[0]] += hit[1]
        consensus = sums / np.maximum(weights, 1e-12)[:, None]
        num = np.zeros((len(views), 3))
        den = np.zeros((len(views), 3))
        for v, hit in enumerate(hits):
            if hit is not None:
                idx, w, rgb = hit
                num[v] = (w[:, None] * rgb * consensus[idx]).sum(0)
                den[v] = (w[:, None] * rgb * rgb).sum(0)
        gains = np.where(den > 0, num / np.maximum(den, 1e-12), 1.0)
        gains = np.clip(gains, 1 / params.max_gain, params.max_gain)
        seen = den[:, 0] > 0
        if seen.any():
            gains /= np.exp(np.log(gains[seen]).mean(0))
    return gains.astype(np.float32)


def finish_image(chart: Chart, color: np.ndarray, seen: np.ndarray, params: BakeParams
                 ) -> np.ndarray:
    """RGBA uint8: seen texels opaque, unseen ones within ``fill_limit`` of a seen one (and in
    the baked region) filled with its colour and alpha 254, the rest transparent. Every texel
    carries the nearest seen colour, so filtering at the alpha border shows no dark fringe."""
    h, w = seen.shape
    out = np.zeros((h, w, 4), np.uint8)
    if not seen.any():
        return out
    dist, labels = cv2.distanceTransformWithLabels((~seen).astype(np.uint8), cv2.DIST_L2, 5,
                                                   labelType=cv2.DIST_LABEL_PIXEL)
    seen_colors = color[seen]  # row-major, the order of the labels
    nearest = seen_colors[np.clip(labels - 1, 0, len(seen_colors) - 1)]
    out[..., :3] = np.clip(np.round(nearest * 255), 0, 255).astype(np.uint8)
    filled = ~seen & chart.region & (dist * chart.texel <= params.fill_limit)
    out[..., 3] = np.where(seen, SEEN, np.where(filled, FILLED, 0))
    return out


def coverage(chart: Chart, image: np.ndarray) -> dict:
    """Seen and filled fractions of a chart's footprint."""
    foot = chart.footprint
    n = max(1, int(foot.sum()))
    alpha = image[..., 3]
    return {"seen": float((alpha[foot] == SEEN).sum() / n),
            "filled": float((alpha[foot] == FILLED).sum() / n)}


def _texels(charts: list[Chart], masks: list[np.ndarray]) -> _Texels:
    parts = []
    for i, (chart, mask) in enumerate(zip(charts, masks)):
        rows, cols = np.nonzero(mask)
        tiles_across = -(-chart.width // TILE)
        tile = (rows // TILE) * tiles_across + cols // TILE
        order = np.argsort(tile, kind="stable")
        parts.append((i, chart, mask, rows * chart.width + cols, tile, order))
    points, chart_ids, flat, bounds = [], [], [], [0]
    for i, chart, mask, idx, tile, order in parts:
        p = chart.points(mask)[order]
        points.append(p)
        chart_ids.append(np.full(len(p), i, np.int32))
        flat.append(idx[order])
        _, counts = np.unique(tile[order], return_counts=True)
        bounds.extend((bounds[-1] + np.cumsum(counts)).tolist())
    normals = np.array([c.normal for c in charts], np.float64).reshape(-1, 3)
    offsets = np.array([c.offset for c in charts], np.float64)
    if not points:
        z3 = np.zeros((0, 3), np.float32)
        z1 = np.zeros(0, np.float32)
        return _Texels((z1, z1, z1), normals, offsets, np.zeros(0, np.int32),
                       np.zeros(0, np.int64), np.zeros(1, int), z3, z3)
    pts = np.concatenate(points)
    starts = np.asarray(bounds, np.int64)
    nonempty = starts[:-1] < starts[1:]
    lo = np.minimum.reduceat(pts, starts[:-1][nonempty], axis=0)
    hi = np.maximum.reduceat(pts, starts[:-1][nonempty], axis=0)
    starts = np.concatenate([starts[:-1][nonempty], starts[-1:]])
    columns = tuple(np.ascontiguousarray(pts[:, k]) for k in range(3))
    return _Texels(columns, normals, offsets, np.concatenate(chart_ids), np.concatenate(flat),
                   starts, lo, hi)


def _accumulate(texels: _Texels, views: TextureViews, params: BakeParams,
                gains: np.ndarray, progress) -> tuple[np.ndarray, np.ndarray]:
    sums = np.zeros((3, len(texels.chart)), np.float32)  # channel rows: faster scatters
    weights = np.zeros(len(texels.chart), np.float32)
    for v in range(len(views)):
        hit = _sample(texels, views, v, params)
        if hit is not None:
            idx, w, rgb = hit  # each texel once per view
            sums[:, idx] += (w * gains[v][:, None]) * rgb.T
            weights[idx] += w
        if progress is not None and (v % 4 == 0 or v + 1 == len(views)):
            progress((v + 1) / len(views), f"texture: view {v + 1}/{len(views)}")
    return sums.T, weights


def _sample(texels: _Texels, views: TextureViews, v: int, params: BakeParams):
    """Texels that view ``v`` sees: (indices, weights, colours 0..1), or None. Works on 1-D
    columns (gathers and arithmetic on them are the cost)."""
    pose = views.poses[v]
    R, t = pose[:3, :3].astype(np.float32), pose[:3, 3].astype(np.float32)
    far = float(views.far[v]) * (1 + params.depth_tolerance_rel) + params.depth_tolerance
    idx = _visible_tiles(texels, R, t, views.color_Ks[v], views.colors[v].shape, far)
    if len(idx) == 0:
        return None
    shift = -(t @ R)
    px, py, pz = texels.points[0][idx], texels.points[1][idx], texels.points[2][idx]
    z = px * R[0, 2] + py * R[1, 2] + pz * R[2, 2] + shift[2]
    x = px * R[0, 0] + py * R[1, 0] + pz * R[2, 0] + shift[0]
    y = px * R[0, 1] + py * R[1, 1] + pz * R[2, 1] + shift[1]
    inv = 1 / np.maximum(z, np.float32(0.05))  # texels behind the near plane fail ``front``
    x *= inv
    y *= inv
    hc, wc = views.colors[v].shape[:2]
    Kc, Kd = views.color_Ks[v].astype(np.float32), views.depth_Ks[v].astype(np.float32)
    uc = Kc[0, 0] * x + Kc[0, 1] * y + Kc[0, 2]
    vc = Kc[1, 1] * y + Kc[1, 2]
    depth = views.depths[v]
    hd, wd = depth.shape
    front = z > 0.05
    if (hc, wc) == (hd, wd) and np.array_equal(Kc, Kd):  # colour in the depth camera (sensor)
        keep = np.flatnonzero(front & (uc >= 0) & (uc <= wc - 1) & (vc >= 0) & (vc <= hc - 1))
        ud = (uc[keep] + 0.5).astype(np.int32)  # nearest pixel
        vd = (vc[keep] + 0.5).astype(np.int32)
    else:
        ud = (Kd[0, 0] * x + Kd[0, 1] * y + Kd[0, 2] + 0.5).astype(np.int32)
        vd = (Kd[1, 1] * y + Kd[1, 2] + 0.5).astype(np.int32)
        keep = np.flatnonzero(front & (uc >= 0) & (uc <= wc - 1) & (vc >= 0) & (vc <= hc - 1)
                              & (ud >= 0) & (ud < wd) & (vd >= 0) & (vd < hd))
        ud, vd = ud[keep], vd[keep]
    if len(keep) == 0:
        return None
    zk = z[keep]
    pixel = vd * wd + ud
    observed = depth.ravel()[pixel]
    tol = np.maximum(np.float32(params.depth_tolerance), params.depth_tolerance_rel * zk)
    agree = (observed > 0) & (np.abs(observed - zk) <= tol) & ~views.edges[v].ravel()[pixel]
    keep, zk = keep[agree], zk[agree]
    if len(keep) == 0:
        return None
    # distance from the camera centre, and the cosine from the plane's distance to the centre
    xk, yk = x[keep], y[keep]
    dist = zk * np.sqrt(1 + xk * xk + yk * yk)
    centre = pose[:3, 3]
    height = np.abs(texels.chart_normals @ centre + texels.chart_offsets).astype(np.float32)
    cos = height[texels.chart[idx[keep]]] / dist
    u, w_ = uc[keep], vc[keep]
    edge = np.minimum(np.minimum(u, wc - 1 - u), np.minimum(w_, hc - 1 - w_))
    fade = np.minimum(edge * np.float32(1 / max(1.0, params.border * wc)), 1)
    weight = _power(cos / dist, params.power) * fade * np.float32(views.sharpness[v])
    good = (cos > params.min_cos) & (weight > 0)
    keep = keep[good]
    if len(keep) == 0:
        return None
    return idx[keep], weight[good], sample_image(views.colors[v], u[good], w_[good])


def _power(x: np.ndarray, p: float) -> np.ndarray:
    """``x ** p``, by repeated products for a small whole ``p`` (numpy's float power is 4x
    slower than three products)."""
    if p != int(p) or not 1 <= p <= 8:
        return x ** p
    out = x.copy()
    for _ in range(int(p) - 1):
        out *= x
    return out


def _visible_tiles(texels: _Texels, R, t, K, shape, far: float) -> np.ndarray:
    """Indices of the texels in tiles whose bounding box is not wholly outside one side of the
    view's frustum (its four sides, the near plane at 5 cm and ``far``)."""
    lo, hi = texels.lo, texels.hi
    corners = np.stack([np.stack([np.where(c & 1, hi[:, 0], lo[:, 0]),
                                  np.where(c & 2, hi[:, 1], lo[:, 1]),
                                  np.where(c & 4, hi[:, 2], lo[:, 2])], axis=1)
                        for c in range(8)], axis=1)  # (T, 8, 3)
    cam = (corners - t) @ R
    x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
    h, w = shape[:2]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    outside = ((z < 0.05).all(1) | (z > far).all(1)
               | (fx * x + cx * z < 0).all(1) | (fx * x + (cx - (w - 1)) * z > 0).all(1)
               | (fy * y + cy * z < 0).all(1) | (fy * y + (cy - (h - 1)) * z > 0).all(1))
    tiles = np.flatnonzero(~outside)
    if len(tiles) == 0:
        return np.zeros(0, np.int64)
    a, b = texels.starts[tiles], texels.starts[tiles + 1]
    counts = b - a
    offsets = np.repeat(a - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    return np.arange(counts.sum()) + offsets


def sample_image(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Values (n, channels) float32 0..1 of a uint8 image at fractional pixels (OpenCV's remap,
    in rows of 1024 samples: its maps must stay under 32767 a side)."""
    n = len(u)
    cols = 1024
    rows = max(1, -(-n // cols))
    mx = np.zeros(rows * cols, np.float32)
    my = np.zeros(rows * cols, np.float32)
    mx[:n], my[:n] = u, v
    out = cv2.remap(image, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    channels = image.shape[2] if image.ndim == 3 else 1
    return out.reshape(-1, channels)[:n].astype(np.float32) * np.float32(1 / 255)
