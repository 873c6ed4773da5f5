"""The fast paths of the stereo and completion (core/depth/mvs, core/depth/completion) against
plain per-pixel reference versions of the same tests, on small random views: the affine
per-camera-pair maps, the checks on the pixels with depth only, the vectorised splat."""

from __future__ import annotations

import numpy as np
import torch

from core.depth.completion.params import CompletionParams
from core.depth.completion.views import check_fills, free_space_conflicts, splat_depth
from core.depth.mvs.consistency import consistent_views

H, W = 30, 40
K = np.array([[40.0, 0, 19.5], [0, 40.0, 14.5], [0, 0, 1]])


def _t(a):
    return torch.as_tensor(np.asarray(a), dtype=torch.float64)


def _rotation(rng, degrees: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(degrees) * rng.uniform(-1, 1)
    X = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * X + (1 - np.cos(a)) * X @ X


def views(seed: int, n: int = 5):
    """(depths (n, H, W) with holes, Ks (n, 3, 3), poses (n, 4, 4)): a slanted wall and a box
    in front of it, seen from nearby cameras, the depth with a little noise."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(1, n):
        poses[i, :3, :3] = _rotation(rng, 6)
        poses[i, :3, 3] = rng.uniform(-0.15, 0.15, 3)
    Ks = np.stack([K * [[1 + 0.02 * i], [1 + 0.02 * i], [1]] for i in range(n)])
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    depths = []
    for i in range(n):
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(Ks[i]).T @ poses[i, :3, :3].T
        o = poses[i, :3, 3]
        n_wall = np.array([0.2, 0.1, 1.0])
        t = (2.5 - o @ n_wall) / (rays @ n_wall)  # the wall n . x = 2.5
        p = o + rays * t[..., None]
        box = (np.abs(p[..., 0]) < 0.3) & (np.abs(p[..., 1]) < 0.3)
        t_box = (1.5 - o[2]) / rays[..., 2]
        pb = o + rays * t_box[..., None]
        in_box = (np.abs(pb[..., 0]) < 0.3) & (np.abs(pb[..., 1]) < 0.3)
        t = np.where(in_box, t_box, t)
        z = t * (rays @ poses[i, :3, :3])[..., 2]
        z = z * (1 + rng.normal(0, 0.01, z.shape))
        z[rng.random(z.shape) < 0.2] = 0
        del box
        depths.append(z)
    return np.stack(depths), Ks, poses


def reference_consistent_views(depth, K, pose, others, K_others, pose_others, max_pixels,
                               max_rel_depth):
    """Every pixel, world points and back, the plain way (the test the fast path must keep)."""
    M, h, w = others.shape
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], 1)
    pts = (pix @ np.linalg.inv(K).T) * depth.reshape(-1, 1) @ pose[:3, :3].T + pose[:3, 3]
    count = np.zeros(h * w, int)
    for m in range(M):
        w2c = np.linalg.inv(pose_others[m])
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        uv = (cam @ K_others[m].T)[:, :2] / np.maximum(z, 1e-6)[:, None]
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        d_other = others[m][vi.clip(0, h - 1), ui.clip(0, w - 1)]
        back = np.stack([ui, vi, np.ones(h * w)], 1) @ np.linalg.inv(K_others[m]).T
        world = (back * d_other[:, None]) @ pose_others[m][:3, :3].T + pose_others[m][:3, 3]
        c = world @ np.linalg.inv(pose)[:3, :3].T + np.linalg.inv(pose)[:3, 3]
        uv_back = (c @ K.T)[:, :2] / np.maximum(c[:, 2], 1e-6)[:, None]
        err = np.linalg.norm(uv_back - pix[:, :2], axis=1)
        d = depth.ravel()
        rel = np.abs(c[:, 2] - d) / np.maximum(d, 1e-6)
        count += inside & (d_other > 0) & (d > 0) & (err < max_pixels) & (rel < max_rel_depth)
    return count.reshape(h, w)


def reference_free_space(depth, K, pose, others, K_others, pose_others, rel):
    M, h, w = others.shape
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], 1)
    pts = (pix @ np.linalg.inv(K).T) * depth.reshape(-1, 1) @ pose[:3, :3].T + pose[:3, 3]
    count = np.zeros(h * w, int)
    for m in range(M):
        w2c = np.linalg.inv(pose_others[m])
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        z = cam[:, 2]
        uv = (cam @ K_others[m].T)[:, :2] / np.maximum(z, 1e-6)[:, None]
        ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        inside = (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        seen = others[m][vi.clip(0, h - 1), ui.clip(0, w - 1)]
        count += inside & (seen > 0) & (depth.ravel() > 0) & (z < seen * (1 - rel))
    return count.reshape(h, w)


def reference_splat(depths, Ks, poses, K, pose, shape):
    h, w = shape
    out = np.full((h, w), np.inf)
    for d, Kj, Pj in zip(depths, Ks, poses):
        for v, u in zip(*np.nonzero(d > 0)):
            X = Pj[:3, :3] @ (np.linalg.inv(Kj) @ [u, v, 1.0] * d[v, u]) + Pj[:3, 3]
            c = np.linalg.inv(pose)[:3, :3] @ X + np.linalg.inv(pose)[:3, 3]
            if c[2] <= 1e-6:
                continue
            q = K @ c
            ui, vi = int(np.round(q[0] / c[2])), int(np.round(q[1] / c[2]))
            if 0 <= ui < w and 0 <= vi < h:
                out[vi, ui] = min(out[vi, ui], c[2])
    return np.where(np.isfinite(out), out, 0).astype(np.float32)


def test_consistent_views_equals_the_per_pixel_reference():
    total = 0
    for seed in range(3):
        depths, Ks, poses = views(seed)
        for tol in ((1.5, 0.02), (3.0, 0.05)):
            got = consistent_views(_t(depths[0]), _t(Ks[0]), _t(poses[0]), _t(depths[1:]),
                                   _t(Ks[1:]), _t(poses[1:]), *tol).numpy()
            want = reference_consistent_views(depths[0], Ks[0], poses[0], depths[1:], Ks[1:],
                                              poses[1:], *tol)
            np.testing.assert_array_equal(got, want)
            total += want.sum()
    assert total > 1000  # the views do confirm each other: the comparison means something


def test_free_space_and_check_fills_equal_the_references():
    p = CompletionParams()
    for seed in range(3):
        depths, Ks, poses = views(seed)
        near = depths * 0.9  # in front of what the other views measured: conflicts
        for here in (depths[0], near[0]):
            got = free_space_conflicts(_t(here), _t(Ks[0]), _t(poses[0]), _t(depths[1:]),
                                       _t(Ks[1:]), _t(poses[1:]), p.free_space_rel).numpy()
            want = reference_free_space(here, Ks[0], poses[0], depths[1:], Ks[1:], poses[1:],
                                        p.free_space_rel)
            np.testing.assert_array_equal(got, want)
        assert want.sum() > 100
        # check_fills on a subset of pixels: the two references there, False elsewhere.
        rng = np.random.default_rng(seed)
        stereo = np.where(rng.random(depths.shape) < 0.5, depths, 0)
        pixels = rng.random(depths[0].shape) < 0.6
        nb = np.arange(1, len(depths))
        ok = check_fills(0, nb, depths[0], depths, stereo, Ks, poses, p, torch.device("cpu"),
                         pixels)
        agree = reference_consistent_views(depths[0], Ks[0], poses[0], depths[1:], Ks[1:],
                                           poses[1:], p.agree_pixels, p.agree_rel_depth)
        free = reference_free_space(depths[0], Ks[0], poses[0], stereo[1:], Ks[1:], poses[1:],
                                    p.free_space_rel)
        want = pixels & (depths[0] > 0) & (agree >= p.agree_views) & (free == 0)
        np.testing.assert_array_equal(ok, want)
        assert want.sum() > 100 and (~want & pixels & (depths[0] > 0)).sum() > 10


def test_splat_depth_equals_the_per_point_reference():
    for seed in range(2):
        depths, Ks, poses = views(seed)
        got = splat_depth(depths[1:], Ks[1:], poses[1:], Ks[0], poses[0], (H, W))
        want = reference_splat(depths[1:], Ks[1:], poses[1:], Ks[0], poses[0], (H, W))
        np.testing.assert_array_equal(got, want)
        assert (want > 0).mean() > 0.5
