"""2-D plane cue providers.

Normals, training-free segmentation, planar probability, oracle, learned.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from core.cues import make_provider
from core.cues.base import CueProvider, lattice_codes, resize_inputs
from core.cues.learned import LearnedCues, PlaneCueNet, WeightsError, load_weights, save_weights
from core.cues.normals import backproject, normals_from_depth
from core.cues.oracle import OracleCues
from core.cues.training_free import TrainingFreeCues

W, H = 256, 192
K = np.array([[220.0, 0, 127.5], [0, 220.0, 95.5], [0, 0, 1]])


def _rays() -> np.ndarray:
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)


def plane_depth(normal, offset) -> np.ndarray:
    """Z-depth of the plane n . x + d = 0 (camera frame)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    t = -offset / (_rays() @ n)
    return np.where(t > 0, t, 0).astype(np.float32)


def sphere_depth(centre=(0, 0, 1.5), radius=0.5) -> np.ndarray:
    r = _rays()
    r = r / np.linalg.norm(r, axis=-1, keepdims=True)
    c = np.asarray(centre, float)
    b = r @ c
    disc = b * b - (c @ c - radius ** 2)
    t = b - np.sqrt(np.maximum(disc, 0))
    return np.where(disc > 0, t * r[..., 2], 0).astype(np.float32)


def kinect_noise(depth: np.ndarray, seed: int = 0) -> np.ndarray:
    sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
    noisy = depth + np.random.default_rng(seed).normal(0, 1, depth.shape) * sigma
    return np.where(depth > 0, noisy, 0).astype(np.float32)


WALL_N, WALL_D = (0.2, 0.1, -1.0), 2.0


def wall_image(poster: bool, shading: bool, seed: int = 0) -> np.ndarray:
    col = np.ones((H, W, 3), np.float32) * np.array([0.8, 0.78, 0.7], np.float32)
    if shading:  # a smooth light fall-off from bright to less than half as bright
        col = col * np.linspace(1.0, 0.45, W, dtype=np.float32)[None, :, None]
    if poster:
        col[60:130, 90:170] = [0.2, 0.3, 0.7]
    col = col + np.random.default_rng(seed).normal(0, 0.01, col.shape).astype(np.float32)
    return np.clip(col, 0, 1)


# -- normals ------------------------------------------------------------------------------


@pytest.mark.parametrize("noisy", [False, True])
def test_normals_of_a_plane_within_two_degrees(noisy):
    depth = plane_depth(WALL_N, WALL_D)
    if noisy:
        depth = kinect_noise(depth)
    n, valid = normals_from_depth(depth, K)
    gt = np.asarray(WALL_N) / np.linalg.norm(WALL_N)  # n . p = -d < 0: faces the camera
    pts = backproject(depth, K)
    assert (pts[valid] @ gt < 0).all()
    inner = np.zeros_like(valid)
    inner[8:-8, 8:-8] = True
    assert valid[inner].mean() > 0.99
    err = np.rad2deg(np.arccos(np.clip(n[valid & inner] @ gt, -1, 1)))
    if noisy:  # white Kinect-model noise (6-10 mm here) on every pixel: smoothed, not exact
        assert np.median(err) < 2.0 and np.percentile(err, 99) < 5.0
    else:
        assert err.max() < 2.0
    assert np.allclose(np.linalg.norm(n[valid], axis=1), 1, atol=1e-5)
    assert (n[~valid] == 0).all()


def test_normals_invalid_depth_gives_no_normal():
    depth = plane_depth(WALL_N, WALL_D)
    depth[50:60, 50:60] = 0
    n, valid = normals_from_depth(depth, K)
    assert not valid[50:60, 50:60].any()
    assert np.isfinite(n).all()


# -- training-free provider ---------------------------------------------------------------


def test_training_free_splits_a_poster_from_its_wall():
    depth = plane_depth(WALL_N, WALL_D)
    cues = TrainingFreeCues()(wall_image(poster=True, shading=False), depth, K)
    seg = cues.segments
    assert seg.shape == (H, W) and cues.embedding.shape == (H, W, 3)
    poster = np.zeros((H, W), bool)
    poster[60:130, 90:170] = True
    ids_p, cnt_p = np.unique(seg[poster], return_counts=True)
    ids_w, cnt_w = np.unique(seg[~poster], return_counts=True)
    main_p, main_w = ids_p[cnt_p.argmax()], ids_w[cnt_w.argmax()]
    assert main_p != main_w
    assert cnt_p.max() / poster.sum() > 0.97 and cnt_w.max() / (~poster).sum() > 0.97
    assert len(np.unique(seg)) == 2
    e_p = cues.embedding[seg == main_p]
    e_w = cues.embedding[seg == main_w]
    assert np.ptp(e_p, axis=0).max() == 0 and np.ptp(e_w, axis=0).max() == 0  # one code per segment
    assert np.linalg.norm(e_p[0] - e_w[0]) >= 0.9


@pytest.mark.parametrize("noisy", [False, True])
def test_training_free_keeps_a_shaded_wall_one_segment(noisy):
    depth = plane_depth(WALL_N, WALL_D)
    if noisy:
        depth = kinect_noise(depth, seed=1)
    cues = TrainingFreeCues()(wall_image(poster=False, shading=True), depth, K)
    _ids, cnt = np.unique(cues.segments[cues.segments >= 0], return_counts=True)
    assert cnt.max() / cnt.sum() > 0.99
    assert cues.valid.mean() > 0.9


def test_training_free_splits_a_busy_poster_whose_colour_matches_its_wall():
    # wall-coloured paper with dark lines every 6 px: its colour across the border and its mean
    # are close to the wall's, only its texture differs
    depth = plane_depth(WALL_N, WALL_D)
    color = wall_image(poster=False, shading=False)
    yy, xx = np.mgrid[0:70, 0:80]
    patch = color[60:130, 90:170]
    patch[((yy % 6) == 0) | ((xx % 6) == 0)] = [0.25, 0.2, 0.3]
    poster = np.zeros((H, W), bool)
    poster[60:130, 90:170] = True
    seg = TrainingFreeCues()(color, depth, K).segments
    ip, cp = np.unique(seg[poster], return_counts=True)
    iw, cw = np.unique(seg[~poster], return_counts=True)
    assert ip[cp.argmax()] != iw[cw.argmax()]
    assert cp.max() / poster.sum() > 0.9 and cw.max() / (~poster).sum() > 0.97


def _occluded_wall(right_color) -> tuple[np.ndarray, np.ndarray]:
    """A wall with a box in front of its middle third (0.6 m closer): two wall parts that share no
    border in the image, the right one coloured ``right_color``."""
    depth = plane_depth(WALL_N, WALL_D)
    color = wall_image(poster=False, shading=False)
    depth[:, 96:160] = plane_depth((0, 0, -1.0), 1.2)[:, 96:160]
    color[:, 96:160] = [0.3, 0.25, 0.2]
    color[:, 160:] = right_color
    return color, depth


def test_training_free_joins_a_wall_cut_in_two_by_an_occluder():
    color, depth = _occluded_wall(right_color=[0.8, 0.78, 0.7])
    seg = TrainingFreeCues()(color, depth, K).segments
    left, right = seg[:, :90], seg[:, 166:]
    lv, lc = np.unique(left, return_counts=True)
    rv, rc = np.unique(right, return_counts=True)
    assert lv[lc.argmax()] == rv[rc.argmax()]  # one plane, one segment, across the occluder
    # (superpixels straddling the box's depth edges fit no plane and stay apart)
    assert lc.max() / left.size > 0.9 and rc.max() / right.size > 0.9
    bv, bc = np.unique(seg[:, 110:146], return_counts=True)
    assert bv[bc.argmax()] != lv[lc.argmax()]  # the box is another segment


def test_training_free_keeps_coplanar_parts_of_other_colours_apart():
    color, depth = _occluded_wall(right_color=[0.2, 0.3, 0.7])  # e.g. a door beyond the box
    seg = TrainingFreeCues()(color, depth, K).segments
    lv, lc = np.unique(seg[:, :90], return_counts=True)
    rv, rc = np.unique(seg[:, 166:], return_counts=True)
    assert lv[lc.argmax()] != rv[rc.argmax()]


def test_training_free_splits_perpendicular_walls_of_one_colour():
    # a corner: left half one wall, right half another, same colour everywhere
    d1 = plane_depth((1.0, 0, -0.6), 1.2)
    d2 = plane_depth((-1.0, 0, -0.6), 1.2)
    depth = np.where((d1 > 0) & ((d1 < d2) | (d2 == 0)), d1, d2).astype(np.float32)
    color = np.full((H, W, 3), 0.7, np.float32)
    seg = TrainingFreeCues()(color, depth, K).segments
    left, right = seg[:, :100], seg[:, 156:]
    lv, lc = np.unique(left, return_counts=True)
    rv, rc = np.unique(right, return_counts=True)
    assert lv[lc.argmax()] != rv[rc.argmax()]
    assert lc.max() / left.size > 0.95 and rc.max() / right.size > 0.95


def test_planar_probability_high_on_a_plane_low_on_a_sphere():
    # The curvature cue is the normal's turn over 8-16 pixels: offset * z / (f * R) radians on a
    # sphere of radius R at depth z. A 25 cm ball at 2 m turns ~33 degrees over 16 pixels; far
    # gentler curvature (R of metres at 1-2 m) is indistinguishable from a noisy plane here.
    provider = TrainingFreeCues()
    grey = np.full((H, W, 3), 0.5, np.float32)
    plane = kinect_noise(plane_depth(WALL_N, WALL_D))
    p_plane = provider(grey, plane, K).planar_prob
    ball = sphere_depth((0.1, 0, 2.0), 0.25)
    p_ball = provider(grey, kinect_noise(ball), K).planar_prob
    assert p_plane.dtype == np.float32 and 0 <= p_plane.min() and p_plane.max() <= 1
    assert np.median(p_plane) > 0.9 and np.percentile(p_plane, 10) > 0.6
    on = ball > 0
    assert on.sum() > 1500
    assert np.median(p_ball[on]) < 0.2
    assert (p_ball[~on] == 0).all()


def test_training_free_handles_missing_depth():
    depth = plane_depth(WALL_N, WALL_D)
    depth[:, :40] = 0
    cues = TrainingFreeCues()(wall_image(True, False), depth, K)
    assert (cues.segments[:, :40] == -1).all()
    assert not cues.valid[:, :40].any() and (cues.planar_prob[:, :40] == 0).all()
    empty = TrainingFreeCues()(wall_image(False, False), np.zeros((H, W), np.float32), K)
    assert not empty.valid.any() and (empty.segments == -1).all()


def test_lattice_codes_are_separated():
    codes = lattice_codes(300)
    d = np.linalg.norm(codes[:, None] - codes[None], axis=-1)
    assert d[~np.eye(300, dtype=bool)].min() >= 1.0 - 1e-6
    assert np.array_equal(lattice_codes(300), codes)


def test_resize_inputs_scales_intrinsics():
    color = np.random.default_rng(0).random((480, 640, 3)).astype(np.float32)
    depth = np.full((480, 640), 2.0, np.float32)
    K640 = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    c, d, k = resize_inputs(color, depth, K640, (256, 192))
    assert c.shape == (192, 256, 3) and d.shape == (192, 256)
    assert np.isclose(k[0, 0], 200.0) and np.isclose(k[0, 2], 127.5) and np.isclose(k[1, 2], 95.5)


# -- oracle -------------------------------------------------------------------------------


def test_oracle_embeddings_match_instance_ids():
    ids = np.full((H, W), -1, np.int64)
    ids[:, :100] = 3
    ids[:, 100:200] = 7
    ids[50:80, 20:60] = 11
    depth = plane_depth(WALL_N, WALL_D)
    oracle = OracleCues([ids])
    assert isinstance(oracle, CueProvider)
    cues = oracle(np.zeros((H, W, 3), np.float32), depth, K, index=0)
    labels = [-1, 3, 7, 11]
    reps = []
    for lab in labels:
        e = cues.embedding[ids == lab]
        assert np.ptp(e, axis=0).max() == 0
        reps.append(e[0])
    reps = np.array(reps)
    d = np.linalg.norm(reps[:, None] - reps[None], axis=-1)
    assert d[~np.eye(4, dtype=bool)].min() >= 0.9
    assert np.array_equal(cues.planar_prob, (ids >= 0).astype(np.float32))
    assert np.array_equal(cues.segments, np.where(ids >= 0, ids, -1))
    # the same plane id gets the same code in another frame (consistent across views)
    other = oracle.__class__([ids[::-1]])(np.zeros((H, W, 3)), depth, K, index=0)
    assert np.array_equal(other.embedding[-1, 0], cues.embedding[0, 0])
    with pytest.raises(ValueError, match="index"):
        oracle(np.zeros((H, W, 3)), depth, K)


def test_oracle_reads_scene_masks(tmp_path):
    import cv2

    folder = tmp_path / "gt" / "instances"
    folder.mkdir(parents=True)
    mask = np.zeros((96, 128), np.uint16)
    mask[:, 64:] = 5  # plane id 4
    cv2.imwrite(str(folder / "frame-000000.png"), mask)
    oracle = OracleCues.from_scene(tmp_path, ["frame-000000"])
    cues = oracle(np.zeros((H, W, 3)), plane_depth(WALL_N, WALL_D), K, index=0)  # mask resized
    assert (cues.segments[:, 130:] == 4).all() and (cues.segments[:, :126] == -1).all()
    from core.errors import CaptureError

    with pytest.raises(CaptureError, match="missing ground-truth instance mask"):
        OracleCues.from_scene(tmp_path, ["frame-000001"])(
            np.zeros((H, W, 3)), plane_depth(WALL_N, WALL_D), K, index=0)


# -- learned ------------------------------------------------------------------------------


def test_learned_provider_with_a_random_model(tmp_path):
    torch.manual_seed(0)
    model = PlaneCueNet(width=8)
    path = save_weights(model, tmp_path / "cues.pt")
    provider = make_provider("learned", weights=path)
    assert isinstance(provider, LearnedCues) and isinstance(provider, CueProvider)
    h, w = 94, 126  # not multiples of 4: padded inside
    depth = np.full((h, w), 2.0, np.float32)
    depth[:, :5] = 0
    kk = np.array([[110.0, 0, 62.5], [0, 110.0, 46.5], [0, 0, 1]])
    cues = provider(np.random.default_rng(0).random((h, w, 3)), depth, kk)
    assert cues.planar_prob.shape == (h, w) and cues.embedding.shape == (h, w, 3)
    assert cues.normals.shape == (h, w, 3) and cues.valid.shape == (h, w)
    assert ((cues.planar_prob[:, :5] == 0).all()
            and 0 <= cues.planar_prob.min() <= cues.planar_prob.max() <= 1)
    # the loaded network is the saved one
    loaded = load_weights(path)
    for k, v in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v)


def test_learned_loader_refuses_bad_files(tmp_path):
    with pytest.raises(WeightsError, match="not found"):
        load_weights(tmp_path / "nope.pt")
    with pytest.raises(WeightsError, match="needs --weights"):
        make_provider("learned")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a torch file")
    with pytest.raises(WeightsError, match="safe"):
        load_weights(junk)
    unsafe = tmp_path / "unsafe.pt"
    with open(unsafe, "wb") as f:  # a pickle that would run code: weights_only refuses it
        pickle.dump(_Evil(), f, protocol=2)
    with pytest.raises(WeightsError, match="safe"):
        load_weights(unsafe)
    model = PlaneCueNet(width=8)
    state = {k: v for k, v in model.state_dict().items()}
    torch.save({"state_dict": state}, tmp_path / "keys.pt")
    with pytest.raises(WeightsError, match="missing keys: format, version, config"):
        load_weights(tmp_path / "keys.pt")
    base = {"format": "airplanes-plane-cues", "version": 1, "config": dict(model.config)}
    torch.save({**base, "format": "other", "state_dict": state}, tmp_path / "fmt.pt")
    with pytest.raises(WeightsError, match="format"):
        load_weights(tmp_path / "fmt.pt")
    torch.save({**base, "state_dict": {k: v for k, v in state.items() if not k.startswith("head")}},
               tmp_path / "missing.pt")
    with pytest.raises(WeightsError, match="missing head"):
        load_weights(tmp_path / "missing.pt")
    torch.save({**base, "state_dict": {**state, "extra.weight": torch.zeros(1)}},
               tmp_path / "extra.pt")
    with pytest.raises(WeightsError, match="unexpected extra.weight"):
        load_weights(tmp_path / "extra.pt")
    bad = dict(state)
    bad["head.weight"] = torch.zeros(5, 8, 1, 1)
    torch.save({**base, "state_dict": bad}, tmp_path / "shape.pt")
    with pytest.raises(WeightsError, match=r"'head.weight' has shape \(5, 8, 1, 1\)"):
        load_weights(tmp_path / "shape.pt")
    torch.save({**base, "config": {"width": 16}, "state_dict": state}, tmp_path / "cfg.pt")
    with pytest.raises(WeightsError, match="has shape"):
        load_weights(tmp_path / "cfg.pt")


class _Evil:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_make_provider_names():
    assert isinstance(make_provider("default"), TrainingFreeCues)
    with pytest.raises(ValueError, match="unknown cue provider"):
        make_provider("magic")
    with pytest.raises(ValueError, match="instance masks"):
        make_provider("oracle")


def test_smallest_eigenvector_matches_eigh_on_plane_fits_and_degenerate_sets():
    """The closed-form plane normal of the region merge agrees with LAPACK's (up to sign) on
    flat, thick, line-like and single-point moment sets, batched past the closed-form size."""
    from core.cues.training_free import smallest_eigenvector

    rng = np.random.default_rng(3)
    covs = []
    for i in range(400):
        k = [1, 2, 3, 10, 60][i % 5]
        pts = rng.normal(size=(k, 3)) * np.array([1.0, 0.5, [1e-3, 1e-2, 0.3][i % 3]])
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        pts = pts @ q.T + rng.normal(size=3)
        covs.append(np.cov(pts.T, bias=True) if k > 1 else np.zeros((3, 3)))
    covs = np.array(covs)
    for batch in (covs[:50], covs):
        v = smallest_eigenvector(batch)
        ref_w, ref_v = np.linalg.eigh(batch)
        assert np.allclose(np.linalg.norm(v, axis=1), 1)
        # each is an eigenvector of the smallest eigenvalue
        resid = np.einsum("rij,rj->ri", batch, v) - ref_w[:, :1] * v
        assert np.abs(resid).max() < 1e-9
        distinct = ref_w[:, 1] - ref_w[:, 0] > 1e-6 * np.maximum(ref_w[:, 2], 1e-300)
        dots = np.abs((v * ref_v[:, :, 0]).sum(1))
        assert np.all(dots[distinct] > 1 - 1e-9)


def test_shared_depth_preparation_and_curvature_give_the_same_bits():
    """The provider prepares a frame's depth once for both normal maps, pads the normals once for
    both curvature offsets and reuses the prepared points in the planar probability: each gives
    the very bits of the separate computation, on a noisy wall with holes and a ball."""
    from core.cues.normals import max_normal_curvature, normal_curvature, weighted_points
    from core.cues.training_free import TrainingFreeParams, planar_probability, segment_planes

    depth = kinect_noise(np.maximum(plane_depth(WALL_N, WALL_D), 0))
    ball = sphere_depth((0.1, 0, 1.2), 0.25)
    depth = np.where(ball > 0, ball, depth)
    depth[60:80, 100:140] = 0
    prep = weighted_points(depth, K)
    for window, step in ((7, 3), (11, 4)):
        a = normals_from_depth(depth, K, window, step, return_support=True)
        b = normals_from_depth(depth, K, window, step, return_support=True, prepared=prep)
        for x, y in zip(a, b):
            assert x.dtype == y.dtype and np.array_equal(x, y)
    n, v = normals_from_depth(depth, K, 11, 4)
    both = max_normal_curvature(n, v, (8, 16))
    assert np.array_equal(both, np.maximum(normal_curvature(n, v, 8), normal_curvature(n, v, 16)))
    assert np.isfinite(both).all() and (both[v] < np.pi).any()
    p = TrainingFreeParams()
    color = wall_image(True, False)
    normals, nvalid = normals_from_depth(depth, K)
    seg = segment_planes(color, depth, K, p, normals, nvalid)
    assert seg.max() >= 1
    pa = planar_probability(depth, K, normals, nvalid, seg, p)
    pb = planar_probability(depth, K, normals, nvalid, seg, p, prep)
    assert pa.dtype == np.float32 and np.array_equal(pa, pb)


def test_region_normals_reused_across_merges_are_the_fresh_fits_bits():
    """The region merge keeps a region's plane normal while the region does not merge: this is
    only the same as refitting when the closed form gives each matrix the same bits whatever the
    batch (checked here on subsets of every size class), and when the kept normal came from the
    method the batch size picks (eigh below the closed form's minimum)."""
    from core.cues.training_free import CLOSED_FORM_MIN, _closed_form_smallest, _plane_fit, _Regions

    rng = np.random.default_rng(5)
    pts = rng.normal(size=(600, 30, 3)) * np.array([1.0, 0.5, 0.01])
    centred = pts - pts.mean(1, keepdims=True)
    cov = np.einsum("rki,rkj->rij", centred, centred) / 30
    full = _closed_form_smallest(cov)
    for k in (1, 3, 7, 8, 9, 17, 127, 300):
        idx = np.sort(rng.choice(len(cov), k, replace=False))
        assert np.array_equal(_closed_form_smallest(cov[idx]), full[idx])
    # regions: a 40 x 60 label map of 400 blocks over a noisy tilted plane and a bump
    h, w = 40, 60
    yy, xx = np.mgrid[0:h, 0:w]
    labels = (yy // 2) * 20 + xx // 3
    z = 2 + 0.01 * xx + 0.2 * np.exp(-((xx - 40) ** 2 + (yy - 20) ** 2) / 50)
    xyz = np.stack([xx * 0.01 * z, yy * 0.01 * z, z + rng.normal(0, 1e-3, z.shape)], -1)
    count = int(labels.max()) + 1
    regions = _Regions(labels, xyz.astype(np.float32), np.zeros((h, w, 3), np.float32), count)
    assert count == 400 and count >= CLOSED_FORM_MIN > 80  # both methods below
    for used in (np.arange(count), np.arange(0, count, 5), np.arange(1, 60, 7)):
        fresh = _plane_fit(regions.n[used], regions.s1[used], regions.s2[used])[0]
        assert np.array_equal(regions.normals(used), fresh)
    for _ in range(3):  # merge pairs of neighbours, keep the rest
        new_id = np.arange(len(regions.n))
        new_id[1::4] = new_id[0::4][:len(new_id[1::4])]
        uniq, new_id = np.unique(new_id, return_inverse=True)
        regions.merge(new_id, len(uniq))
        n = len(uniq)
        for used in (np.arange(n), np.arange(0, n, 3)[:100], np.arange(0, n, 11)):
            fresh = _plane_fit(regions.n[used], regions.s1[used], regions.s2[used])[0]
            assert np.array_equal(regions.normals(used), fresh)


def test_backproject_at_is_backproject_at_those_pixels():
    """The points of the given flat pixels, as float64, bit for bit those of the whole map."""
    from core.cues.normals import backproject_at

    g = np.random.default_rng(4)
    depth = g.uniform(0.2, 6.0, (37, 53)).astype(np.float32)
    depth[g.random(depth.shape) < 0.2] = 0.0
    K = np.array([[61.3, 0, 25.9], [0, 60.7, 18.4], [0, 0, 1]])
    idx = np.flatnonzero(g.random(depth.shape) < 0.6)
    got = backproject_at(depth, K, idx)
    assert got.dtype == np.float64 and got.shape == (len(idx), 3)
    assert np.array_equal(got, backproject(depth, K).reshape(-1, 3)[idx].astype(np.float64))
    assert backproject_at(depth, K, idx[:0]).shape == (0, 3)


def test_union_fits_kept_between_merge_rounds_are_fresh_fits():
    """The merge loop keeps an edge's union-plane fit while neither region merges; reused only
    when the batch size picks the method that made it, the fits and costs equal a fresh fit's,
    round after round (batches above and below the closed form's threshold)."""
    from core.cues.normals import backproject
    from core.cues.training_free import (
        CLOSED_FORM_MIN,
        TrainingFreeParams,
        _aggregate_edges,
        _apply_merges,
        _boundary_pairs,
        _Regions,
        _union_fits,
        _UnionCache,
    )

    g = np.random.default_rng(9)
    h, w = 96, 128
    K = np.array([[110.0, 0, 63.5], [0, 110.0, 47.5], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    depth = np.where(u < 60, 2.0 + 0.01 * u, 3.2 - 0.004 * v).astype(np.float32)
    depth += g.normal(0, 0.003, depth.shape).astype(np.float32)
    labels = ((v // 6) * (w // 6 + 1) + u // 6).astype(np.int64)
    count = int(labels.max()) + 1
    lab = g.uniform(0, 100, (h, w, 3)).astype(np.float32)
    p = TrainingFreeParams()
    regions = _Regions(labels, backproject(depth, K), lab, count, None)
    keys, dsum, cnt, jcnt = _boundary_pairs(labels, lab, depth, p.band, p.jump_rel)
    ea, eb = (keys >> 32).astype(np.int64), (keys & 0xFFFFFFFF).astype(np.int64)
    mapping = np.arange(count)
    cache = _UnionCache(len(ea))
    reused = 0
    for share in (0.9, 0.9, 0.05, 0.05, 0.9, 0.9):
        where = g.random(len(ea)) < share
        reused += int(((cache.method > 0) & where).sum())
        got = _union_fits(regions, ea, eb, p, where, cache)
        want = _union_fits(regions, ea, eb, p, where)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        assert (where.sum() >= CLOSED_FORM_MIN) == (share > 0.5)
        cand = g.random(len(ea)) < 0.1
        new_id, mapping, count = _apply_merges(regions, mapping, cand, g.random(len(ea)), ea, eb)
        alone = np.bincount(new_id, minlength=count)[new_id] == 1
        assert alone.any() and not alone.all()
        ea, eb, dsum, cnt, jcnt, cache = _aggregate_edges(
            new_id[ea], new_id[eb], dsum, cnt, jcnt, cache, alone[ea] & alone[eb])
    assert reused > 100
