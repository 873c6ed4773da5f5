"""Multi-view checks of filled depth: agreement with other keyframes, and no free-space conflict.

A fill is kept where (1) at least ``agree_views`` neighbouring keyframes' depth (stereo or
filled) confirms it by the stereo's own geometric consistency test
(:func:`core.depth.mvs.consistency.consistent_views`), and (2) no neighbour's *confident stereo*
depth says the filled point is empty space: projected into that view it would lie more than
``free_space_rel`` in front of the surface that view measured there.
"""

from __future__ import annotations

import numpy as np
import torch

from ..mvs.consistency import consistent_views
from ..mvs.sweep import pixel_rays


def free_space_conflicts(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                         others: torch.Tensor, K_others: torch.Tensor, pose_others: torch.Tensor,
                         rel: float) -> torch.Tensor:
    """(H, W) number of the M depth maps ``others`` (M, H, W; 0 none) in which the point of a
    pixel of ``depth`` (H, W) lies more than ``rel`` (relative) in front of the measured depth."""
    M, h, w = others.shape
    pts = (pixel_rays(K, h, w) * depth.reshape(1, -1)).T @ pose[:3, :3].T + pose[:3, 3]
    w2c = torch.linalg.inv(pose_others)
    cam = torch.einsum("mij,pj->mpi", w2c[:, :3, :3], pts) + w2c[:, None, :3, 3]
    z = cam[..., 2]
    uv = torch.einsum("mij,mpj->mpi", K_others, cam)[..., :2] / z.clamp_min(1e-6)[..., None]
    ui, vi = uv[..., 0].round().long(), uv[..., 1].round().long()
    inside = (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    seen = others.reshape(M, -1).gather(1, vi.clamp(0, h - 1) * w + ui.clamp(0, w - 1))
    bad = inside & (seen > 0) & (depth.reshape(1, -1) > 0) & (z < seen * (1.0 - rel))
    return bad.sum(0).reshape(h, w)


def check_fills(i: int, nb: np.ndarray, depth: np.ndarray, completed: np.ndarray,
                stereo: np.ndarray, Ks: np.ndarray, poses: np.ndarray, params,
                dev: torch.device) -> np.ndarray:
    """(H, W) bool: the pixels of keyframe ``i``'s ``depth`` (stereo and fills) that pass both
    checks against keyframes ``nb``'s ``completed`` depth (``stereo``: their confident stereo
    depth alone)."""
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64, device=dev)
    d = t(depth)
    agree = consistent_views(d, t(Ks[i]), t(poses[i]), t(completed[nb]), t(Ks[nb]), t(poses[nb]),
                             params.agree_pixels, params.agree_rel_depth)
    conflict = free_space_conflicts(d, t(Ks[i]), t(poses[i]), t(stereo[nb]), t(Ks[nb]),
                                    t(poses[nb]), params.free_space_rel)
    return ((agree >= min(params.agree_views, len(nb))) & (conflict == 0)).cpu().numpy()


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
        pts = (np.stack([u, v, np.ones_like(u)], 1) @ np.linalg.inv(Kj).T) * z[:, None]
        cam = (pts @ Pj[:3, :3].T + Pj[:3, 3]) @ w2c[:3, :3].T + w2c[:3, 3]
        zc = cam[:, 2]
        front = zc > 1e-6
        uv = (cam[front] @ K.T)[:, :2] / zc[front, None]
        ui, vi = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        flat.append(vi[inside] * w + ui[inside])
        depth.append(zc[front][inside])
    out = np.zeros(h * w, np.float32)
    if flat:
        idx, z = np.concatenate(flat), np.concatenate(depth)
        order = np.lexsort((z, idx))  # by pixel, nearest first
        first = np.unique(idx[order], return_index=True)[1]
        out[idx[order][first]] = z[order][first]
    return out.reshape(h, w)
