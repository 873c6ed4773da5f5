"""Stereo-only fusion settings (#15): per-source and per-depth TSDF weights and the TSDF
smoothing before meshing apply to stereo depth (DepthFrames.source set) and never to sensor
depth."""

from __future__ import annotations

import numpy as np

from core.config import ReconstructionConfig
from core.depth.completion.params import COMPLETED, STEREO
from core.depth.keyframes import DepthFrames
from core.pipeline import fuse, mesh_smoothing
from tests.core.test_tsdf import WALL, K, pose, render, voxel_centers


class _Progress:
    def update(self, fraction: float, message: str = "") -> None:
        pass


def _zero_crossing(vol) -> float:
    """Depth of the fused wall's zero crossing on the optical axis."""
    c = voxel_centers(vol)
    t, w = vol.tsdf.numpy(), vol.weight.numpy()
    col = (np.abs(c[..., 0]) < 0.03) & (np.abs(c[..., 1]) < 0.03) & (w > 0)
    col &= np.abs(c[..., 2] - 2.03) < 0.1
    z, s = c[..., 2][col], t[col]
    order = np.argsort(z)
    return float(np.interp(0.0, -s[order], z[order]))


def test_completed_pixels_weigh_what_the_config_says_on_stereo_depth_only():
    # one keyframe's stereo sees the wall at 2.00 m, the other's completion fills it at 2.06 m
    depths = np.stack([render([(WALL[0], 2.0)], pose()), render([(WALL[0], 2.06)], pose())])
    source = np.stack([np.full(depths[0].shape, STEREO, np.uint8),
                       np.full(depths[0].shape, COMPLETED, np.uint8)])
    Ks, poses = np.stack([K, K]), np.stack([pose(), pose()])
    stereo = DepthFrames(depths, Ks, poses, ["a", "b"], color_camera=True, source=source)
    sensor = DepthFrames(depths, Ks, poses, ["a", "b"])
    half = ReconstructionConfig(stereo_completed_weight=0.5, stereo_weight_depth=0.0)
    z_half = _zero_crossing(fuse(stereo, half, "cpu", None, _Progress()))
    even = ReconstructionConfig(stereo_completed_weight=1.0, stereo_weight_depth=0.0)
    z_even = _zero_crossing(fuse(stereo, even, "cpu", None, _Progress()))
    z_sensor = _zero_crossing(fuse(sensor, half, "cpu", None, _Progress()))
    assert abs(z_even - 2.03) < 0.004, z_even
    assert abs(z_sensor - 2.03) < 0.004, z_sensor  # sensor depth: every pixel weighs 1
    assert abs(z_half - 2.02) < 0.004, z_half  # (2 * 2.00 + 2.06) / 3


def test_far_stereo_pixels_weigh_less_on_stereo_depth_only():
    # the near keyframe (2 m away) sees the wall at 2.00 m, one 2 m farther back at 2.06 m
    far = pose((0, 0, -2.0))
    depths = np.stack([render([(WALL[0], 2.0)], pose()), render([(WALL[0], 2.06)], far)])
    Ks, poses = np.stack([K, K]), np.stack([pose(), far])
    source = np.full(depths.shape, STEREO, np.uint8)
    stereo = DepthFrames(depths, Ks, poses, ["a", "b"], color_camera=True, source=source)
    sensor = DepthFrames(depths, Ks, poses, ["a", "b"])
    cfg = ReconstructionConfig(stereo_weight_depth=2.0)
    w_far = (2.0 / 4.06) ** 2
    expected = (2.0 + w_far * 2.06) / (1 + w_far)  # 2.012
    z_near = _zero_crossing(fuse(stereo, cfg, "cpu", None, _Progress()))
    z_off = _zero_crossing(fuse(stereo, ReconstructionConfig(stereo_weight_depth=0.0), "cpu",
                                None, _Progress()))
    z_sensor = _zero_crossing(fuse(sensor, cfg, "cpu", None, _Progress()))
    assert abs(z_near - expected) < 0.004, z_near
    assert abs(z_off - 2.03) < 0.004, z_off
    assert abs(z_sensor - 2.03) < 0.004, z_sensor


def test_stereo_weights_factors():
    from core.fusion.weights import MIN_DEPTH_WEIGHT, stereo_weights

    depth = np.array([[1.0, 2.0, 4.0, 100.0]], np.float32)
    source = np.array([[STEREO, STEREO, COMPLETED, STEREO]], np.uint8)
    (w,) = stereo_weights(depth[None], source[None], 0.5, 2.0)
    assert w.dtype == np.float32
    np.testing.assert_allclose(w, [[1.0, 1.0, 0.5 * 0.25, MIN_DEPTH_WEIGHT]], rtol=1e-6)
    assert stereo_weights(depth[None], source[None], 1.0, 0.0) is None  # all 1: no weights
    (w,) = stereo_weights(depth[None], source[None], 0.5, 0.0)
    np.testing.assert_allclose(w, [[1.0, 1.0, 0.5, 1.0]])


def test_mesh_smoothing_only_on_stereo_depth():
    depths = np.zeros((1, 4, 4), np.float32)
    cfg = ReconstructionConfig(stereo_smoothing=0.7)
    stereo = DepthFrames(depths, np.stack([K]), np.stack([pose()]), ["a"], True,
                         np.zeros((1, 4, 4), np.uint8))
    sensor = DepthFrames(depths, np.stack([K]), np.stack([pose()]), ["a"])
    assert mesh_smoothing(cfg, stereo) == {"smoothing": 0.7}
    assert mesh_smoothing(cfg, sensor) == {}
