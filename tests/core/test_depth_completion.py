"""Planar completion of stereo depth (core/depth/completion) on an analytic room corner: a plain
wall with a few textured patches, a textured floor and a plain panel no view has texture on; real
stereo (core/depth/mvs) first, then the completion, scored against the exact depth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from core.depth.completion import COMPLETED, NONE, STEREO, CompletionParams, complete_depths
from core.depth.completion.planes import fit_segment_planes
from core.depth.completion.views import free_space_conflicts
from core.depth.mvs.neighbours import select_sources
from core.depth.mvs.params import MVSParams
from core.depth.mvs.stereo import stereo_depths
from core.errors import MemoryBudgetError

SIZE = (128, 96)
K = np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]])
WALL_Z, FLOOR_Y = 3.0, 1.2  # camera-frame world: x right, y down (floor below), z forward
PATCH = 0.25  # textured squares of this size (m) on the wall, one per metre
RNG = np.random.default_rng(3)
NOISE = cv2.GaussianBlur(RNG.random((800, 800), dtype=np.float32), (0, 0), 1.5) * 3 - 1


def _texture(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    mx, my = ((a + 4) / 0.01).astype(np.float32), ((b + 4) / 0.01).astype(np.float32)
    return cv2.remap(NOISE, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def render(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(RGB image in [0, 1], z-depth) of one camera: a plain light wall (z = 3) with textured
    squares, a textured floor (y = 1.2); the wall is light green, the floor grey."""
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    d = rays @ pose[:3, :3].T
    o = pose[:3, 3]
    with np.errstate(divide="ignore"):
        t_wall = np.where(d[..., 2] > 0, (WALL_Z - o[2]) / d[..., 2], np.inf)
        t_floor = np.where(d[..., 1] > 0, (FLOOR_Y - o[1]) / d[..., 1], np.inf)
    t = np.minimum(t_wall, t_floor)
    p = o + d * t[..., None]
    wall = t_wall <= t_floor
    patch = (np.mod(p[..., 0], 1.0) < PATCH) & (np.mod(p[..., 1], 1.0) < PATCH)
    tex = np.where(wall, _texture(p[..., 0], p[..., 1]), _texture(p[..., 0] + 3.0, p[..., 2]))
    grey = np.where(wall & ~patch, 0.0, 0.25 * np.clip(tex, -1, 1))
    base = np.where(wall[..., None], [0.55, 0.7, 0.55], [0.5, 0.5, 0.5])
    rgb = np.clip(base + grey[..., None], 0, 1).astype(np.float32)
    return rgb, (t * rays[..., 2]).astype(np.float32)


def poses(n: int = 7) -> np.ndarray:
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, 0, 3] = np.linspace(-0.3, 0.3, n)
    out[:, 1, 3] = 0.05 * np.sin(np.arange(n))
    return out


def to_grey(rgb):
    return (rgb @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.float32)


@pytest.fixture(scope="module")
def scene():
    P = poses()
    colors, depths = zip(*[render(p) for p in P])
    Ks = np.repeat(K[None], len(P), 0)
    stereo = stereo_depths(lambda i: to_grey(colors[i]), Ks, P, SIZE, list(range(len(P))))
    return np.stack(colors), np.stack(depths), P, Ks, stereo


def neighbours(P, Ks):
    p = MVSParams(n_sources=4, min_baseline=0.0)
    return select_sources(np.arange(len(P)), Ks, P, SIZE, p)


def complete(scene, **kw):
    colors, _, P, Ks, stereo = scene
    return complete_depths(stereo.depths, lambda i: colors[i], Ks, P, neighbours(P, Ks),
                           (0.25, 5.0), CompletionParams(**kw))


@pytest.fixture(scope="module")
def completed(scene):
    return complete(scene)


def test_completion_fills_the_plain_wall_accurately(scene, completed):
    _, gt, _, _, stereo = scene
    before = (stereo.depths > 0).mean()
    after = (completed.depths > 0).mean()
    assert before < 0.6  # the plain wall has no confident stereo depth
    assert after > before + 0.25
    filled = completed.source == COMPLETED
    err = np.abs(completed.depths[filled] - gt[filled]) / gt[filled]
    ok = stereo.depths > 0
    stereo_err = np.abs(stereo.depths[ok] - gt[ok]) / gt[ok]
    # the fills are as good as the stereo they come from (about 1.5% AbsRel here)
    assert np.median(err) < 0.02 and np.median(err) < 1.2 * np.median(stereo_err)
    assert (err < 0.05).mean() > 0.9


def test_sources_mark_every_pixel(scene, completed):
    _, _, _, _, stereo = scene
    s = completed.source
    assert set(np.unique(s)) <= {NONE, STEREO, COMPLETED}
    # stereo stays stereo unless off every plane of a segment its planes explain (dropped)
    assert not ((s == STEREO) & (stereo.depths <= 0)).any()
    assert (s == STEREO).sum() > 0.9 * (stereo.depths > 0).sum()
    kept = complete(scene, drop_off_plane_share=0.0)
    assert np.array_equal(kept.source == STEREO, stereo.depths > 0)
    assert np.array_equal(s != NONE, completed.depths > 0)
    # stereo pixels that are plane inliers move onto the plane (snap_stereo), within the inlier
    # tolerance; without snapping they keep their stereo depth
    st = s == STEREO
    moved = np.abs(completed.depths[st] - stereo.depths[st]) / stereo.depths[st]
    tol = CompletionParams().inlier_rel_depth
    assert moved.max() < tol * 1.01 and (moved > 0).mean() > 0.3
    plain = complete(scene, snap_stereo=False)
    plain_st = plain.source == STEREO
    assert np.array_equal(plain.depths[plain_st], stereo.depths[plain_st])


def test_off_plane_stereo_is_dropped_and_filled_from_the_plane(scene, completed):
    """Stereo pixels pushed 6-12% off the floor (a blob, as the matching window smears depth
    across an edge) are no longer stereo; what fills them lies closer to the floor."""
    colors, gt, P, Ks, stereo = scene
    depths = stereo.depths.copy()
    blob = np.zeros(depths.shape, bool)
    blob[:, 89:93, 40:48] = True  # floor rows of every keyframe, under min_inliers pixels
    blob &= depths > 0
    assert blob.sum() > 80
    rng = np.random.default_rng(0)  # 6-12% off, either way: no plane fits them
    depths[blob] *= 1 + rng.choice([-1, 1], blob.sum()) * rng.uniform(0.06, 0.12, blob.sum())
    out = complete_depths(depths, lambda i: colors[i], Ks, P, neighbours(P, Ks), (0.25, 5.0),
                          CompletionParams())
    assert (out.source[blob] == STEREO).mean() < 0.3  # a few fall into some plane's 3% band
    filled = blob & (out.source == COMPLETED)
    assert filled.sum() > 0.5 * blob.sum()
    fill_err = np.median(np.abs(out.depths[filled] - gt[filled]) / gt[filled])
    blob_err = np.median(np.abs(depths[filled] - gt[filled]) / gt[filled])
    assert fill_err < 0.04 and fill_err < 0.5 * blob_err
    off = complete_depths(depths, lambda i: colors[i], Ks, P, neighbours(P, Ks), (0.25, 5.0),
                          CompletionParams(drop_off_plane_share=0.0))
    assert (off.source[blob] == STEREO).all()  # without the rule they stay, 6-12% off


def test_segments_in_a_second_thread_give_the_same_depth(scene, completed):
    alone = complete(scene, segments_in_thread=False)
    assert (completed.source == COMPLETED).sum() > 0
    assert np.array_equal(alone.depths, completed.depths)
    assert np.array_equal(alone.source, completed.source)


def test_off_by_spread_or_support_means_no_fill(scene):
    # a spread a hundred times the region's or a support of more pixels than an image has: no
    # fill (the region holds the inliers too, so holes amid them can give a ratio a little over
    # 1: at most sqrt(1 + holes / inliers))
    # (the propagation round also puts the neighbours' depth on this view's planes, whatever
    # the spread: without planes at all it has nothing to keep; the dropped off-plane stereo
    # pixels and the few holes of a segment with under min_unconfident of them lie among their
    # plane's inliers, so they may pass any spread)
    for kw in ({"min_spread": 100.0, "propagate_rounds": 0, "drop_off_plane_share": 0.0,
                "planes_in_every_segment": False}, {"min_inliers": SIZE[0] * SIZE[1]}):
        out = complete(scene, **kw)
        assert (out.source == COMPLETED).sum() == 0


def test_fills_no_other_keyframe_confirms_are_dropped(scene, completed):
    strict = complete(scene, agree_rel_depth=1e-7)
    assert (strict.source == COMPLETED).sum() < 0.2 * (completed.source == COMPLETED).sum()


def _complete_depths(scene, depths, **kw):
    colors, _, P, Ks, _ = scene
    return complete_depths(depths, lambda i: colors[i], Ks, P, neighbours(P, Ks), (0.25, 5.0),
                           CompletionParams(**kw))


def test_propagation_fills_a_keyframe_from_its_neighbours_depth(scene):
    _, gt, _, _, stereo = scene
    depths = stereo.depths.copy()
    depths[3] = 0  # keyframe 3 has no confident pixel of its own
    alone = _complete_depths(scene, depths, propagate_rounds=0)
    assert (alone.depths[3] > 0).sum() == 0
    fused = _complete_depths(scene, depths, propagate_rounds=1)
    got = fused.depths[3] > 0
    assert got.mean() > 0.5 and np.array_equal(fused.source[3] == COMPLETED, got)
    err = np.abs(fused.depths[3][got] - gt[3][got]) / gt[3][got]
    ok = stereo.depths > 0
    stereo_err = np.abs(stereo.depths[ok] - gt[ok]) / gt[ok]
    # second-hand depth (the neighbours' stereo and fills): within 1.5x the stereo's error
    assert np.median(err) < 1.5 * np.median(stereo_err) and (err < 0.05).mean() > 0.9


def test_a_surface_no_keyframe_has_depth_on_stays_empty(scene):
    _, gt, _, _, stereo = scene
    wall = np.abs(gt - WALL_Z) < 1e-3
    depths = np.where(wall, 0, stereo.depths)
    out = _complete_depths(scene, depths, propagate_rounds=2)
    assert (out.depths[wall] > 0).mean() < 0.01
    assert (out.depths[~wall] > 0).mean() > 0.5


def test_plane_fit_in_inverse_depth_recovers_planes_among_outliers():
    rng = np.random.default_rng(0)
    n = 3000
    u, v = rng.uniform(0, 128, n), rng.uniform(0, 96, n)
    seg = (u > 64).astype(np.int64)  # two segments, one plane each
    q = np.array([[0.001, -0.002, 0.4], [-0.0015, 0.001, 0.6]])
    z = 1.0 / (q[seg, 0] * u + q[seg, 1] * v + q[seg, 2])
    z *= 1 + rng.normal(0, 0.003, n)
    out = rng.random(n) < 0.3
    z[out] = rng.uniform(0.5, 4.0, out.sum())
    planes = fit_segment_planes(seg, u, v, z, 2, CompletionParams(planes_per_segment=1), rng)
    assert sorted(planes.segment.tolist()) == [0, 1]
    for c, s in zip(planes.coeffs, planes.segment):
        assert np.allclose(c, q[s], rtol=0.05, atol=2e-4)
    inl = planes.point_plane >= 0
    assert inl[~out].mean() > 0.95 and inl[out].mean() < 0.1


def test_free_space_conflict_counts_points_in_front_of_what_another_view_saw():
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)
    P = np.tile(np.eye(4), (2, 1, 1))
    P[1, 0, 3] = 0.1  # the other camera 10 cm to the right
    here = np.full(SIZE[::-1], 2.0)
    other = np.full((1,) + SIZE[::-1], 3.0)  # the other view sees a wall behind the point
    n = free_space_conflicts(t(here), t(K), t(P[0]), t(other), t(K[None]), t(P[1:]), 0.05)
    assert (n.numpy() == 1).mean() > 0.9  # all but the strip the other view does not see
    n = free_space_conflicts(t(np.full(SIZE[::-1], 3.0)), t(K), t(P[0]), t(other), t(K[None]),
                             t(P[1:]), 0.05)
    assert n.sum() == 0


def test_memory_is_estimated_and_refused(scene):
    colors, _, P, Ks, stereo = scene
    with pytest.raises(MemoryBudgetError, match="planar completion.*GiB"):
        complete_depths(stereo.depths, lambda i: colors[i], Ks, P, neighbours(P, Ks), (0.25, 5.0),
                        memory_budget_bytes=2**16)
