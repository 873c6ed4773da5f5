"""TSDF fusion (core/fusion/tsdf.py) on analytic plane depth, against a naive dense reference."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from core.config import ReconstructionConfig
from core.depth import MAX_DEPTH_M
from core.errors import EmptyResultError, MemoryBudgetError
from core.fusion.tsdf import (
    TSDFParams,
    TSDFVolume,
    default_memory_budget,
    estimate_bounds,
    estimate_volume_bytes,
    fuse_tsdf,
)

# 320x240 with a 240 px focal length. Nearest-pixel depth lookup puts sawtooth errors of up to
# half a pixel's depth change on surfaces seen at grazing angles; at 160x120 the floor normals
# wander by 2-6 degrees, at this size by ~1 degree, at 640x480 by ~0.5 degrees.
W, H = 320, 240
K = np.array([[240.0, 0, 159.5], [0, 240.0, 119.5], [0, 0, 1]])
# World = the first camera's frame (OpenCV: x right, y down, z forward).
WALL = (np.array([0.0, 0.0, -1.0]), 2.0)  # z = 2, normal toward the cameras
FLOOR = (np.array([0.0, -1.0, 0.0]), 0.5)  # y = 0.5 (below the cameras), normal up (-y)


def rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])}[axis]


def pose(t=(0, 0, 0), yaw=0.0, pitch=0.0) -> np.ndarray:
    p = np.eye(4)
    p[:3, :3] = rot("y", yaw) @ rot("x", pitch)
    p[:3, 3] = t
    return p


def render(planes, cam_to_world: np.ndarray, K=K, size=(W, H)) -> np.ndarray:
    """Exact z-depth (H, W) of the nearest plane along each pixel centre's ray; 0 for none."""
    w, h = size
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    R, c = cam_to_world[:3, :3], cam_to_world[:3, 3]
    dirs = rays @ R.T
    depth = np.full((h, w), np.inf)
    for n, d in planes:
        denom = dirs @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = -(n @ c + d) / denom
        depth = np.where((s > 0) & (s < depth), s, depth)
    return np.where(np.isfinite(depth), depth, 0).astype(np.float32)


# Looking slightly down (negative pitch tilts the optical axis toward +y, the floor).
POSES = [pose(pitch=-10), pose((0.2, 0, 0.1), yaw=5, pitch=-8),
         pose((-0.25, -0.05, 0.2), yaw=-6, pitch=-14), pose((0.1, 0.1, -0.1), pitch=-5),
         pose((-0.1, 0, 0.3), yaw=3, pitch=-12)]


def scene(planes=(WALL, FLOOR), poses=POSES):
    depths = np.stack([render(planes, p) for p in poses])
    return depths, np.stack([K] * len(poses)), np.stack(poses)


def voxel_centers(vol: TSDFVolume) -> np.ndarray:
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in vol.dims], indexing="ij"), -1)
    return vol.origin + idx * vol.voxel_size


def naive_dense(depths, Ks, poses, vol: TSDFVolume, band_only: bool):
    """Per voxel and frame, every voxel projected: count of observations (all with sdf > -trunc
    in the frustum, or only those with |sdf| < trunc) -- the reference for block coverage."""
    pts = voxel_centers(vol).reshape(-1, 3)
    count = np.zeros(len(pts))
    for d, Kf, p in zip(depths, Ks, poses):
        R, t = p[:3, :3], p[:3, 3]
        pc = (pts - t) @ R
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(Kf[0, 0] * pc[:, 0] / z + Kf[0, 2] + 0.5)
            v = np.floor(Kf[1, 1] * pc[:, 1] / z + Kf[1, 2] + 0.5)
        ok = (z > vol.trunc) & (u >= 0) & (u < d.shape[1]) & (v >= 0) & (v < d.shape[0])
        dd = np.zeros(len(pts))
        dd[ok] = d[v[ok].astype(int), u[ok].astype(int)]
        sdf = dd - z
        ok &= (dd > 0) & (dd <= vol.max_depth) & (sdf > -vol.trunc)
        if band_only:
            ok &= sdf < vol.trunc
        count += ok
    return count.reshape(vol.dims)


def test_params_defaults():
    p = TSDFParams()
    assert p.voxel_size == 0.04 and p.trunc_voxels == 3 and p.max_depth == MAX_DEPTH_M
    assert ReconstructionConfig().tsdf_params().max_depth == MAX_DEPTH_M  # one default
    assert p.weight_cap == 100 and abs(p.trunc - 0.12) < 1e-12
    assert 0 < p.memory_budget_bytes <= 4 * 2**30
    assert default_memory_budget() <= 4 * 2**30


def test_bounds_come_from_depth_and_cameras():
    d = render([WALL], pose())
    lo, hi = estimate_bounds(d[None], K[None], pose()[None], max_depth=3.0)
    # Fronto-parallel wall at z = 2: x from (0 - cx)/f * 2 to (w-1 - cx)/f * 2.
    assert np.allclose(lo, [-159.5 / 240 * 2, -119.5 / 240 * 2, 2.0], atol=1e-4)
    assert np.allclose(hi, [159.5 / 240 * 2, 119.5 / 240 * 2, 2.0], atol=1e-4)
    lo2, hi2 = estimate_bounds(d[None], K[None], pose()[None], max_depth=3.0, pad=0.12)
    assert np.allclose(lo2, lo - 0.12) and np.allclose(hi2, hi + 0.12)
    # A moved camera moves the bounds.
    p = pose((1.0, 0, 0))
    lo3, _ = estimate_bounds(render([WALL], p)[None], K[None], p[None], max_depth=3.0)
    assert abs(lo3[0] - (lo[0] + 1.0)) < 1e-4


def test_max_depth_is_respected():
    far_wall = (np.array([0.0, 0.0, -1.0]), 3.5)
    d = render([far_wall], pose())
    d[:, : W // 2] = 2.0  # left half at 2 m, right half at 3.5 m
    with pytest.raises(EmptyResultError):
        estimate_bounds(render([far_wall], pose())[None], K[None], pose()[None], max_depth=3.0)
    _, hi = estimate_bounds(d[None], K[None], pose()[None], max_depth=3.0)
    assert hi[2] == pytest.approx(2.0)
    vol = fuse_tsdf(d[None], K[None], pose()[None], TSDFParams(max_depth=3.0), device="cpu")
    centers = voxel_centers(vol)
    observed = vol.weight.numpy() > 0
    assert observed.any()
    # Nothing is observed from the 3.5 m half (its voxels would sit at z ~ 3.4-3.6 m).
    assert centers[observed][:, 2].max() <= 2.0 + vol.trunc + vol.voxel_size


def test_plane_tsdf_values_and_weights():
    depths, Ks, poses = scene([WALL], [pose()])
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(voxel_size=0.04), device="cpu")
    assert vol.tsdf.dtype == torch.float32 and vol.tsdf.shape == vol.dims
    c = voxel_centers(vol)
    w = vol.weight.numpy()
    t = vol.tsdf.numpy()
    obs = w > 0
    assert obs.sum() > 1000
    assert set(np.unique(w[obs])) == {1.0}
    # Fronto-parallel wall seen from z = 0: sdf = 2 - z exactly.
    expect = np.clip((2.0 - c[..., 2]) / vol.trunc, -1, 1)
    assert np.abs(t[obs] - expect[obs]).max() < 1e-4
    # Only voxels with sdf > -trunc are observed; unobserved keep tsdf = 1.
    assert (c[obs][:, 2] < 2.0 + vol.trunc + 1e-6).all()
    assert (t[~obs] == 1).all()
    assert (t >= -1).all() and (t <= 1).all()


def test_block_update_covers_the_truncation_band():
    """Every band observation of a naive dense update (all voxels projected every frame) is made,
    and nothing outside that dense update is touched."""
    depths, Ks, poses = scene()
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(voxel_size=0.05), device="cpu")
    w = vol.weight.numpy()
    band = naive_dense(depths, Ks, poses, vol, band_only=True)
    full = naive_dense(depths, Ks, poses, vol, band_only=False)
    assert band.sum() > 10000
    assert (w >= band).all(), f"{int((w < band).sum())} band observations missed"
    assert (w <= full).all()


def test_weights_capped_and_running_average():
    depths, Ks, poses = scene([WALL], [pose()] * 5)
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(weight_cap=3), device="cpu")
    assert vol.weight.max().item() == 3
    # Identical frames: the average equals the single observation.
    one = fuse_tsdf(depths[:1], Ks[:1], poses[:1], TSDFParams(weight_cap=3), device="cpu")
    assert torch.allclose(vol.tsdf, one.tsdf, atol=1e-6)


def test_features_are_weighted_averages():
    depths, Ks, poses = scene()
    n = len(depths)
    feats = np.zeros((n, 2, H, W), dtype=np.float32)
    for i in range(n):
        feats[i, 0] = i  # constant per frame
        feats[i, 1] = 1.0
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(), features=feats, device="cpu")
    assert vol.features.shape == (2, *vol.dims)
    w = vol.weight.numpy()
    f = vol.features.numpy()
    all_frames = w == n
    assert all_frames.sum() > 100
    assert np.allclose(f[0][all_frames], np.mean(np.arange(n)), atol=1e-5)
    assert np.allclose(f[1][w > 0], 1.0, atol=1e-5)
    # Voxels seen by the first frame only carry 0; in general the value lies in [0, n-1].
    assert (f[0][w > 0] >= -1e-6).all() and (f[0][w > 0] <= n - 1 + 1e-6).all()
    with pytest.raises(ValueError):
        vol.integrate(depths[0], Ks[0], poses[0])  # features missing


def test_online_integration_matches_batch():
    depths, Ks, poses = scene()
    batch = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu")
    online = TSDFVolume.allocate(batch.origin, batch.dims, TSDFParams(), device="cpu")
    for d, k, p in zip(depths, Ks, poses):
        online.integrate(torch.from_numpy(d), k, p)
    assert online.frames_integrated == len(depths)
    assert torch.equal(online.tsdf, batch.tsdf) and torch.equal(online.weight, batch.weight)


def test_memory_budget_refusal_gives_advice():
    depths, Ks, poses = scene()
    params = TSDFParams(voxel_size=0.01, memory_budget_bytes=80 * 2**20)
    with pytest.raises(MemoryBudgetError) as err:
        fuse_tsdf(depths, Ks, poses, params, device="cpu")
    msg = str(err.value)
    assert "voxels" in msg and "GiB" in msg and "--max-depth" in msg
    fit = float(re.search(r"voxel size of ([0-9.]+) m", msg).group(1))
    assert fit > 0.01
    # The suggested voxel size fits the same budget.
    fuse_tsdf(depths, Ks, poses, TSDFParams(voxel_size=fit, memory_budget_bytes=80 * 2**20),
              device="cpu")
    assert estimate_volume_bytes((100, 100, 100), 2) > estimate_volume_bytes((100, 100, 100), 0)


def test_empty_input_raises():
    with pytest.raises(EmptyResultError):
        fuse_tsdf(np.zeros((0, H, W), np.float32), np.zeros((0, 3, 3)), np.zeros((0, 4, 4)))
    with pytest.raises(EmptyResultError, match="depth scale"):
        fuse_tsdf(np.zeros((2, H, W), np.float32), np.stack([K] * 2), np.stack([pose()] * 2))


def test_progress_reports_fractions():
    depths, Ks, poses = scene()
    seen = []
    fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu", progress=lambda f, m: seen.append(f))
    assert seen and seen[-1] == 1.0 and all(0 < f <= 1 for f in seen)


def test_non_finite_depth_is_invalid_and_close_surfaces_are_safe():
    d = render([WALL], pose())
    bad = d.copy()
    bad[:, :40] = np.nan
    bad[:, 40:80] = np.inf
    vol = fuse_tsdf(bad[None], K[None], pose()[None], TSDFParams(), device="cpu")
    assert torch.isfinite(vol.tsdf).all() and torch.isfinite(vol.weight).all()
    ref = fuse_tsdf(d[None], K[None], pose()[None], TSDFParams(), device="cpu")
    assert 0 < vol.weight.sum() < ref.weight.sum()
    # A wall 15 cm in front of the camera: blocks reach behind the camera plane (z <= 0), and
    # voxels within trunc of it must not be updated.
    near_wall = (np.array([0.0, 0.0, -1.0]), 0.15)
    dn = render([near_wall], pose())
    vol = fuse_tsdf(dn[None], K[None], pose()[None], TSDFParams(), device="cpu")
    c = voxel_centers(vol)
    obs = vol.weight.numpy() > 0
    assert obs.any() and (c[obs][:, 2] > vol.trunc - 1e-6).all()
    t = vol.tsdf.numpy()
    expect = np.clip((0.15 - c[..., 2]) / vol.trunc, -1, 1)
    assert np.abs(t[obs] - expect[obs]).max() < 1e-4


def test_from_dense_round_trip():
    rng = np.random.default_rng(1)
    t = rng.uniform(-1, 1, (13, 9, 10)).astype(np.float32)
    w = rng.integers(0, 5, (13, 9, 10)).astype(np.float32)
    f = rng.normal(size=(2, 13, 9, 10)).astype(np.float32)
    vol = TSDFVolume.from_dense(np.zeros(3), 0.04, t, w, f)
    assert vol.dims == (16, 16, 16) and vol.n_features == 2
    assert np.array_equal(vol.tsdf.numpy()[:13, :9, :10], t)
    assert np.array_equal(vol.weight.numpy()[:13, :9, :10], w)
    assert np.array_equal(vol.features.numpy()[:, :13, :9, :10], f)
    assert (vol.weight.numpy()[13:] == 0).all() and (vol.tsdf.numpy()[13:] == 1).all()


def test_feature_channel_and_out_of_volume_points():
    depths, Ks, poses = scene()
    feats = np.stack([np.stack([np.full((H, W), i, np.float32), np.ones((H, W), np.float32)])
                      for i in range(len(depths))])
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(), features=feats, device="cpu")
    assert torch.equal(vol.feature_channel(1), vol.features[1])
    with pytest.raises(IndexError):
        vol.feature_channel(2)
    # A small volume on the same grid around the wall's centre: the rest of each frame falls
    # outside; where both volumes made the same observations they agree.
    k0 = np.round((np.array([-0.3, -0.3, 1.8]) - vol.origin) / vol.voxel_size).astype(int)
    assert (k0 >= 0).all() and (k0 + 8 <= np.array(vol.dims)).all()
    small = TSDFVolume.allocate(vol.origin + k0 * vol.voxel_size, (16, 16, 8), TSDFParams(),
                                device="cpu")
    for d, k, p in zip(depths, Ks, poses):
        small.integrate(d, k, p)
    region = tuple(slice(a, a + n) for a, n in zip(k0, small.dims))
    big_w, big_t = vol.weight.numpy()[region], vol.tsdf.numpy()[region]
    w, t = small.weight.numpy(), small.tsdf.numpy()
    assert w.shape == big_w.shape
    same = (w == big_w) & (w > 0)
    assert same.sum() > 500
    assert np.abs(t[same] - big_t[same]).max() < 1e-5


def test_pixel_weights_weigh_the_running_average():
    """Per-pixel weights (depth source, #15): all ones change nothing; a wall seen at 2.00 m with
    weight 3 and at 2.06 m with weight 1 fuses to their weighted mean; weight 0 pixels make no
    observation; a fractional first weight replaces the unobserved value."""
    near, far = (WALL[0], 2.0), (WALL[0], 2.06)
    d_near, d_far = render([near], pose()), render([far], pose())
    depths = np.stack([d_near, d_far])
    Ks, poses = np.stack([K, K]), np.stack([pose(), pose()])
    plain = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu")
    ones = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu",
                     weights=np.ones_like(depths))
    assert torch.equal(plain.tsdf, ones.tsdf) and torch.equal(plain.weight, ones.weight)

    weights = np.stack([np.full((H, W), 3.0, np.float32), np.ones((H, W), np.float32)])
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu", weights=weights)
    c = voxel_centers(vol)
    t, w = vol.tsdf.numpy(), vol.weight.numpy()
    both = (w == 4.0) & (np.abs(c[..., 0]) < 0.3) & (np.abs(c[..., 1]) < 0.3)
    both &= np.abs(c[..., 2] - 2.03) < 0.08  # inside both frames' truncation band
    assert both.sum() > 50
    s_near = np.clip((2.0 - c[..., 2]) / vol.trunc, -1, 1)
    s_far = np.clip((2.06 - c[..., 2]) / vol.trunc, -1, 1)
    assert np.abs(t[both] - (3 * s_near + s_far)[both] / 4).max() < 1e-4
    # The zero crossing moved to the weighted mean, 2.015 m, not the plain mean 2.03 m.
    col = (np.abs(c[..., 0]) < 0.03) & (np.abs(c[..., 1]) < 0.03) & (w == 4.0)
    zc, tc = c[..., 2][col], t[col]
    order = np.argsort(zc)
    z0 = np.interp(0.0, -tc[order], zc[order])
    assert abs(z0 - 2.015) < 0.005, z0

    # Weight 0 on the left half of the second frame: only the first frame observed there.
    half = np.ones((2, H, W), np.float32)
    half[1, :, : W // 2] = 0.0
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu", weights=half)
    w = vol.weight.numpy()
    left = (c[..., 0] < -0.2) & (np.abs(c[..., 2] - 2.0) < 0.05) & (w > 0)
    right = (c[..., 0] > 0.2) & (np.abs(c[..., 2] - 2.0) < 0.05) & (w > 0)
    assert left.sum() > 50 and right.sum() > 50
    assert (w[left] == 1).all() and (w[right] == 2).all()

    # A first observation of weight 0.5 is the observation itself (not half-way to +1).
    vol = fuse_tsdf(depths[:1], Ks[:1], poses[:1], TSDFParams(), device="cpu",
                    weights=np.full((1, H, W), 0.5, np.float32))
    obs = vol.weight.numpy() > 0
    assert np.allclose(vol.weight.numpy()[obs], 0.5)
    assert np.abs(vol.tsdf.numpy()[obs] - s_near[obs]).max() < 1e-4
    with pytest.raises(ValueError, match="weight"):
        fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu", weights=weights[:1])
    with pytest.raises(ValueError, match="weights"):
        vol.integrate(depths[0], K, pose(), weights=np.ones((H, W + 1), np.float32))
