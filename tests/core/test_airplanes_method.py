"""AirPlanes per-vertex embeddings on the analytic box room: cues -> MLP -> mesh vertices."""

from __future__ import annotations

import numpy as np
import pytest

from core.cues.normals import backproject
from core.cues.oracle import OracleCues
from core.cues.training_free import TrainingFreeCues
from core.embeddings.airplanes import (
    AirplanesParams,
    compute_cues,
    fused_embedding_channels,
    training_samples,
    vertex_embeddings,
)
from core.embeddings.mlp import MLPParams
from tests.box_room import PLANES, K, camera_path, render_depth

POSTER = {"x": 4.0, "y": (1.0, 2.0), "z": (1.0, 1.8)}  # a poster on the wall x = 4


def instance_ids(points: np.ndarray) -> np.ndarray:
    """Plane id per world point: the box room's named planes in order, the poster last, -1 else."""
    ids = np.full(points.shape[:-1], -1, np.int64)
    for k, (name, (n, d)) in enumerate(PLANES.items()):
        on = np.abs(points @ np.asarray(n, float) + d) < 2e-3
        if name == "table_top":
            on &= ((points[..., 0] >= 1.5) & (points[..., 0] <= 2.5)
                   & (points[..., 1] >= 1.0) & (points[..., 1] <= 1.8))
        ids[on & (ids < 0)] = k
    poster = (np.abs(points[..., 0] - POSTER["x"]) < 2e-3) & (points[..., 1] >= POSTER["y"][0]) & \
        (points[..., 1] <= POSTER["y"][1]) & (points[..., 2] >= POSTER["z"][0]) & \
        (points[..., 2] <= POSTER["z"][1])
    ids[poster] = len(PLANES)
    return ids


@pytest.fixture(scope="module")
def box_frames():
    poses = np.stack(camera_path(12))
    depths, masks, colors = [], [], []
    for pose in poses:
        d = render_depth(pose)
        d = np.where(np.isfinite(d), d, 0).astype(np.float32)
        pw = backproject(d, K) @ pose[:3, :3].T + pose[:3, 3]
        ids = instance_ids(pw)
        depths.append(d)
        masks.append(ids)
        colors.append(np.full(d.shape + (3,), 0.6, np.float32))
    Ks = np.repeat(K[None], len(poses), 0)
    return np.stack(colors), np.stack(depths), Ks, poses, masks


def wall_points(rng, k=200):
    poster = np.stack([np.full(k, 4.0), rng.uniform(1.1, 1.9, k), rng.uniform(1.1, 1.7, k)], 1)
    wall = np.stack([np.full(k, 4.0), rng.uniform(0.2, 0.8, k), rng.uniform(0.8, 2.0, k)], 1)
    floor = np.stack([rng.uniform(0.5, 3.5, k), rng.uniform(0.5, 2.5, k), np.zeros(k)], 1)
    floor = floor[~((floor[:, 0] > 1.4) & (floor[:, 0] < 2.6)
                    & (floor[:, 1] > 0.9) & (floor[:, 1] < 1.9))]
    return poster, wall, floor


def _fit_box(box_frames, iterations=60, **kw):
    colors, depths, Ks, poses, masks = box_frames
    params = AirplanesParams(mlp=MLPParams(offline_iterations=iterations, offline_frames=6,
                                           num_threads=1, seed=0, **kw))
    poster, wall, floor = wall_points(np.random.default_rng(0))
    verts = np.concatenate([poster, wall, floor]).astype(np.float32)
    timings, calls = {}, []
    emb = vertex_embeddings(colors, depths, Ks, poses, verts, OracleCues(masks), params,
                            progress=lambda f, m: calls.append(f), timings=timings)
    a, b = len(poster), len(poster) + len(wall)
    return emb, (emb[:a], emb[a:b], emb[b:]), timings, calls, len(verts)


def med(e):
    return np.median(e, 0)


def test_oracle_embeddings_separate_planes_on_the_box_room(box_frames):
    emb, (_ep, ew, ef), timings, calls, n = _fit_box(box_frames)
    assert emb.shape == (n, 3) and emb.dtype == np.float32
    assert {"cues", "mlp_fit", "mlp_embed"} <= set(timings) and timings["mlp_iterations"] == 60
    assert calls and calls[-1] == 1.0 and all(0 <= c <= 1 for c in calls)
    assert np.linalg.norm(med(ew) - med(ef)) > 0.5  # wall vs floor
    for e in (ew, ef):
        assert np.percentile(np.linalg.norm(e - med(e), axis=1), 90) < 0.25


@pytest.mark.xfail(strict=False, reason=(
    "known limitation: with the paper's loss (push term averaged over *all* push pairs, most of "
    "them already satisfied) a coplanar poster seen in 4 of 12 frames is not pushed off its wall "
    "in a short offline fit; on 60 box-room keyframes it separated after 300 iterations x 16 "
    "frames, not after 100 x 16 or 300 x 6"))
def test_oracle_embeddings_separate_a_poster_from_its_wall(box_frames):
    _, (ep, ew, _ef), _, _, _ = _fit_box(box_frames)
    assert np.linalg.norm(med(ep) - med(ew)) > 0.5


def test_training_samples_are_world_points_within_range(box_frames):
    colors, depths, Ks, poses, masks = box_frames
    cues = compute_cues(colors[:2], depths[:2], Ks[:2], OracleCues(masks), AirplanesParams())
    assert cues.depths.shape == depths[:2].shape  # 160 wide: already under the cue width
    frames = training_samples(cues, poses[:2], max_depth=3.0)
    for f, pose, d in zip(frames, poses[:2], depths[:2]):
        assert len(f.points) == len(f.embeddings) == len(f.normals) > 0
        assert len(f.points) <= int(((d > 0) & (d <= 3.0)).sum())
        # every sample lies on a box-room surface: its plane id is known
        assert (instance_ids(f.points.astype(np.float64)) >= 0).mean() > 0.99
        cam = (f.points - pose[:3, 3]) @ pose[:3, :3]
        assert cam[:, 2].max() <= 3.0 + 1e-4


def test_default_provider_end_to_end_and_fused_channels(box_frames):
    colors, depths, Ks, poses, _masks = box_frames
    params = AirplanesParams(cue_width=128, mlp=MLPParams(offline_iterations=5, offline_frames=2,
                                                          num_threads=1))
    provider = TrainingFreeCues()
    cues = compute_cues(colors[:3], depths[:3], Ks[:3], provider, params)
    assert cues.depths.shape == (3, 96, 128) and np.isclose(cues.Ks[0, 0, 0], K[0, 0] * 0.8)
    chans = fused_embedding_channels(colors[:3], depths[:3], Ks[:3], provider, params, cues=cues)
    assert chans.shape == (3, 4, 120, 160) and chans.dtype == np.float32
    assert 0 <= chans[:, 0].min() and chans[:, 0].max() <= 1
    assert (chans[:, :, ~(depths[0] > 0)][0] == 0).all()
    lazy = fused_embedding_channels(None, depths[:3], None, provider, cues=cues, lazy=True)
    assert len(lazy) == 3 and np.array_equal(lazy[1], chans[1])
    planar = fused_embedding_channels(None, depths[:3], None, provider, cues=cues,
                                      channels="planar")
    assert planar.shape == (3, 1, 120, 160) and np.array_equal(planar[:, 0], chans[:, 0])
    timings = {}
    emb = vertex_embeddings(None, None, None, poses[:3], np.zeros((10, 3)), provider, params,
                            cues=cues, timings=timings)
    assert emb.shape == (10, 3) and np.isfinite(emb).all() and "cues" not in timings
    with pytest.raises(ValueError, match="schedule"):
        vertex_embeddings(None, None, None, poses[:3], np.zeros((1, 3)), provider,
                          AirplanesParams(schedule="fast"), cues=cues)
    with pytest.raises(ValueError, match="poses"):
        vertex_embeddings(None, None, None, poses[:2], np.zeros((1, 3)), provider, params,
                          cues=cues)


def test_cues_of_one_keyframe_alone_equal_those_of_a_threaded_batch(box_frames):
    """The online mode computes one keyframe's cues at a time, without a thread pool; they are
    the same arrays as the offline batch computes in its threads."""
    colors, depths, Ks, _poses, _masks = box_frames
    provider = TrainingFreeCues()
    batch = compute_cues(colors[:3], depths[:3], Ks[:3], provider, AirplanesParams(cue_threads=2))
    for i in range(3):
        alone = compute_cues(colors[i:i + 1], depths[i:i + 1], Ks[i:i + 1], provider)
        a, b = alone.cues[0], batch.cues[i]
        assert np.array_equal(a.segments, b.segments) and a.segments.max() > 0
        assert np.array_equal(a.embedding, b.embedding)
        assert np.array_equal(a.planar_prob, b.planar_prob)
        assert np.array_equal(alone.depths[0], batch.depths[i])
