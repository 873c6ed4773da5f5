"""The fast paths of the stereo and completion (core/depth/mvs, core/depth/completion) against
plain per-pixel reference versions of the same tests, on small random views: the affine
per-camera-pair maps, the checks on the pixels with depth only, the vectorised splat."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from core.depth.completion.fill import nearest_confident, nearest_confident_in_segment
from core.depth.completion.params import CompletionParams
from core.depth.completion.planes import _ransac_round, _refit, _solve3, rel_error
from core.depth.completion.views import check_fills, free_space_conflicts, splat_depth
from core.depth.mvs.consistency import consistent_views
from core.depth.mvs.refine import subbin_minimum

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


def reference_world_points(depth, K, pose):
    """(H*W, 3) pixel centres with homogeneous 1, and (H*W, 3) their world points at ``depth``."""
    h, w = depth.shape
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    pix = np.stack([u.ravel(), v.ravel(), np.ones(h * w)], 1)
    return pix, (pix @ np.linalg.inv(K).T) * depth.reshape(-1, 1) @ pose[:3, :3].T + pose[:3, 3]


def reference_project(pts, K, pose, h, w):
    """World ``pts`` in camera (``K``, ``pose``): camera depth, rounded pixel u, v, inside."""
    w2c = np.linalg.inv(pose)
    cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[:, 2]
    uv = (cam @ K.T)[:, :2] / np.maximum(z, 1e-6)[:, None]
    ui, vi = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    return z, ui, vi, (z > 1e-6) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)


def reference_consistent_views(depth, K, pose, others, K_others, pose_others, max_pixels,
                               max_rel_depth):
    """Every pixel, world points and back, the plain way (the test the fast path must keep)."""
    M, h, w = others.shape
    pix, pts = reference_world_points(depth, K, pose)
    count = np.zeros(h * w, int)
    for m in range(M):
        z, ui, vi, inside = reference_project(pts, K_others[m], pose_others[m], h, w)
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
    _, pts = reference_world_points(depth, K, pose)
    count = np.zeros(h * w, int)
    for m in range(M):
        z, ui, vi, inside = reference_project(pts, K_others[m], pose_others[m], h, w)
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


def reference_subbin_minimum(cost, inv0, step):
    D = cost.shape[0]
    idx = cost.argmin(0, keepdim=True)
    c1 = cost.gather(0, idx)
    c0 = cost.gather(0, (idx - 1).clamp_min(0))
    c2 = cost.gather(0, (idx + 1).clamp_max(D - 1))
    curv = c0 - 2 * c1 + c2
    interior = (idx > 0) & (idx < D - 1)
    off = torch.where(interior & (curv > 1e-6), 0.5 * (c0 - c2) / curv.clamp_min(1e-6),
                      torch.zeros_like(c1)).clamp(-0.5, 0.5)
    return idx, c1, (inv0 + (idx + off)[0] * step), interior


def test_subbin_minimum_takes_the_first_minimum_as_argmin():
    gen = torch.Generator().manual_seed(0)
    cost = (torch.rand((16, 20, 30), generator=gen) * 8).round() / 8  # many ties
    got = subbin_minimum(cost, 0.5, 0.1)
    want = reference_subbin_minimum(cost, 0.5, 0.1)
    for a, b in zip(got, want):
        assert torch.equal(a, b)


def reference_ransac_round(seg, u, v, z, n_seg, p, rng):
    """The plain version: each hypothesis's inliers counted by a bincount over all points."""
    count = np.bincount(seg, minlength=n_seg)
    order = np.argsort(seg, kind="stable")
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    offset = (rng.random((n_seg, p.hypotheses, 3)) * count[:, None, None]).astype(int)
    pick = order[np.minimum(start[:, None, None] + offset, len(seg) - 1)]
    A = np.stack([u[pick], v[pick], np.ones(pick.shape)], -1)
    hyp, ok = _solve3(A, 1.0 / z[pick])
    keys = rng.random(len(seg))
    sub = np.concatenate([np.flatnonzero(seg == s)[np.argsort(keys[seg == s], kind="stable")]
                          [:p.score_points] for s in range(n_seg)])
    s_seg, s_z = seg[sub], z[sub]
    s_x = np.stack([u[sub], v[sub], np.ones(len(sub))], 1)
    pz = np.einsum("nti,ni->nt", hyp[s_seg], s_x) * s_z[:, None]
    good = (np.abs(1.0 - pz) < p.inlier_rel_depth * np.maximum(pz, 1e-6)) & ok[s_seg]
    scores = np.stack([np.bincount(s_seg, weights=good[:, t], minlength=n_seg)
                       for t in range(p.hypotheses)], 1)
    coeffs = hyp[np.arange(n_seg), scores.argmax(1)]
    inlier = rel_error(coeffs[seg], u, v, z) < p.inlier_rel_depth
    refit, ok_fit = _refit(seg, u, v, 1.0 / z, inlier, n_seg)
    use = ok_fit & (np.bincount(seg, weights=inlier, minlength=n_seg) >= 3)
    coeffs = np.where(use[:, None], refit, coeffs)
    inlier = rel_error(coeffs[seg], u, v, z) < p.inlier_rel_depth
    n_in = np.bincount(seg, weights=inlier, minlength=n_seg)
    return coeffs, (n_in >= p.min_inliers) & (count >= 3), inlier


def test_ransac_round_equals_the_plain_version():
    rng = np.random.default_rng(5)
    n_seg = 12
    seg = rng.integers(0, n_seg - 2, 3000)  # the last two segments have no point
    seg[:3] = 9  # one with three points only
    u, v = rng.uniform(0, 256, len(seg)), rng.uniform(0, 192, len(seg))
    q = rng.normal(size=(n_seg, 3)) * [2e-4, 2e-4, 0.05] + [0, 0, 0.5]
    z = 1.0 / (q[seg, 0] * u + q[seg, 1] * v + q[seg, 2])
    z[rng.random(len(z)) < 0.3] *= rng.uniform(0.5, 1.5)  # outliers
    p = CompletionParams(score_points=50)
    got = _ransac_round(seg, u, v, z, n_seg, p, np.random.default_rng(1))
    want = reference_ransac_round(seg, u, v, z, n_seg, p, np.random.default_rng(1))
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)
    assert want[1].sum() >= 8  # planes were found: the comparison means something


def reference_nearest_in_segment(confident, segments):
    """One distance transform per segment over the whole image."""
    out = np.full(confident.shape, -1, np.int64)
    for s in np.unique(segments):
        inside = segments == s
        if (confident & inside).any():
            out[inside] = nearest_confident(confident & inside)[inside]
    return out


def test_nearest_confident_in_segment_equals_whole_image_transforms():
    rng = np.random.default_rng(2)
    segments = cv2.resize(rng.integers(0, 9, (6, 8)).astype(np.int32), (W, H),
                          interpolation=cv2.INTER_NEAREST)
    confident = (rng.random((H, W)) < 0.05) & (segments != segments[0, 0])  # one without
    got = nearest_confident_in_segment(confident, segments)
    np.testing.assert_array_equal(got, reference_nearest_in_segment(confident, segments))
    assert (got >= 0).mean() > 0.5 and (got < 0).any()
