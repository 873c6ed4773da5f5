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


def check_fills(i: int, nb: np.ndarray, completed: np.ndarray, stereo: np.ndarray,
                Ks: np.ndarray, poses: np.ndarray, params, dev: torch.device) -> np.ndarray:
    """(H, W) bool: the pixels of keyframe ``i``'s ``completed`` depth that pass both checks
    against keyframes ``nb`` (``stereo`` is the confident stereo depth alone)."""
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64, device=dev)
    d = t(completed[i])
    agree = consistent_views(d, t(Ks[i]), t(poses[i]), t(completed[nb]), t(Ks[nb]), t(poses[nb]),
                             params.agree_pixels, params.agree_rel_depth)
    conflict = free_space_conflicts(d, t(Ks[i]), t(poses[i]), t(stereo[nb]), t(Ks[nb]),
                                    t(poses[nb]), params.free_space_rel)
    return ((agree >= min(params.agree_views, len(nb))) & (conflict == 0)).cpu().numpy()
