"""Multi-view geometric consistency: keep depth that neighbouring keyframes' depth maps confirm."""

from __future__ import annotations

import torch

from .sweep import pixel_rays


def project(points: torch.Tensor, K: torch.Tensor, world_to_cam: torch.Tensor):
    """Pixel coordinates (..., 2) and depth (...) of world ``points`` (..., 3) in one camera."""
    cam = points @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    z = cam[..., 2]
    uv = (cam @ K.T)[..., :2] / z.clamp_min(1e-6)[..., None]
    return uv, z


def consistent_views(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                     others: torch.Tensor, K_others: torch.Tensor, pose_others: torch.Tensor,
                     max_pixels: float, max_rel_depth: float) -> torch.Tensor:
    """(H, W) number of the M depth maps ``others`` (M, H, W) that confirm ``depth`` (H, W):
    a pixel's point, projected into the other view, picks up that view's depth (nearest pixel);
    that point reprojected into this view must land within ``max_pixels`` of the pixel with a
    depth within ``max_rel_depth`` (relative). Depth 0 means none; poses camera-to-world."""
    M, h, w = others.shape
    rays = pixel_rays(K, h, w)  # (3, HW)
    pts = (rays * depth.reshape(1, -1)).T @ pose[:3, :3].T + pose[:3, 3]  # (HW, 3)
    w2c = torch.linalg.inv(pose_others)  # (M, 4, 4)
    cam = torch.einsum("mij,pj->mpi", w2c[:, :3, :3], pts) + w2c[:, None, :3, 3]
    z = cam[..., 2]
    uv = torch.einsum("mij,mpj->mpi", K_others, cam)[..., :2] / z.clamp_min(1e-6)[..., None]
    ui, vi = uv[..., 0].round().long(), uv[..., 1].round().long()
    inside = (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    flat = (vi.clamp(0, h - 1) * w + ui.clamp(0, w - 1))  # (M, HW)
    d_other = others.reshape(M, -1).gather(1, flat)
    pix = torch.stack([ui, vi, torch.ones_like(ui)], -1).to(depth)  # (M, HW, 3)
    back = torch.einsum("mij,mpj->mpi", torch.linalg.inv(K_others), pix) * d_other[..., None]
    world = torch.einsum("mij,mpj->mpi", pose_others[:, :3, :3], back) + pose_others[:, None, :3, 3]
    uv_back, z_back = project(world, K, torch.linalg.inv(pose))
    dev = depth.device
    v, u = torch.meshgrid(torch.arange(h, device=dev), torch.arange(w, device=dev), indexing="ij")
    here = torch.stack([u.reshape(-1), v.reshape(-1)], -1).to(depth)
    err = (uv_back - here).norm(dim=-1)
    d = depth.reshape(1, -1)
    rel = (z_back - d).abs() / d.clamp_min(1e-6)
    ok = inside & (d_other > 0) & (d > 0) & (err < max_pixels) & (rel < max_rel_depth)
    return ok.sum(0).reshape(h, w)
