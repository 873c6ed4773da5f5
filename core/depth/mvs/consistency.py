"""Multi-view geometric consistency: keep depth that neighbouring keyframes' depth maps confirm.

A pixel (u, v) at depth d of one camera lands in another camera at d A [u, v, 1] + b: one 3x3
matrix and one vector per pair of cameras (:func:`pair_maps`), so the checks below cost a few
multiply-adds per pixel and view, and run only on the pixels that have depth.
"""

from __future__ import annotations

import numpy as np
import torch


def pair_maps(K_from: torch.Tensor, pose_from: torch.Tensor, K_to: torch.Tensor,
              pose_to: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 3, 3) A and (..., 3) b such that a pixel [u, v, 1] of camera ``from`` at depth d has
    (K_to x, K_to y, z) = d A [u, v, 1] + b in camera ``to`` (x, y, z its camera coordinates);
    poses camera-to-world, batched over the leading dimensions."""
    # numpy's: torch.broadcast_shapes takes seconds on its first call (an import)
    shape = np.broadcast_shapes(K_from.shape[:-2], pose_from.shape[:-2], K_to.shape[:-2],
                                pose_to.shape[:-2])
    w2c = torch.linalg.inv(pose_to)
    R = w2c[..., :3, :3] @ pose_from[..., :3, :3]  # from-camera axes in to-camera coordinates
    t = (w2c[..., :3, :3] @ pose_from[..., :3, 3:])[..., 0] + w2c[..., :3, 3]
    t = t.expand(shape + (3,))
    A = (R @ torch.linalg.inv(K_from)).expand(shape + (3, 3))
    K2 = K_to[..., :2, :].expand(shape + (2, 3))
    A = torch.cat([K2 @ A, A[..., 2:, :]], -2)
    b = torch.cat([(K2 @ t[..., None])[..., 0], t[..., 2:]], -1)
    return A, b


def map_pixels(A: torch.Tensor, b: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
               d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixel coordinates x, y and depth z (each (M, N)) in M cameras of N pixels ``u``, ``v``
    at depth ``d``, by the maps of :func:`pair_maps` (A (M, 3, 3), b (M, 3)); ``u``, ``v``, ``d``
    (N,) shared by every camera or (M, N) one set per camera."""
    x, y, z = ((A[:, r, 0:1] * u + A[:, r, 1:2] * v + A[:, r, 2:3]) * d + b[:, r:r + 1]
               for r in range(3))
    zc = z.clamp_min(1e-6)
    return x / zc, y / zc, z


def nearest_pixel(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, h: int, w: int):
    """(rounded column, rounded row, flat index clamped into the image, inside) of the
    projections ``x``, ``y`` at depth ``z``: inside means in front of the camera and on the
    image."""
    ui, vi = x.round().long(), y.round().long()
    inside = (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    flat = vi.clamp(0, h - 1) * w + ui.clamp(0, w - 1)
    return ui, vi, flat, inside


def confirmed(u: torch.Tensor, v: torch.Tensor, d: torch.Tensor, K: torch.Tensor,
              pose: torch.Tensor, others: torch.Tensor, K_others: torch.Tensor,
              pose_others: torch.Tensor, max_pixels: float, max_rel_depth: float,
              forward=None) -> torch.Tensor:
    """(N,) number of the M depth maps ``others`` (M, H, W) that confirm the N pixels ``u``,
    ``v`` (float, integer valued) at depth ``d`` > 0 of this camera (the test of
    :func:`consistent_views`); ``forward`` the pixels' :func:`nearest_pixel` in the other views
    when already computed."""
    M, h, w = others.shape
    if forward is None:
        A, b = pair_maps(K, pose, K_others, pose_others)
        forward = nearest_pixel(*map_pixels(A, b, u, v, d), h, w)
    ui, vi, flat, inside = forward
    d_other = others.reshape(M, -1).gather(1, flat)
    A, b = pair_maps(K_others, pose_others, K, pose)
    x, y, z_back = map_pixels(A, b, ui.to(d.dtype), vi.to(d.dtype), d_other)
    err2 = (x - u) ** 2 + (y - v) ** 2
    rel = (z_back - d).abs() / d.clamp_min(1e-6)
    ok = inside & (d_other > 0) & (err2 < max_pixels * max_pixels) & (rel < max_rel_depth)
    return ok.sum(0)


def consistent_views(depth: torch.Tensor, K: torch.Tensor, pose: torch.Tensor,
                     others: torch.Tensor, K_others: torch.Tensor, pose_others: torch.Tensor,
                     max_pixels: float, max_rel_depth: float) -> torch.Tensor:
    """(H, W) number of the M depth maps ``others`` (M, H, W) that confirm ``depth`` (H, W):
    a pixel's point, projected into the other view, picks up that view's depth (nearest pixel);
    that point reprojected into this view must land within ``max_pixels`` of the pixel with a
    depth within ``max_rel_depth`` (relative). Depth 0 means none; poses camera-to-world."""
    h, w = depth.shape
    flat = torch.nonzero(depth.reshape(-1) > 0)[:, 0]
    out = torch.zeros(h * w, dtype=torch.long, device=depth.device)
    if len(flat):
        u, v = (flat % w).to(depth.dtype), (flat // w).to(depth.dtype)
        out[flat] = confirmed(u, v, depth.reshape(-1)[flat], K, pose, others, K_others,
                              pose_others, max_pixels, max_rel_depth)
    return out.reshape(h, w)
