"""Planes of each segment's confident stereo pixels, fitted in inverse depth.

A 3-D plane seen by a pinhole camera has an inverse depth affine in the pixel coordinates,
1/z = a u + b v + c, so a plane fit is linear there, and stereo error (about constant in
disparity) is about uniform. Sequential RANSAC finds up to ``planes_per_segment`` planes per
segment, vectorised over all segments of a keyframe at once; each winner is refitted by least
squares to its inliers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import CompletionParams


@dataclass
class SegmentPlanes:
    coeffs: np.ndarray  # (P, 3) a, b, c of 1/z = a u + b v + c
    segment: np.ndarray  # (P,) the segment each plane belongs to
    point_plane: np.ndarray  # (N,) the plane each confident pixel is an inlier of, -1 none


def _solve3(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched 3x3 solve: (x (..., 3), ok (...)); ``ok`` is False where A is near singular."""
    det = np.linalg.det(A)
    scale = np.abs(A).reshape(A.shape[:-2] + (9,)).max(-1) ** 3 + 1e-30
    ok = np.abs(det) > 1e-9 * scale
    A = np.where(ok[..., None, None], A, np.eye(3))
    return np.linalg.solve(A, b[..., None])[..., 0], ok


def rel_error(coeffs: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """|z_plane - z| / z_plane of depth ``z`` against the planes ``coeffs`` (..., 3) (inf where
    the plane is behind the camera)."""
    pz = (coeffs[..., 0] * u + coeffs[..., 1] * v + coeffs[..., 2]) * z
    return np.where(pz > 1e-6, np.abs(1.0 - pz) / np.maximum(pz, 1e-6), np.inf)


def _refit(seg: np.ndarray, u, v, iz, inlier: np.ndarray, n_seg: int):
    """Least-squares planes of each segment's inliers, from summed normal equations."""
    x = np.stack([u, v, np.ones_like(u)], 1)[inlier]
    s = seg[inlier]
    bc = lambda w: np.bincount(s, weights=w, minlength=n_seg)
    AtA = np.stack([np.stack([bc(x[:, i] * x[:, j]) for j in range(3)], -1) for i in range(3)],
                   -2)
    Atb = np.stack([bc(x[:, i] * iz[inlier]) for i in range(3)], -1)
    return _solve3(AtA, Atb)


def _per_segment_sample(seg: np.ndarray, n_seg: int, cap: int, rng) -> np.ndarray:
    """Indices of at most ``cap`` random points of each segment (all of a smaller one), grouped
    by segment in increasing order."""
    order = np.lexsort((rng.random(len(seg)), seg))
    count = np.bincount(seg, minlength=n_seg)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    rank = np.arange(len(seg)) - start[seg[order]]
    return order[rank < cap]


def _inlier_counts(hyp: np.ndarray, ok: np.ndarray, seg: np.ndarray, u, v, z,
                   tol: float) -> np.ndarray:
    """(S, T) number of the points (``seg`` sorted, ``u``, ``v``, depth ``z`` > 0) of each
    segment within ``tol`` of each of its T hypotheses ``hyp`` (S, T, 3) (0 where not ``ok``):
    |1 - z (a u + b v + c)| < tol z (a u + b v + c), as bounds on a u + b v + c per point."""
    lo, hi = 1.0 / (1.0 + tol), (1.0 / (1.0 - tol) if tol < 1 else np.inf)
    h = np.ascontiguousarray(hyp.transpose(2, 0, 1))  # (3, S, T)
    inv = h[0][seg] * u[:, None] + h[1][seg] * v[:, None] + h[2][seg]  # (n, T)
    good = (inv > (lo / z)[:, None]) & (inv < (hi / z)[:, None])
    out = np.zeros(hyp.shape[:2], np.int64)
    if len(seg):
        present, first = np.unique(seg, return_index=True)
        out[present] = np.add.reduceat(good, first, axis=0, dtype=np.int64)
    return np.where(ok, out, 0)


def _ransac_round(seg, u, v, z, n_seg: int, p: CompletionParams, rng) -> tuple:
    """One plane per segment over the points given: (coeffs (S, 3), ok (S,), inlier (N,)).
    Hypotheses are scored on at most ``score_points`` random points per segment."""
    count = np.bincount(seg, minlength=n_seg)
    order = np.argsort(seg, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    offset = (rng.random((n_seg, p.hypotheses, 3)) * count[:, None, None]).astype(int)
    pick = order[np.minimum(start[:, None, None] + offset, len(seg) - 1)]  # (S, T, 3) points
    A = np.stack([u[pick], v[pick], np.ones(pick.shape)], -1)  # (S, T, 3, 3)
    hyp, ok = _solve3(A, 1.0 / z[pick])
    sub = _per_segment_sample(seg, n_seg, p.score_points, rng)
    scores = _inlier_counts(hyp, ok, seg[sub], u[sub], v[sub], z[sub], p.inlier_rel_depth)
    best = scores.argmax(1)
    coeffs = hyp[np.arange(n_seg), best]
    inlier = rel_error(coeffs[seg], u, v, z) < p.inlier_rel_depth
    refit, ok_fit = _refit(seg, u, v, 1.0 / z, inlier, n_seg)
    use = ok_fit & (np.bincount(seg, weights=inlier, minlength=n_seg) >= 3)
    coeffs = np.where(use[:, None], refit, coeffs)
    inlier = rel_error(coeffs[seg], u, v, z) < p.inlier_rel_depth
    n_in = np.bincount(seg, weights=inlier, minlength=n_seg)
    return coeffs, (n_in >= p.min_inliers) & (count >= 3), inlier


def fit_segment_planes(seg: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray, n_seg: int,
                       params: CompletionParams, rng: np.random.Generator) -> SegmentPlanes:
    """Planes of the confident pixels (pixel ``u``, ``v``, depth ``z``, segment ``seg``, all (N,))
    of ``n_seg`` segments: up to ``planes_per_segment`` per segment with ``min_inliers`` each."""
    point_plane = np.full(len(z), -1, np.int64)
    coeffs, owner = [], []
    left = np.arange(len(z))
    for _ in range(params.planes_per_segment):
        if len(left) < 3:
            break
        c, ok, inlier = _ransac_round(seg[left], u[left], v[left], z[left], n_seg, params, rng)
        inlier &= ok[seg[left]]
        if not ok.any():
            break
        ids = np.flatnonzero(ok)
        number = np.full(n_seg, -1)
        number[ids] = np.arange(len(ids)) + sum(len(o) for o in owner)
        point_plane[left[inlier]] = number[seg[left[inlier]]]
        coeffs.append(c[ids])
        owner.append(ids)
        left = left[~inlier]
    if not coeffs:
        return SegmentPlanes(np.zeros((0, 3)), np.zeros(0, np.int64), point_plane)
    return SegmentPlanes(np.concatenate(coeffs), np.concatenate(owner), point_plane)
