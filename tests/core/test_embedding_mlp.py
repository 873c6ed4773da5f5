"""The per-scene embedding MLP: encoding, loss, schedules, determinism, separation of two planes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.embeddings.mlp import (
    EmbeddingMLP,
    EmbeddingTrainer,
    HarmonicEncoding,
    KeyframeSamples,
    MLPParams,
    anchor_pair_masks,
    anchor_push_pull_loss,
    fit_offline,
    fit_online,
    online_iterations,
    pair_masks,
    push_pull_loss,
    push_pull_loss_reference,
)


def test_harmonic_encoding_is_144_dims():
    enc = HarmonicEncoding()
    x = torch.tensor([[0.3, -1.2, 2.0]])
    z = enc(x)
    assert z.shape == (1, 144) and enc.out_dim == 144
    freqs = 0.1 * 2.0 ** torch.arange(24)
    assert torch.allclose(z[0, :72], (x[0, :, None] * freqs).flatten().sin())
    assert torch.allclose(z[0, 72:], (x[0, :, None] * freqs).flatten().cos())
    model = EmbeddingMLP()
    layers = [m for m in model.net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in layers] == [(144, 128), (128, 128), (128, 3)]
    assert model(torch.zeros(5, 3)).shape == (5, 3)


def test_pair_masks():
    x = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [2.0, 0, 0], [0.0, 0, 0]]])
    n = torch.tensor([[[0.0, 0, 1], [0.0, 0, 1], [0.0, 0, 1], [1.0, 0, 0]]])
    pull, push = pair_masks(x, n, 0.9, 0.8)
    assert pull.dtype == torch.float32
    expect_pull = torch.zeros(4, 4)
    expect_pull[0, 1] = expect_pull[1, 0] = 1  # close codes and normals; 3 has another normal
    assert torch.equal(pull[0], expect_pull)
    assert torch.equal(push[0] + pull[0] + torch.eye(4), torch.ones(4, 4))


def test_fast_loss_matches_autograd_reference():
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 3, (3, 50, 3), generator=g).float()
    n = torch.nn.functional.normalize(
        torch.randn(3, 50, 3, generator=g) + torch.tensor([0, 0, 2.0]), dim=-1)
    pull, push = pair_masks(x, n)
    e = torch.randn(3, 50, 3, generator=g, requires_grad=True)
    fast = push_pull_loss(e, pull, push, 1.0)
    (g1,) = torch.autograd.grad(fast, e)
    ref = push_pull_loss_reference(e, pull, push, 1.0)
    (g2,) = torch.autograd.grad(ref, e)
    assert torch.allclose(fast, ref, atol=1e-5)
    assert torch.allclose(g1, g2, atol=1e-6)
    # coincident embeddings: finite loss and gradient
    e0 = torch.zeros(1, 4, 3, requires_grad=True)
    p0, q0 = pair_masks(torch.zeros(1, 4, 3), torch.tensor([[[0, 0, 1.0]] * 4]))
    loss = push_pull_loss(e0, p0, q0)
    loss.backward()
    assert torch.isfinite(e0.grad).all() and float(loss.detach()) == 0.0


def two_plane_frames(n_frames=8, pixels=3000, seed=0, codes=((0, 0, 0), (1, 0, 0))):
    """Keyframes each seeing a floor (z=0) and a wall (x=0), with cue codes and camera normals."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n_frames):
        k = pixels // 2
        floor = np.stack([rng.uniform(0.2, 2.5, k), rng.uniform(-1, 1, k), np.zeros(k)], 1)
        wall = np.stack([np.zeros(k), rng.uniform(-1, 1, k), rng.uniform(0.2, 2.0, k)], 1)
        pts = np.concatenate([floor, wall]).astype(np.float32)
        emb = np.concatenate([np.tile(codes[0], (k, 1)),
                              np.tile(codes[1], (k, 1))]).astype(np.float32)
        nrm = np.concatenate([np.tile([0, -1.0, 0], (k, 1)),
                              np.tile([0, 0, -1.0], (k, 1))]).astype(np.float32)
        frames.append(KeyframeSamples(pts, emb, nrm))
    return frames


def fresh_points(seed=1, k=300):
    rng = np.random.default_rng(seed)
    floor = np.stack([rng.uniform(0.3, 2.4, k), rng.uniform(-0.9, 0.9, k), np.zeros(k)], 1)
    wall = np.stack([np.zeros(k), rng.uniform(-0.9, 0.9, k), rng.uniform(0.3, 1.9, k)], 1)
    return floor.astype(np.float32), wall.astype(np.float32)


def test_mlp_separates_two_planes_and_is_deterministic():
    params = MLPParams(offline_iterations=30, offline_frames=4, pixels_per_frame=200, seed=3,
                       num_threads=1)
    frames = two_plane_frames()
    trainer = fit_offline(frames, params)
    floor, wall = fresh_points()  # not the training pixels
    ef, ew = trainer.embed(floor), trainer.embed(wall)
    assert ef.shape == (300, 3) and ef.dtype == np.float32
    within = np.concatenate([np.linalg.norm(ef - np.median(ef, 0), axis=1),
                             np.linalg.norm(ew - np.median(ew, 0), axis=1)])
    between = np.linalg.norm(ef[:, None] - ew[None], axis=-1)
    assert np.percentile(within, 95) < 0.5
    assert between.min() > 0.5
    again = fit_offline(two_plane_frames(), params)
    assert np.array_equal(again.embed(floor), ef)
    other = fit_offline(two_plane_frames(),
                        MLPParams(offline_iterations=2, offline_frames=4, seed=4))
    assert not np.array_equal(other.embed(floor), ef)


def test_mlp_separates_coplanar_regions_by_their_cues():
    # one plane (z = 0) whose halves carry different cue codes: only the cues can split it
    rng = np.random.default_rng(0)
    frames = []
    for _ in range(6):
        pts = np.stack(
            [rng.uniform(-1, 1, 2000), rng.uniform(-1, 1, 2000), np.zeros(2000)], 1
        ).astype(np.float32)
        emb = np.where(pts[:, :1] < 0, 0.0, 1.0) * np.array([[1.0, 0, 0]], np.float32)
        nrm = np.tile([0, 0, -1.0], (2000, 1)).astype(np.float32)
        frames.append(KeyframeSamples(pts, emb.astype(np.float32), nrm))
    trainer = fit_offline(frames, MLPParams(offline_iterations=40, offline_frames=6,
                                            pixels_per_frame=200, seed=0, num_threads=1))
    g = np.random.default_rng(5)
    left = np.stack([g.uniform(-0.9, -0.15, 200), g.uniform(-0.9, 0.9, 200), np.zeros(200)], 1)
    right = left * np.array([-1, 1, 1])
    el, er = trainer.embed(left), trainer.embed(right)
    assert np.linalg.norm(np.median(el, 0) - np.median(er, 0)) > 0.5


def test_online_schedule_and_api():
    p = MLPParams(pixels_per_frame=50, seed=0)
    trainer = EmbeddingTrainer(p)
    rng = np.random.default_rng(0)
    for i in range(55):
        pts = rng.normal(size=(100, 3)).astype(np.float32)
        trainer.add_keyframe(pts, np.zeros((100, 3), np.float32), np.tile([0, 0, 1.0], (100, 1)))
        if i == 9:
            assert torch.equal(trainer.online_frames(), torch.arange(10))  # all while < 50
    ids = trainer.online_frames()
    assert len(ids) == 50 and torch.equal(ids[-10:], torch.arange(45, 55))
    assert len(set(ids.tolist())) == 50 and int(ids[:40].max()) < 45
    loss = trainer.step(2)
    assert np.isfinite(loss) and trainer.iterations == 2
    assert online_iterations(60) == (600, 10 * sum(range(1, 50)) + 110 * 50)
    # fit_online runs 10 iterations per keyframe
    frames = two_plane_frames(n_frames=3, pixels=200)
    t = fit_online(frames, MLPParams(pixels_per_frame=50, num_threads=1))
    assert t.iterations == 30 and t.num_keyframes == 3


def test_buffer_limits_and_errors():
    p = MLPParams(pool_per_frame=64, pixels_per_frame=20)
    trainer = EmbeddingTrainer(p)
    trainer.add_keyframe(np.zeros((500, 3)), np.zeros((500, 3)), np.tile([0, 0, 1.0], (500, 1)))
    assert trainer.counts == [64]
    # empty: kept, never drawn
    trainer.add_keyframe(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    assert np.isfinite(trainer.step_on([0, 1])) and np.isnan(trainer.step_on([1]))
    with pytest.raises(ValueError, match="channels"):
        trainer.add_keyframe(np.zeros((5, 3)), np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="same number"):
        trainer.add_keyframe(np.zeros((5, 3)), np.zeros((4, 3)), np.zeros((5, 3)))
    assert trainer.embed(np.zeros((0, 3))).shape == (0, 3)


def _cue_batch(F: int, P: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 3, (F, P, 3), generator=g).float()
    n = torch.nn.functional.normalize(
        torch.randn(F, P, 3, generator=g) + torch.tensor([0, 0, 2.0]), dim=-1)
    return g, x, n


def test_anchor_loss_is_the_loss_over_the_anchor_columns():
    """Each pixel against the frame's first A pixels: the same masks as pair_masks' first A
    columns, and the same value and gradient as the autograd loss over those pairs only."""
    g, x, n = _cue_batch(3, 50)
    pull_a, push_a = anchor_pair_masks(x, n, 8)
    pull, push = pair_masks(x, n)
    assert torch.equal(pull_a, pull[:, :, :8]) and torch.equal(push_a, push[:, :, :8])
    e = torch.randn(3, 50, 3, generator=g, requires_grad=True)
    cols = torch.zeros(50, 50)
    cols[:, :8] = 1
    for mean in ("all", "violating"):
        fast = anchor_push_pull_loss(e, pull_a, push_a, 1.0, mean)
        (g1,) = torch.autograd.grad(fast, e)
        if mean == "all":
            ref = push_pull_loss_reference(e, pull * cols, push * cols, 1.0)
            (g2,) = torch.autograd.grad(ref, e)
            assert torch.allclose(fast, ref, atol=1e-5)
            assert torch.allclose(g1, g2, atol=1e-5)
        assert torch.isfinite(g1).all() and g1.abs().sum() > 0


def test_anchor_loss_estimates_the_all_pairs_loss():
    """On random pixels the 32-anchor loss is within a few percent of the all-pairs loss (each
    anchor pair is a uniform draw among a frame's pairs), at 32/400 of the pairs."""
    g, x, n = _cue_batch(8, 400, seed=1)
    e = torch.randn(8, 400, 3, generator=g) * 0.6
    full = float(push_pull_loss(e, *pair_masks(x, n)))
    est = float(anchor_push_pull_loss(e, *anchor_pair_masks(x, n, 32)))
    assert abs(est - full) < 0.05 * full


def test_exact_pairs_stay_one_setting_away():
    """pairs_per_pixel=0 is the paper's all-pairs loss: a different fit from the default's."""
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3)).astype(np.float32)
    emb = (pts[:, :1] > 0).astype(np.float32).repeat(3, 1)
    nrm = np.tile([0, 0, 1.0], (2000, 1)).astype(np.float32)
    frames = [KeyframeSamples(pts, emb, nrm)] * 2
    w = [fit_offline(frames, MLPParams(offline_iterations=3, pairs_per_pixel=k)).model
         .state_dict() for k in (0, 32, 32)]
    assert all(torch.equal(w[1][k], w[2][k]) for k in w[1])  # deterministic
    assert not all(torch.equal(w[0][k], w[1][k]) for k in w[0])


def test_in_place_relus_train_the_same_weights_as_out_of_place_ones():
    """The MLP's ReLUs run in place (no output buffers); the weights after training and the
    embeddings equal those of the same MLP with ordinary ReLUs, and a snapshot embeds alike."""
    params = MLPParams(pixels_per_frame=200, seed=5, num_threads=1)
    trainers = [EmbeddingTrainer(params) for _ in range(2)]
    for m in trainers[1].model.net:
        if isinstance(m, torch.nn.ReLU):
            assert m.inplace
            m.inplace = False
    for trainer in trainers:
        for f in two_plane_frames():
            trainer.add_keyframe(f.points, f.embeddings, f.normals)
        trainer.step(5)
    a, b = (t.model.state_dict() for t in trainers)
    assert all(torch.equal(a[k], b[k]) for k in a)
    floor, _wall = fresh_points()
    snap = trainers[0].snapshot()
    trainers[0].step(1)  # training on does not move the snapshot
    assert np.array_equal(trainers[1].embed(floor), trainers[0].embed(floor, snap))
    assert not np.array_equal(trainers[0].embed(floor), trainers[0].embed(floor, snap))


def test_own_adam_trains_the_weights_of_torch_adam():
    """The trainer's Adam (core.embeddings.mlp.Adam) gives torch.optim.Adam's weights bit for
    bit, after 20 iterations of the offline schedule, and so do the embeddings."""
    params = MLPParams(offline_iterations=20, offline_frames=4, pixels_per_frame=200, seed=2,
                       num_threads=1)
    ours = fit_offline(two_plane_frames(), params)
    ref = EmbeddingTrainer(params)
    ref.optimizer = torch.optim.Adam(ref.model.parameters(), lr=params.lr)
    for f in two_plane_frames():
        ref.add_keyframe(f.points, f.embeddings, f.normals)
    n = ref.num_keyframes
    for _ in range(params.offline_iterations):
        ref.step_on(torch.sort(torch.randperm(n, generator=ref.generator)[:4]).values)
    a, b = ours.model.state_dict(), ref.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    floor, _wall = fresh_points()
    assert np.array_equal(ours.embed(floor), ref.embed(floor))
    assert ours.iterations == ref.iterations == 20


def test_fitting_does_not_import_torch_dynamo():
    """torch.optim's first step imports torch._dynamo (seconds on a small CPU); the trainer's
    own Adam does not, checked in a fresh interpreter."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, numpy as np\n"
            "from core.embeddings.mlp import MLPParams, fit_offline, KeyframeSamples\n"
            "g = np.random.default_rng(0)\n"
            "f = [KeyframeSamples(g.uniform(0, 1, (500, 3)).astype(np.float32),\n"
            "                     g.uniform(0, 1, (500, 3)).astype(np.float32),\n"
            "                     np.tile(np.float32([0, 0, 1]), (500, 1))) for _ in range(3)]\n"
            "t = fit_offline(f, MLPParams(offline_iterations=3, pixels_per_frame=100))\n"
            "print(t.iterations, 'torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.split() == ["3", "False"]


def test_buffered_pixels_are_the_usable_ones_and_the_seeded_draw():
    """add_keyframe keeps the pixels with a finite point and cue and a non-zero normal, and of
    more than ``pool_per_frame`` the seeded draw in increasing order: the rows equal the plain
    numpy formula's (reductions along axis 1, np.sort of the draw)."""
    g = np.random.default_rng(7)
    n = 3000
    pts = g.uniform(-2, 2, (n, 3)).astype(np.float32)
    emb = g.uniform(0, 1, (n, 4)).astype(np.float32)
    nrm = g.normal(size=(n, 3)).astype(np.float32)
    pts[g.integers(0, n, 40), g.integers(0, 3, 40)] = np.nan
    emb[g.integers(0, n, 40), g.integers(0, 4, 40)] = np.inf
    nrm[g.integers(0, n, 40)] = 0.0
    nrm[g.integers(0, n, 10), 1] = np.nan
    for cap in (1000, None):
        trainer = EmbeddingTrainer(MLPParams(pool_per_frame=cap, seed=11))
        trainer.add_keyframe(pts, emb, nrm)
        keep = np.isfinite(pts).all(1) & np.isfinite(emb).all(1) & (np.abs(nrm).sum(1) > 0)
        assert 0 < keep.sum() < n
        p, e, m = pts[keep], emb[keep], nrm[keep]
        if cap is not None:
            sel = np.sort(np.random.default_rng(11).choice(len(p), cap, replace=False))
            p, e, m = p[sel], e[sel], m[sel]
        rows = trainer._buf[:trainer.counts[0]].numpy()
        assert np.array_equal(rows, np.concatenate([p, e, m], axis=1))
    clean = EmbeddingTrainer(MLPParams(pool_per_frame=None))
    clean.add_keyframe(pts[:5], emb[:5], np.ones((5, 3), np.float32))
    assert clean.counts == [5 - int((~np.isfinite(pts[:5]).all(1)
                                     | ~np.isfinite(emb[:5]).all(1)).sum())]


def test_loading_keyframes_at_once_buffers_the_rows_of_one_by_one():
    """_load reserves one buffer for all keyframes; adding them one by one grows it by copies.
    Both hold the same rows at the same offsets, each keyframe the plain formula's rows."""
    from core.embeddings.mlp import _load

    g = np.random.default_rng(3)
    frames = []
    for n in (0, 5000, 70, 9000, 1, 3000):
        pts = g.uniform(-2, 2, (n, 3)).astype(np.float32)
        emb = g.uniform(0, 1, (n, 3)).astype(np.float32)
        nrm = g.normal(size=(n, 3)).astype(np.float32)
        if n > 100:
            pts[g.integers(0, n, 30), 0] = np.nan
            nrm[g.integers(0, n, 30)] = 0.0
        frames.append(KeyframeSamples(pts, emb, nrm))
    params = MLPParams(pool_per_frame=4000, seed=5)
    at_once, one_by_one = EmbeddingTrainer(params), EmbeddingTrainer(params)
    _load(at_once, frames)
    for f in frames:
        one_by_one.add_keyframe(f.points, f.embeddings, f.normals)
    assert at_once.offsets == one_by_one.offsets and at_once.counts == one_by_one.counts
    size = at_once._size
    assert size == one_by_one._size == sum(one_by_one.counts) > 4000
    assert np.array_equal(at_once._buf[:size].numpy(), one_by_one._buf[:size].numpy())
    draw = np.random.default_rng(5)
    for f, off, cnt in zip(frames, at_once.offsets, at_once.counts):
        keep = (np.isfinite(f.points).all(1) & np.isfinite(f.embeddings).all(1)
                & (np.abs(f.normals).sum(1) > 0))
        rows = np.concatenate([f.points, f.embeddings, f.normals], axis=1)[keep]
        if len(rows) > 4000:
            rows = rows[np.sort(draw.choice(len(rows), 4000, replace=False))]
        assert np.array_equal(at_once._buf[off:off + cnt].numpy(), rows)


def test_training_samples_are_the_boolean_mask_rows():
    """training_samples gathers the usable pixels by flat index; the rows are those of boolean
    indexing of the back-projected points and the cue images, bit for bit."""
    from core.cues.normals import backproject
    from core.embeddings.airplanes import KeyframeCues, training_samples

    g = np.random.default_rng(2)
    h, w = 48, 64
    cues, depths, Ks, poses = [], [], [], []
    for i in range(3):
        d = g.uniform(0.3, 4.5, (h, w)).astype(np.float32)
        d[g.random((h, w)) < 0.1] = 0.0
        valid = g.random((h, w)) > 0.2
        emb = g.normal(size=(h, w, 3)).astype(np.float32)
        nrm = g.normal(size=(h, w, 3)).astype(np.float32)
        cues.append(type("Cues", (), {"valid": valid, "embedding": emb, "normals": nrm}))
        depths.append(d)
        Ks.append(np.array([[50.0 + i, 0, 31.7], [0, 51.0, 23.2], [0, 0, 1]]))
        a = g.normal(size=3)
        R = np.linalg.qr(np.stack([a, g.normal(size=3), g.normal(size=3)]))[0]
        poses.append(np.block([[R, g.normal(size=(3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
    kc = KeyframeCues(cues, np.stack(depths), np.stack(Ks), 0.0)
    for c, d, K, pose, s in zip(cues, depths, Ks, poses, training_samples(kc, poses, 3.0)):
        m = c.valid & (d > 0) & (d <= 3.0)
        pc = backproject(d, K)[m].astype(np.float64)
        pw = (pc @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
        assert 0 < m.sum() < m.size
        assert np.array_equal(s.points, pw)
        assert np.array_equal(s.embeddings, c.embedding[m])
        assert np.array_equal(s.normals, c.normals[m])
