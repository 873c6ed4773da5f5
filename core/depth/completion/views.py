"""Multi-view checks of filled depth: agreement with other keyframes, and no free-space conflict.

A fill is kept where (1) at least ``agree_views`` neighbouring keyframes' depth (stereo or
filled) confirms it by the stereo's own geometric consistency test
(:func:`core.depth.mvs.consistency.confirmed`), and (2) no neighbour's *confident stereo*
depth says the filled point is empty space: projected into that view it would lie more than
``free_space_rel`` in front of the surface that view measured there.
"""

from __future__ import annotations

import numpy as np
import torch

from ..mvs.consistency import confirmed, map_pixels, nearest_pixel, pair_maps


def in_front(forward, d: torch.Tensor, others: torch.Tensor, rel: float) -> torch.Tensor:
    """(N,) number of the M depth maps ``others`` (M, H, W; 0 none) in which the N points (their
    :func:`~core.depth.mvs.consistency.nearest_pixel` there ``forward``, depth ``d`` > 0 here) lie
    more than ``rel`` (relative) in front of the measured depth."""
    _, _, flat, inside, z = forward
    seen = others.reshape(len(others), -1).gather(1, flat)
    return (inside & (seen > 0) & (z < seen * (1.0 - rel))).sum(0)


def _forward(u, v, d, K, pose, K_others, pose_others, h: int, w: int):
    """The pixels' nearest pixel in the other views (:func:`nearest_pixel`) and their depth."""
    A, b = pair_maps(K, pose, K_others, pose_others)
    x, y, z = map_pixels(A, b, u, v, d)
    return nearest_pixel(x, y, z, h, w) + (z,)


def free_space_conflicts(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                         others: torch.Tensor, K_others: torch.Tensor, pose_others: torch.Tensor,
                         rel: float) -> torch.Tensor:
    """(H, W) number of the M depth maps ``others`` (M, H, W; 0 none) in which the point of a
    pixel of ``depth`` (H, W) lies more than ``rel`` (relative) in front of the measured depth."""
    _, h, w = others.shape
    flat = torch.nonzero(depth.reshape(-1) > 0)[:, 0]
    out = torch.zeros(h * w, dtype=torch.long, device=depth.device)
    if len(flat):
        u, v, d = (flat % w).to(depth.dtype), (flat // w).to(depth.dtype), depth.reshape(-1)[flat]
        out[flat] = in_front(_forward(u, v, d, K, pose, K_others, pose_others, h, w), d, others,
                             rel)
    return out.reshape(depth.shape)


def check_fills(i: int, nb: np.ndarray, depth: np.ndarray, completed: np.ndarray,
                stereo: np.ndarray, Ks: np.ndarray, poses: np.ndarray, params,
                dev: torch.device, pixels: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: the pixels of keyframe ``i``'s ``depth`` (stereo and fills) that pass both
    checks against keyframes ``nb``'s ``completed`` depth (``stereo``: their confident stereo
    depth alone); only the ``pixels`` (H, W) bool (default: all) are checked, the rest False."""
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64, device=dev)
    h, w = depth.shape
    todo = depth > 0 if pixels is None else pixels & (depth > 0)
    flat = np.flatnonzero(todo)
    out = np.zeros(h * w, bool)
    if not len(flat):
        return out.reshape(h, w)
    u, v, d = t(flat % w), t(flat // w), t(depth.ravel()[flat])
    K, pose, K_nb, pose_nb = t(Ks[i]), t(poses[i]), t(Ks[nb]), t(poses[nb])
    forward = _forward(u, v, d, K, pose, K_nb, pose_nb, h, w)
    agree = confirmed(u, v, d, K, pose, t(completed[nb]), K_nb, pose_nb, params.agree_pixels,
                      params.agree_rel_depth, forward[:4])
    conflict = in_front(forward, d, t(stereo[nb]), params.free_space_rel)
    out[flat] = ((agree >= min(params.agree_views, len(nb))) & (conflict == 0)).cpu().numpy()
    return out.reshape(h, w)


def splat_depth(depths: np.ndarray, Ks: np.ndarray, poses: np.ndarray, K: np.ndarray,
                pose: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) the nearest depth of the M depth maps ``depths`` (M, H', W'; 0 none) seen from the
    camera ``K``, ``pose`` (forward-projected to the nearest pixel, 0 where none lands)."""
    h, w = shape
    flat, depth = [], []
    w2c = np.linalg.inv(pose)
    for d, Kj, Pj in zip(depths, Ks, poses):  # one neighbour per step
        v, u = np.nonzero(d > 0)
        if not len(u):
            continue
        z = d[v, u].astype(np.float64)
        # Pixel [u, v, 1] at depth z lands at z A [u, v, 1] + b in this camera's coordinates.
        R = w2c[:3, :3] @ Pj[:3, :3]
        A = R @ np.linalg.inv(Kj)
        b = w2c[:3, :3] @ Pj[:3, 3] + w2c[:3, 3]
        zc = (A[2, 0] * u + A[2, 1] * v + A[2, 2]) * z + b[2]
        front = np.flatnonzero(zc > 1e-6)
        u, v, z, zc = u[front], v[front], z[front], zc[front]
        KA, Kb = K[:2] @ A, K[:2] @ b
        ui = np.round(((KA[0, 0] * u + KA[0, 1] * v + KA[0, 2]) * z + Kb[0]) / zc).astype(np.int64)
        vi = np.round(((KA[1, 0] * u + KA[1, 1] * v + KA[1, 2]) * z + Kb[1]) / zc).astype(np.int64)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        flat.append(vi[inside] * w + ui[inside])
        depth.append(zc[inside])
    out = np.full(h * w, np.inf)
    if flat:  # the nearest depth per pixel
        np.minimum.at(out, np.concatenate(flat), np.concatenate(depth))
    return np.where(np.isfinite(out), out, 0).astype(np.float32).reshape(h, w)
