"""Filling one keyframe's unconfident pixels from the planes of its segments.

An unconfident pixel takes the plane of the nearest confident pixel of its segment (image
distance) when that pixel is an inlier of one of the segment's planes: so a segment that holds
two surfaces (a wall and the cabinet in front of it, one colour) fills each part from the plane
whose support is there, and an unconfident pixel whose nearest evidence is an outlier stays
empty. A plane fills only when its inliers spread over the region it fills (``min_spread`` of the
region's standard deviation along both of its principal image axes: no extrapolation from a
strip along one edge), and only pixels the plane is in front of the camera at, within the depth
range, and not seen at a grazing angle.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import find_objects

from .params import CompletionParams
from .planes import SegmentPlanes


def nearest_confident(confident: np.ndarray) -> np.ndarray:
    """(H, W) flat index of each pixel's nearest ``confident`` pixel (Euclidean, -1 if none)."""
    if not confident.any():
        return np.full(confident.shape, -1, np.int64)
    src = np.where(confident, 0, 1).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    lookup = np.zeros(int(labels.max()) + 1, np.int64)
    lookup[labels[confident]] = np.flatnonzero(confident.ravel())
    return lookup[labels]


def nearest_confident_in_segment(confident: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(H, W) flat index of each pixel's nearest ``confident`` pixel of its own segment (-1 if
    the segment has none): one distance transform per segment, over its bounding box."""
    h, w = confident.shape
    out = np.full((h, w), -1, np.int64)
    labels = segments.ravel()
    n = int(labels.max()) + 1
    has = np.bincount(labels[confident.ravel()], minlength=n) > 0
    boxes = find_objects(segments + 1, max_label=n)  # each segment's bounding box
    for s in np.flatnonzero(has):  # one C distance transform per segment (tens per keyframe)
        rows, cols = boxes[s]
        r0, r1, c0, c1 = rows.start, rows.stop, cols.start, cols.stop
        inside = segments[r0:r1, c0:c1] == s
        local = nearest_confident(confident[r0:r1, c0:c1] & inside)
        lr, lc = np.divmod(local, c1 - c0)
        out[r0:r1, c0:c1][inside] = ((lr + r0) * w + lc + c0)[inside]
    return out


def _spread_ok(plane: np.ndarray, inl_plane: np.ndarray, u, v, ui, vi, n: int,
               min_spread: float) -> np.ndarray:
    """(n,) True where the inliers (``ui``, ``vi`` of planes ``inl_plane``) spread over each
    plane's region (``u``, ``v`` of planes ``plane``) along both of the region's principal axes."""
    def moments(p, a, b):
        bc = lambda w: np.bincount(p, weights=w, minlength=n)
        cnt = np.maximum(bc(np.ones_like(a)), 1)
        ma, mb = bc(a) / cnt, bc(b) / cnt
        cov = np.stack([np.stack([bc(a * a) / cnt - ma * ma, bc(a * b) / cnt - ma * mb], -1),
                        np.stack([bc(a * b) / cnt - ma * mb, bc(b * b) / cnt - mb * mb], -1)], -2)
        return cov
    region = moments(np.concatenate([plane, inl_plane]), np.concatenate([u, ui]),
                     np.concatenate([v, vi]))
    inl = moments(inl_plane, ui, vi)
    val, vec = np.linalg.eigh(region)  # (n, 2), (n, 2, 2)
    along = np.einsum("nia,nij,nja->na", vec, inl, vec)  # inlier variance along the region axes
    ratio = np.sqrt(np.maximum(along, 0) / np.maximum(val, 1e-9))
    return (ratio >= min_spread).all(1)


def fill_keyframe(depth: np.ndarray, segments: np.ndarray, planes: SegmentPlanes,
                  conf_index: np.ndarray, K: np.ndarray, depth_range: tuple[float, float],
                  params: CompletionParams) -> tuple[np.ndarray, np.ndarray]:
    """(filled depth (H, W), 0 where not filled; plane id (H, W), -1 where not filled) for the
    pixels without ``depth``; ``conf_index`` the flat indices of the confident pixels in the
    order ``planes.point_plane`` has them."""
    h, w = depth.shape
    out, owner = np.zeros((h, w), np.float32), np.full((h, w), -1, np.int64)
    n = len(planes.coeffs)
    confident = depth > 0
    if n == 0 or not confident.any():
        return out, owner
    plane_at = np.full(h * w, -1, np.int64)
    plane_at[conf_index] = planes.point_plane
    source = (plane_at >= 0).reshape(h, w) if params.fill_from_inliers else confident
    near = nearest_confident_in_segment(source, segments).ravel()
    cand = np.where(near >= 0, plane_at[np.maximum(near, 0)], -1)
    flat_seg = segments.ravel()
    cand = np.where((~confident.ravel()) & (cand >= 0), cand, -1)
    cand[cand >= 0] = np.where(planes.segment[cand[cand >= 0]] == flat_seg[cand >= 0],
                               cand[cand >= 0], -1)
    pix = np.flatnonzero(cand >= 0)
    if len(pix) == 0:
        return out, owner
    u, v = (pix % w).astype(float), (pix // w).astype(float)
    pid = cand[pix]
    inl = np.flatnonzero(plane_at >= 0)
    keep_plane = _spread_ok(pid, plane_at[inl], u, v, (inl % w).astype(float),
                            (inl // w).astype(float), n, params.min_spread)
    q = planes.coeffs[pid]
    inv = q[:, 0] * u + q[:, 1] * v + q[:, 2]
    z = 1.0 / np.where(inv > 0, inv, np.inf)
    # Angle between the pixel's ray and the plane normal (the normal is K^T q up to scale).
    rays = np.stack([u, v, np.ones_like(u)], 1) @ np.linalg.inv(K).T
    normal = q @ K
    cos = np.abs((rays * normal).sum(1)) / (np.linalg.norm(rays, axis=1)
                                            * np.linalg.norm(normal, axis=1) + 1e-12)
    ok = (keep_plane[pid] & (z >= depth_range[0]) & (z <= depth_range[1])
          & (cos >= np.cos(np.radians(params.max_grazing_deg))))
    out.ravel()[pix[ok]] = z[ok]
    owner.ravel()[pix[ok]] = pid[ok]
    return out, owner
