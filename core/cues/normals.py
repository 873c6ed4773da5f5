"""Camera-frame normals and local planarity from a depth map (vectorised, no pixel loops).

- :func:`backproject`: (H, W, 3) camera-frame points ``z * K^-1 [u, v, 1]`` (OpenCV axes).
- :func:`normals_from_depth`: the point map is box-filtered over ``window`` x ``window`` pixels
  (valid pixels only, normalised by the valid count), then the normal is the cross product of the
  central differences of the smoothed points ``step`` pixels apart in x and in y. A box average of
  coplanar points stays on the plane, so a planar depth map gives its exact normal away from its
  border; noise is averaged over the window. Normals point towards the camera (``n . p < 0``).
  Pixels whose difference stencil reaches invalid depth, or crosses a depth jump (second
  difference of the smoothed inverse depth, which is affine in the pixel coordinates on any plane,
  above ``jump`` times the inverse depth), get a zero normal and ``valid = False``.
- :func:`normal_curvature`: a curvature cue from the angles between a pixel's normal and the
  normals ``offset`` pixels away in x and y (see there); it grows linearly with the offset on a
  curved surface while staying near the noise level on a plane.
"""

from __future__ import annotations

import cv2
import numpy as np


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 camera-frame points of ``depth`` (metres, 0 = invalid -> the origin)."""
    depth = np.asarray(depth, dtype=np.float32)
    return np.stack(_xyz(depth, K), axis=-1)


def backproject_at(depth: np.ndarray, K: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 3) float64 copy of ``backproject(depth, K).reshape(-1, 3)[pixels]`` (flat pixel
    indices), the same float32 products, computed at those pixels only."""
    depth = np.asarray(depth, dtype=np.float32)
    h, w = depth.shape
    u, v = _rays(K, w, h)
    row, col = np.divmod(pixels, w)
    z = depth.reshape(-1).take(pixels)
    out = np.empty((len(z), 3), np.float64)
    out[:, 0] = z * u.take(col)
    out[:, 1] = z * v.take(row)
    out[:, 2] = z
    return out


def _rays(K: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """float32 ``(u - cx) / fx`` per column and ``(v - cy) / fy`` per row."""
    K = np.asarray(K, dtype=np.float64)
    u = (np.arange(w, dtype=np.float64) - K[0, 2]) / K[0, 0]
    v = (np.arange(h, dtype=np.float64) - K[1, 2]) / K[1, 1]
    return u.astype(np.float32), v.astype(np.float32)


def _xyz(depth: np.ndarray, K: np.ndarray) -> list[np.ndarray]:
    """The x, y, z planes of :func:`backproject` (float32 ``depth``)."""
    h, w = depth.shape
    u, v = _rays(K, w, h)
    x = depth * u[None, :]
    y = depth * v[:, None]
    return [x, y, depth]


def weighted_points(depth: np.ndarray, K: np.ndarray):
    """What :func:`normals_from_depth` needs of ``depth`` whatever its window: ``(valid, weight,
    [x, y, z] * weight)`` (float64 planes), computed once for several normal maps of one frame."""
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    depth = np.where(valid, depth, 0).astype(np.float32, copy=False)
    wgt = valid.astype(np.float64)
    return valid, wgt, [c.astype(np.float64) * wgt for c in _xyz(depth, K)]


def _box(a: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(a, -1, (window, window), normalize=False, borderType=cv2.BORDER_CONSTANT)


def smooth_points(points: np.ndarray, valid: np.ndarray, window: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Box-average of the valid points over ``window`` x ``window``; returns (points, valid
    count)."""
    wgt = valid.astype(np.float64)
    cnt = _box(wgt, window)
    acc = _box(points.astype(np.float64) * wgt[..., None], window)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = acc / cnt[..., None]
    mean[cnt <= 0] = 0
    return mean, cnt


def _padded(shape: tuple, r: int, dtype=np.float64):
    """A zero array ``r`` pixels larger on every side, its interior view (to compute into), and
    its ``at(dy, dx)`` views: ``at(dy, dx)[y, x]`` is the interior's ``[y + dy, x + dx]`` (zero
    outside it) for ``|dy|, |dx| <= r``."""
    h, w = shape[:2]
    pad = np.zeros((h + 2 * r, w + 2 * r) + tuple(shape[2:]), dtype)

    def at(dy: int, dx: int) -> np.ndarray:
        return pad[r + dy:r + dy + h, r + dx:r + dx + w]
    return at(0, 0), at


def normals_from_depth(depth: np.ndarray, K: np.ndarray, window: int = 7, step: int = 3,
                       jump: float = 0.05, return_support: bool = False, prepared=None):
    """Smoothed camera-frame unit normals of ``depth``: ((H, W, 3) float32, (H, W) bool valid).

    ``window``: box filter size (pixels) for the point map; ``step``: half-span of the central
    differences; ``jump``: relative second difference of inverse depth across the stencil treated
    as an occlusion boundary (no normal there). With ``return_support``, also the (H, W) bool
    mask of pixels whose stencil had enough depth, i.e. those that lost their normal only to the
    jump test (a depth edge or a strongly curved surface) when ``valid`` is False.
    ``prepared``: :func:`weighted_points` of this ``depth`` and ``K``, when already at hand.
    """
    # channel planes (x, y, z) rather than (H, W, 3): the same arithmetic on contiguous arrays
    valid, wgt, pw = weighted_points(depth, K) if prepared is None else prepared
    cnt = _box(wgt, window)
    empty = cnt <= 0
    # the smoothed planes, their inverse depth and the stencil's four neighbours as views into
    # zero-padded arrays
    m, at_m = [], []
    for i in range(3):
        mi, at = _padded(cnt.shape, step)
        with np.errstate(invalid="ignore", divide="ignore"):
            np.divide(_box(pw[i], window), cnt, out=mi)
        mi[empty] = 0
        m.append(mi)
        at_m.append(at)
    ok, at_ok = _padded(cnt.shape, step, bool)
    np.greater(cnt, 0.5 * window * window, out=ok)  # the smoothed point exists (its own depth
    z = m[2]                                         # may be missing)
    inv, at_inv = _padded(cnt.shape, step)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv[...] = np.where(z > 0, 1.0 / z, 0.0)
    gx = [a(0, step) - a(0, -step) for a in at_m]
    gy = [a(step, 0) - a(-step, 0) for a in at_m]
    n = [gx[1] * gy[2] - gx[2] * gy[1], gx[2] * gy[0] - gx[0] * gy[2],
         gx[0] * gy[1] - gx[1] * gy[0]]
    ok = valid & ok & at_ok(0, step) & at_ok(0, -step) & at_ok(step, 0) & at_ok(-step, 0)
    support = ok.copy()
    # Inverse depth is affine in the pixel coordinates on a plane, so its second difference
    # across the stencil is ~0 there (even at grazing angles) and large across a depth jump.
    inv2, tol = 2 * inv, jump * inv
    ok &= np.abs(at_inv(0, step) + at_inv(0, -step) - inv2) < tol
    ok &= np.abs(at_inv(step, 0) + at_inv(-step, 0) - inv2) < tol
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    ok &= norm > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        for ni in n:
            np.divide(ni, norm, out=ni)
    # Towards the camera: n . p < 0 (negating is multiplying by -1, bit for bit).
    away = n[0] * m[0] + n[1] * m[1] + n[2] * m[2] > 0
    out = np.empty(cnt.shape + (3,), np.float32)
    off = ~ok
    for i in range(3):
        np.negative(n[i], out=n[i], where=away)
        n[i][off] = 0
        out[..., i] = n[i]
    if return_support:
        return out, ok, support
    return out, ok


def normal_curvature(normals: np.ndarray, valid: np.ndarray, offset: int = 8) -> np.ndarray:
    """(H, W) float32 curvature cue (radians) from the normals ``offset`` pixels away.

    Along x and along y, the angle to the *closer* of the two opposite neighbours (an invalid one
    does not count); the cue is the larger of the two axes. On a curved surface both neighbours of
    an axis bend away, so the cue grows with ``offset``; next to a crease or an occlusion
    boundary one neighbour still lies on the pixel's own plane, so only a thin band at the crease
    itself scores high. ``pi`` where the pixel is invalid, 0 where no neighbour is valid.
    """
    return max_normal_curvature(normals, valid, (offset,))


def max_normal_curvature(normals: np.ndarray, valid: np.ndarray, offsets) -> np.ndarray:
    """The largest :func:`normal_curvature` over ``offsets`` (the padded normal planes made once
    for all of them)."""
    r = max(offsets)
    planes, at_n = [], []
    for i in range(3):
        c, at = _padded(valid.shape, r, normals.dtype)
        c[...] = normals[..., i]
        planes.append(c)
        at_n.append(at)
    v, at_v = _padded(valid.shape, r, bool)
    v[...] = valid
    ang = None
    for offset in offsets:
        a = _curvature(planes, at_n, at_v, valid, offset)
        ang = a if ang is None else np.maximum(ang, a)
    return ang


def _curvature(planes, at_n, at_v, valid, offset):
    axes = []
    for pair in (((0, offset), (0, -offset)), ((offset, 0), (-offset, 0))):
        best = np.full(valid.shape, -2.0, np.float32)
        for dy, dx in pair:
            dot = planes[0] * at_n[0](dy, dx) + planes[1] * at_n[1](dy, dx) \
                + planes[2] * at_n[2](dy, dx)
            best = np.where(at_v(dy, dx), np.maximum(best, dot), best)
        axes.append(np.where(best < -1.5, 1.0, best))  # no valid neighbour on this axis: flat
    dot = np.minimum(axes[0], axes[1])
    ang = np.arccos(np.clip(dot, -1.0, 1.0)).astype(np.float32)
    ang[~valid] = np.float32(np.pi)
    return ang
