"""Multi-view stereo (core/depth/mvs) on an analytic textured room corner with exact depth, and the
worker's --depth and --planar-threshold options (real `python -m core reconstruct` runs)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from core.depth.mvs.neighbours import select_sources
from core.depth.mvs.params import MVSParams
from core.depth.mvs.stereo import stereo_depths
from core.depth.mvs.sweep import choose_chunk
from core.errors import MemoryBudgetError
from core.results.ply import read_ply
from lab.evaluate.depth import binned_errors, depth_metrics

SIZE = (128, 96)
K = np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]])
WALL_Z, FLOOR_Y = 3.0, 1.2  # camera-frame world: x right, y down (floor below), z forward
FLAT_X = -0.7  # the wall left of this is one flat grey: no texture to match
TEX_RES, TEX_HALF = 0.01, 4.0  # texture cell (m) and half extent (m)


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = int(2 * TEX_HALF / TEX_RES)
    return cv2.GaussianBlur(rng.random((n, n), dtype=np.float32), (0, 0), 1.5) * 3 - 1


TEXTURE = _texture()


def _sample(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Texture at world coordinates (a, b) metres, bilinear."""
    mx = ((a + TEX_HALF) / TEX_RES).astype(np.float32)
    my = ((b + TEX_HALF) / TEX_RES).astype(np.float32)
    return cv2.remap(TEXTURE, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def render(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(grey image in [0, 1], z-depth) of the wall z = 3 and the floor y = 1.2 for one camera."""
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
    tex = np.where(wall, _sample(p[..., 0], p[..., 1]), _sample(p[..., 0] + 3.0, p[..., 2]))
    tex = np.where(wall & (p[..., 0] < FLAT_X), 0.5, 0.5 + 0.25 * np.clip(tex, -1, 1))
    return tex.astype(np.float32), (t * rays[..., 2]).astype(np.float32)


def poses(n: int = 7) -> np.ndarray:
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, 0, 3] = np.linspace(-0.3, 0.3, n)
    out[:, 1, 3] = 0.05 * np.sin(np.arange(n))
    return out


@pytest.fixture(scope="module")
def scene():
    P = poses()
    images, depths = zip(*[render(p) for p in P])
    return np.stack(images), np.stack(depths), P


def run(scene, refs=(2, 3, 4), **kw):
    images, _, P = scene
    Ks = np.repeat(K[None], len(P), 0)
    return stereo_depths(lambda i: images[i], Ks, P, SIZE, list(refs), MVSParams(**kw))


@pytest.fixture(scope="module")
def result(scene):
    return run(scene)


def _regions(scene, refs=(2, 3, 4)):
    _, depths, P = scene
    flat = []
    for r in refs:
        _, z = render(P[r])
        u, _ = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
        x = (u - K[0, 2]) / K[0, 0] * z + P[r][0, 3]
        flat.append((z > WALL_Z - 1e-3) & (x < FLAT_X))
    return depths[list(refs)], np.stack(flat)


def test_depth_on_textured_planes_is_accurate(scene, result):
    gt, flat = _regions(scene)
    textured = depth_metrics(result.raw, result.mask, np.where(flat, 0, gt))  # flat: no GT
    assert textured["all"]["abs_rel"] < 0.02  # every textured pixel, before any mask
    assert textured["masked"]["abs_rel"] < 0.015 and textured["masked"]["delta_1.05"] > 0.93
    assert textured["kept"] > 0.5


def test_depth_bins_split_the_metrics_by_reference_depth(scene, result):
    """lab evaluate-depth --depth-bins: the bins partition the pixels, and their pixel-weighted
    AbsRel is the unbinned one; the wall (3 m) and the floor's near part land in their bins."""
    from lab.evaluate.depth_cli import parse_bins, pooled_bins

    gt, _ = _regions(scene)
    valid = gt > 0
    masks = {"all": valid, "stereo": valid & result.mask}
    bins = binned_errors(result.raw, gt, masks, parse_bins("0,2,2.9,3.1,9"))
    assert [b["lo"] for b in bins] == [0, 2, 2.9, 3.1]
    for name, m in masks.items():
        whole = depth_metrics(result.raw, m, gt)["masked"]
        assert sum(b[name]["pixels"] for b in bins) == whole["pixels"]
        pooled = sum(b[name]["abs_rel"] * b[name]["pixels"] for b in bins if b[name]["pixels"])
        assert pooled / whole["pixels"] == pytest.approx(whole["abs_rel"], rel=1e-9)
    wall = bins[2]
    assert wall["all"]["pixels"] > bins[1]["all"]["pixels"] and wall["all"]["share"] == 1.0
    assert 0 < wall["stereo"]["share"] < 1  # the flat part of the wall is not confident
    assert wall["stereo"]["abs_rel"] < 0.015
    twice = pooled_bins([bins, bins])  # two captures alike: the same means, twice the pixels
    assert twice[2]["stereo"]["abs_rel"] == pytest.approx(wall["stereo"]["abs_rel"])
    assert twice[2]["stereo"]["pixels"] == 2 * wall["stereo"]["pixels"]
    empty = binned_errors(result.raw, gt, masks, [50.0, 60.0])
    assert np.isnan(pooled_bins([empty, empty])[0]["stereo"]["abs_rel"])
    for bad in ("3", "1,1", "2,1", "a,b"):
        with pytest.raises(SystemExit):
            parse_bins(bad)


def test_confidence_masks_textureless_and_wrong_depth(scene, result):
    gt, flat = _regions(scene)
    # Windows near the flat wall's edge still hold texture (and match): look 13 px inside it.
    inner = np.stack([cv2.erode(f.astype(np.uint8), np.ones((27, 27), np.uint8)) > 0 for f in flat])
    assert inner.sum() > 1000 and result.mask[inner].mean() < 0.01
    err = np.abs(result.raw - gt) / gt
    bad = err > 0.1
    assert bad.sum() > 500  # the raw depth has errors to mask (the flat wall, the image borders)
    assert (bad & result.mask).sum() < 0.02 * result.mask.sum()
    assert np.array_equal(result.depths > 0, result.mask)


def _crease_error(scene, res, refs=(2, 3, 4)) -> float:
    """Median relative error of the confident depth within 4 px of the wall-floor crease."""
    gt, flat = _regions(scene, refs)
    floor = (gt < WALL_Z - 1e-3).astype(np.uint8)
    near = np.stack([cv2.dilate(f, np.ones((9, 9), np.uint8)) != cv2.erode(f, np.ones((9, 9),
                     np.uint8)) for f in floor]) & ~flat & res.mask
    assert near.sum() > 200
    return float(np.median(np.abs(res.raw[near] - gt[near]) / gt[near]))


def test_fine_windows_smear_less_across_a_crease(scene):
    # Small first-refinement windows (fine_ncc_radius, fine_guide_radius 2) against the
    # default, the base sizes at full resolution, without the further refinements: the depth
    # next to the wall-floor crease is closer.
    fine = run(scene, fine_ncc_radius=2, fine_guide_radius=2, fine2_bins=0)
    small, large = _crease_error(scene, fine), _crease_error(scene, run(scene, fine2_bins=0))
    assert small < 0.8 * large


def test_further_refinements_use_small_windows_and_keep_the_confidence(scene, result):
    # The further refinements' small windows (fine2_ncc_radius, fine2_guide_radius 2, the
    # default) against the first refinement's wide ones: the depth next to the crease is
    # closer, and the photometric confidence (the first full-size sweep's) is the same.
    wide = run(scene, fine2_ncc_radius=4, fine2_guide_radius=9)
    assert _crease_error(scene, result) < 0.8 * _crease_error(scene, wide)
    assert np.array_equal(wide.confident, result.confident)
    assert not np.array_equal(wide.raw, result.raw)


def _textured_error(scene, res) -> float:
    """Median relative error of the confident depth on the textured planes."""
    gt, flat = _regions(scene)
    m = res.mask & ~flat
    assert m.sum() > 0.5 * (~flat).sum()
    return float(np.median(np.abs(res.raw[m] - gt[m]) / gt[m]))


def test_further_refinement_recentres_on_the_previous_depth(scene):
    # A first refinement of only 3 hypotheses (a step of 1.5 coarse bins): the further sweeps
    # around its depth (fine2_*) find the depth between its hypotheses; without them the
    # parabola through 3 far-apart costs is all there is.
    coarse = run(scene, fine_bins=3, fine2_bins=0)
    refined = run(scene, fine_bins=3, fine2_bins=5, fine2_rounds=2, fine2_span=0.75)
    before, after = _textured_error(scene, coarse), _textured_error(scene, refined)
    assert after < 0.6 * before
    off = run(scene, fine2_bins=0, fine2_rounds=3)  # no bins: no further round, whatever rounds
    assert np.array_equal(off.raw, run(scene, fine2_bins=0).raw)


def test_geometric_consistency_removes_depth_no_neighbour_confirms(scene):
    strict = run(scene, consistency_min=1, consistency_rel_depth=1e-6)
    assert strict.mask.sum() < 0.2 * strict.confident.sum()


def test_deterministic_on_cpu(scene, result):
    again = run(scene)
    assert np.array_equal(again.raw, result.raw) and np.array_equal(again.mask, result.mask)


def test_memory_is_estimated_and_refused(scene):
    with pytest.raises(MemoryBudgetError, match="multi-view stereo.*GiB"):
        run(scene, memory_budget_bytes=2**20)
    budget = 40 * 2**20
    assert choose_chunk(SIZE[1], SIZE[0], MVSParams(max_chunk_bins=64), 2**34) == 64
    assert choose_chunk(SIZE[1], SIZE[0], MVSParams(max_chunk_bins=64), budget) < 64  # chunks
    assert choose_chunk(SIZE[1], SIZE[0], MVSParams(), 2**34) == MVSParams().max_chunk_bins
    small = run(scene, memory_budget_bytes=budget)
    assert np.array_equal(small.mask, run(scene).mask)


def test_sources_skip_frames_without_baseline_or_overlap():
    P = poses(5)
    P = np.concatenate([P, P[2:3], P[2:3]])  # 5: same place as 2; 6: turned away
    P[6, :3, :3] = np.diag([-1.0, 1.0, -1.0])
    Ks = np.repeat(K[None], len(P), 0)
    src = select_sources(np.array([2]), Ks, P, SIZE, MVSParams(n_sources=8))[0]
    assert 2 not in src and 5 not in src and 6 not in src and set(src) == {0, 1, 3, 4}


# --- the worker: --depth sensor|mvs|auto and --planar-threshold ---------------------------

def write_capture(folder, scene, with_depth: bool):
    images, depths, P = scene
    folder.mkdir()
    np.savetxt(folder / "camera-intrinsics.txt", K)
    for i, (img, z, pose) in enumerate(zip(images, depths, P)):
        name = folder / f"frame-{i:06d}"
        grey = (img * 255).round().astype(np.uint8)
        cv2.imwrite(f"{name}.color.png", np.repeat(grey[..., None], 3, 2))
        np.savetxt(f"{name}.pose.txt", pose)
        if with_depth:
            cv2.imwrite(f"{name}.depth.png", (z * 1000).round().astype(np.uint16))
    return folder


def worker(repo_root, capture, out, *args):
    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", str(capture), "--out",
                           str(out), "--keyframe-translation", "0.05", *args], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    return proc, json.loads(proc.stdout.splitlines()[-1])


def test_worker_mvs_on_a_capture_without_depth(repo_root, scene, tmp_path):
    capture = write_capture(tmp_path / "rgb", scene, with_depth=False)
    proc, last = worker(repo_root, capture, tmp_path / "out", "--method", "geometry")
    assert proc.returncode == 0, proc.stderr[-2000:] + str(last)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["config"]["depth"] == "auto"
    assert report["substage_seconds"]["mvs"]["size"] == [128, 96]
    planes = json.loads((tmp_path / "out" / "planes.json").read_text())["planes"]
    facing = [p for p in planes if abs(p["normal"][2]) > 0.99]
    wall = [p for p in facing if abs(abs(p["offset"]) - WALL_Z) < 0.05]
    # the wall, in one or (the completed flat part cut off by a gap) two planes, nothing else
    assert 1 <= len(wall) <= 2 and len(wall) == len(facing)
    sources = report["depth_sources"]  # planar completion is on by default for stereo depth
    assert sum(sources.values()) == len(report["keyframes"]) * 128 * 96
    assert sources["stereo"] > 0 and sources["completed"] > 0
    assert report["substage_seconds"]["mvs"]["completion"]["per_keyframe"] > 0
    proc, last = worker(repo_root, capture, tmp_path / "bad", "--depth", "sensor")
    assert proc.returncode == 1 and "--depth sensor" in last["message"]
    assert "frame-000000 has no depth" in last["message"]


def test_worker_depth_completion_off_keeps_stereo_only(repo_root, scene, tmp_path):
    capture = write_capture(tmp_path / "rgb", scene, with_depth=False)
    proc, last = worker(repo_root, capture, tmp_path / "out", "--method", "geometry",
                        "--depth-completion", "off")
    assert proc.returncode == 0, proc.stderr[-2000:] + str(last)
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["depth_sources"]["completed"] == 0 and report["depth_sources"]["stereo"] > 0
    assert "completion" not in report["substage_seconds"]["mvs"]


@pytest.mark.parametrize("case", ["no texture", "no baseline"])
def test_worker_refuses_a_capture_stereo_cannot_see(repo_root, scene, tmp_path, case):
    images, depths, P = scene
    if case == "no texture":
        images = np.full_like(images, 0.5)
    else:
        P = np.repeat(P[3:4], len(P), 0)
    capture = write_capture(tmp_path / "rgb", (images, depths, P), with_depth=False)
    proc, last = worker(repo_root, capture, tmp_path / "out", "--method", "geometry")
    assert proc.returncode == 1 and last["type"] == "error"
    assert "no confident depth in" in last["message"] and str(capture) in last["message"]
    n = 1 if case == "no baseline" else len(P)
    assert f"in {n} of {n} keyframes" in last["message"]
    if case == "no baseline":
        assert "baseline" in last["message"]
    assert not (tmp_path / "out").exists()


def test_worker_depth_mvs_ignores_the_depth_files(repo_root, scene, tmp_path):
    capture = write_capture(tmp_path / "rgbd", scene, with_depth=True)
    for f in capture.glob("*.depth.png"):  # wrong sensor depth: MVS must not read it
        cv2.imwrite(str(f), np.full(SIZE[::-1], 700, np.uint16))
    proc, _ = worker(repo_root, capture, tmp_path / "out", "--method", "geometry", "--depth", "mvs")
    assert proc.returncode == 0, proc.stderr[-2000:]
    planes = json.loads((tmp_path / "out" / "planes.json").read_text())["planes"]
    assert any(abs(abs(p["offset"]) - WALL_Z) < 0.05 for p in planes)
    # the depth files' surface: a plane facing the cameras 0.7 m away
    assert not any(abs(p["normal"][2]) > 0.9 and abs(abs(p["offset"]) - 0.7) < 0.05
                   for p in planes)


def test_rescore_regroups_a_stereo_run_as_the_worker_grouped_it(repo_root, scene, tmp_path):
    """lab.benchmark.rescore on a --depth mvs run gives the worker's planes: the stereo grouping
    parameters, and the joins reading the run's stereo keyframe depth, not the depth files."""
    capture = write_capture(tmp_path / "rgbd", scene, with_depth=True)
    for f in capture.glob("*.depth.png"):  # wrong sensor depth: the regrouping must not read it
        cv2.imwrite(str(f), np.full(SIZE[::-1], 700, np.uint16))
    out, again = tmp_path / "out", tmp_path / "again"
    proc, _ = worker(repo_root, capture, out, "--method", "geometry", "--depth", "mvs")
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = subprocess.run([sys.executable, "-m", "lab.benchmark.rescore", "--folder", str(out),
                           str(capture), str(again)], cwd=repo_root, capture_output=True,
                          text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (v0, f0, a0), (v1, f1, a1) = (read_ply(d / "planar_mesh.ply") for d in (out, again))
    assert len(np.unique(a0["plane_id"])) > 1
    assert np.array_equal(a0["plane_id"], a1["plane_id"]) and np.array_equal(f0, f1)
    assert np.allclose(v0, v1, atol=1e-5)


def test_worker_mvs_on_a_nerfstudio_capture(repo_root, scene, tmp_path):
    images, _, P = scene
    folder = tmp_path / "ns"
    (folder / "images").mkdir(parents=True)
    frames = []
    for i, (img, pose) in enumerate(zip(images, P)):
        grey = (img * 255).round().astype(np.uint8)
        cv2.imwrite(str(folder / "images" / f"{i:03d}.png"), np.repeat(grey[..., None], 3, 2))
        gl = pose @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> OpenGL's
        frames.append({"file_path": f"images/{i:03d}.png", "transform_matrix": gl.tolist()})
    (folder / "transforms.json").write_text(json.dumps({
        "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
        "w": SIZE[0], "h": SIZE[1], "frames": frames}))
    proc, last = worker(repo_root, folder, tmp_path / "out", "--method", "geometry")
    assert proc.returncode == 0, proc.stderr[-2000:] + str(last)
    planes = json.loads((tmp_path / "out" / "planes.json").read_text())["planes"]
    assert any(abs(p["normal"][2]) > 0.99 and abs(abs(p["offset"]) - WALL_Z) < 0.05
               for p in planes)


def test_worker_refit_rounds_follow_the_depth_source(repo_root, scene, tmp_path):
    # the global refit's 2 cm distance scale fits sensor depth; on stereo depth it runs only with
    # --stereo-refit-rounds (docs/METHOD.md, Refitting all planes together)
    capture = write_capture(tmp_path / "rgbd", scene, with_depth=True)
    refits = {}
    for name, args in {"mvs": ("--depth", "mvs"), "sensor": ("--depth", "sensor"),
                       "mvs refit": ("--depth", "mvs", "--stereo-refit-rounds", "2")}.items():
        proc, _ = worker(repo_root, capture, tmp_path / name, "--method", "geometry", *args)
        assert proc.returncode == 0, proc.stderr[-2000:]
        refits[name] = "refitting all planes together" in proc.stdout
    assert refits == {"mvs": False, "sensor": True, "mvs refit": True}
