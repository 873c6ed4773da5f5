"""Online mode (core/online).

Mean-shift, stable ids, growing TSDF, and real ``--online`` worker runs.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from core.fusion.tsdf import TSDFParams, TSDFVolume, grow_volume
from core.online.meanshift import MeanShiftParams, mean_shift
from core.online.tracking import correspondence, match_tracks
from core.results.ply import read_ply
from tests.box_room import K, camera_path, render_depth

OFFLINE_PLANE_KEYS = {"id", "normal", "offset", "centroid", "area", "vertex_count", "color", "kind"}


def test_mean_shift_separates_clusters():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0, 0], [1.2, 0, 0], [0, 1.0, 0.5], [-1, -1, 1]], np.float32)
    sizes = [3000, 1500, 800, 200]
    truth = np.repeat(np.arange(4), sizes)
    x = centres[truth] + rng.normal(0, 0.03, (len(truth), 3)).astype(np.float32)
    labels, modes = mean_shift(x, MeanShiftParams(bandwidth=0.25))
    assert len(modes) == 4
    # Every true cluster is one label and no label spans two clusters.
    pairs = np.unique(np.stack([truth, labels], 1), axis=0)
    assert len(pairs) == 4
    # Modes near the true centres, numbered by density (the largest cluster first).
    assert np.abs(modes - centres).max() < 0.05


def test_mean_shift_bandwidth_merges_close_clusters():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.normal(0, 0.02, (500, 3)), rng.normal(0, 0.02, (500, 3)) + [0.1, 0, 0]])
    labels, modes = mean_shift(x.astype(np.float32))
    assert len(modes) == 1 and (labels == 0).all()  # 0.1 apart: one mode at bandwidth 0.25


def test_mean_shift_empty_input_gives_no_modes():
    labels, modes = mean_shift(np.zeros((0, 3), np.float32))
    assert labels.shape == (0,) and modes.shape == (0, 3)


def _dense_shift_reference(seeds, support, weight, bandwidth, iterations, tol):
    """The flat-kernel shift over the whole (S, B) matrix, in float64 (what _shift's
    neighbourhood sums must equal)."""
    s, b, w = (np.asarray(a, np.float64) for a in (seeds, support, weight))
    s = s.copy()
    active = np.arange(len(s))
    for _ in range(iterations):
        d2 = ((s[active, None, :] - b[None]) ** 2).sum(2)
        inside = (d2 < bandwidth * bandwidth) * w
        mass = inside.sum(1, keepdims=True)
        new = np.where(mass > 0, inside @ b / np.maximum(mass, 1e-12), s[active])
        moved = np.linalg.norm(new - s[active], axis=1)
        s[active] = new
        active = active[moved >= tol * bandwidth]
        if len(active) == 0:
            break
    mass = (((s[:, None, :] - b[None]) ** 2).sum(2) < bandwidth * bandwidth) @ w
    return s, mass


@pytest.mark.parametrize("dims", [3, 2])
def test_mean_shift_neighbourhood_sums_equal_the_dense_kernel(dims):
    from core.online.meanshift import _bin_means, _shift

    rng = np.random.default_rng(5)
    centres = rng.uniform(-2, 2, (12, dims))
    x = centres[rng.integers(0, 12, 6000)] + rng.normal(0, 0.08, (6000, dims))
    x = torch.as_tensor(x.astype(np.float32))
    support, weight = _bin_means(x, 0.25 * 0.25)
    seeds, _ = _bin_means(x, 0.25)
    seeds = torch.cat([seeds, torch.tensor([[9.0] * dims])])  # far from all: an empty window
    modes, mass = _shift(seeds, support, weight.float(), 0.25, 30, 1e-3)
    ref_modes, ref_mass = _dense_shift_reference(seeds, support, weight, 0.25, 30, 1e-3)
    np.testing.assert_allclose(modes.numpy(), ref_modes, atol=1e-5)
    np.testing.assert_array_equal(mass.numpy(), ref_mass)
    assert mass[-1] == 0 and (modes[-1] == 9.0).all()


def test_hungarian_keeps_ids_under_a_permuted_relabelling():
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 5, (4000, 3)).astype(np.float32)
    old = (points[:, 0] // 1).astype(np.int64)  # 5 slabs
    old[points[:, 1] > 4.5] = -1
    tracks = np.array([10, 3, 7, 42, 5])[np.maximum(old, 0)]
    tracks[old < 0] = -1
    perm = np.array([3, 0, 4, 1, 2])
    new_labels = np.where(old >= 0, perm[np.maximum(old, 0)], -1)
    jittered = points + rng.normal(0, 0.001, points.shape).astype(np.float32)
    near = correspondence(points, jittered, 0.01)
    tracked = match_tracks(tracks, near, new_labels, next_id=43)
    now = np.where(new_labels >= 0, tracked.track_ids[np.maximum(new_labels, 0)], -1)
    assert (now == tracks).all()
    assert tracked.changed == 0 and tracked.considered == int((tracks >= 0).sum())
    assert tracked.next_id == 43


def test_hungarian_split_keeps_id_on_the_larger_part_and_counts_changes():
    points = np.stack([np.linspace(0, 1, 1000), np.zeros(1000), np.zeros(1000)], 1)
    tracks = np.full(1000, 8)
    new_labels = (points[:, 0] > 0.7).astype(np.int64)  # 700 + 300
    tracked = match_tracks(tracks, correspondence(points, points, 0.01), new_labels, next_id=9)
    assert tracked.track_ids.tolist() == [8, 9] and tracked.next_id == 10
    assert tracked.changed == 300 and tracked.changed_fraction == pytest.approx(0.3)


def test_grow_volume_keeps_fused_voxels():
    params = TSDFParams(voxel_size=0.08)
    pose = camera_path(8)[0]
    depth = render_depth(pose)
    small = TSDFVolume.allocate(np.array([0.0, 0.0, 0.0]), (24, 24, 16), params)
    small.integrate(depth, K, pose)
    grown = grow_volume(small, np.array([-1.0, -0.5, -0.2]), np.array([4.5, 3.5, 2.8]), params)
    shift = np.round((small.origin - grown.origin) / params.voxel_size).astype(int)
    assert (shift % params.block == 0).all() and (shift > 0).all()
    sl = tuple(slice(s, s + d) for s, d in zip(shift, small.dims))
    assert grown.weight.sum() == small.weight.sum() > 0
    assert np.array_equal(grown.tsdf[sl].numpy(), small.tsdf.numpy())
    assert grow_volume(grown, grown.origin, grown.origin + 0.5, params) is grown


# -- the worker ------------------------------------------------------------------------------------


def _worker(repo_root, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "core", "reconstruct", *map(str, args)],
                            cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _lines(proc: subprocess.Popen, on_line=None) -> list[dict]:
    lines = []
    for raw in proc.stdout:
        msg = json.loads(raw)
        lines.append(msg)
        if on_line is not None:
            on_line(msg)
    proc.wait(timeout=300)
    return lines


def _check_result(folder: Path, partial: bool) -> dict:
    report = json.loads((folder / "report.json").read_text())
    planes = json.loads((folder / "planes.json").read_text())["planes"]
    assert report["complete"] is (not partial) and report["partial"] is partial
    assert planes and all(OFFLINE_PLANE_KEYS | {"track_id"} == set(p) for p in planes)
    vertices, _, attrs = read_ply(folder / "planar_mesh.ply")
    assert {"plane_id", "emb_0", "emb_1", "emb_2"} <= set(attrs)
    assert set(np.unique(attrs["plane_id"])) <= {p["id"] for p in planes}
    assert (folder / "mesh.ply").is_file()
    return {"report": report, "planes": planes}


def test_online_run_writes_partials_atomically_and_a_final_result(repo_root, box_room_capture,
                                                                   tmp_path, capsys):
    out = tmp_path / "out"
    seen = []

    def on_line(msg):  # read each partial folder as soon as it is announced
        if "partial" in msg:
            folder = Path(msg["partial"]["out"])
            seen.append((msg["partial"], _check_result(folder, partial=True)))
            assert not [p for p in folder.iterdir() if p.name.startswith(".staging")]

    proc = _worker(repo_root, box_room_capture, "--out", out, "--online", "--online-every", 2,
                   "--max-keyframes", 6)
    lines = _lines(proc, on_line)
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    assert [s[0]["keyframes"] for s in seen] == [2, 4, 6]
    assert lines[-1]["type"] == "done" and lines[-1]["summary"]["keyframes"] == 6
    final = _check_result(out, partial=False)
    assert not (out / "partials").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".staging")]
    # Stable ids: the large planes seen at keyframe 4 keep their track ids at keyframe 6.
    tracks4 = {p["track_id"] for p in seen[1][1]["planes"] if p["area"] > 1.0}
    tracks6 = {p["track_id"] for p in final["planes"]}
    assert tracks4 and len(tracks4 & tracks6) >= len(tracks4) - 1
    online = final["report"]["online"]
    assert len(online["keyframe_seconds"]) == 6
    assert {"fusion", "cues", "mlp", "mesh", "clustering", "total"} <= set(online["summary_ms"])
    changed = [u["changed_fraction"] for u in online["label_stability"]["updates"]]
    assert changed[0] is None and all(0 <= c <= 1 for c in changed[1:])
    # The timing table: every stage, median and p95 over the 6 keyframes, beside the paper's.
    from core.online.timing import main as timing_main

    assert timing_main([str(out)]) == 0
    table = capsys.readouterr().out
    mlp_row = next(line for line in table.splitlines() if line.startswith("| mlp |"))
    cells = [c.strip() for c in mlp_row.strip("|").split("|")]
    median_ms = np.median([k["mlp"] for k in online["keyframe_seconds"]]) * 1000
    assert float(cells[1]) == pytest.approx(median_ms, abs=0.06) and cells[4] == "61"


def _copy_frames(src: Path, dst: Path, n: int, delay: float) -> None:
    shutil.copy(src / "camera-intrinsics.txt", dst / "camera-intrinsics.txt")
    for i in range(n):  # as a capture app would: depth and pose first, colour last
        time.sleep(delay)
        for kind in ("depth.png", "pose.txt", "color.png"):
            name = f"frame-{i:06d}.{kind}"
            shutil.copy(src / name, dst / f".{name}")
            (dst / f".{name}").rename(dst / name)


def test_follow_reads_a_growing_folder(repo_root, box_room_capture, tmp_path):
    live = tmp_path / "live"
    live.mkdir()
    writer = threading.Thread(target=_copy_frames, args=(box_room_capture, live, 4, 0.3))
    writer.start()
    proc = _worker(repo_root, live, "--out", tmp_path / "out", "--online", "--follow",
                   "--idle-timeout", 2, "--online-every", 2)
    lines = _lines(proc)
    writer.join()
    assert proc.returncode == 0, proc.stderr.read()[-2000:]
    assert [m["partial"]["keyframes"] for m in lines if "partial" in m] == [2, 4]
    report = _check_result(tmp_path / "out", partial=False)["report"]
    assert report["keyframes"] == [f"frame-{i:06d}" for i in range(4)]


def test_bad_frames_give_clear_errors(repo_root, box_room_capture, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(box_room_capture, bad)
    (bad / "frame-000008.depth.png").write_bytes(b"not a png")  # keyframe 2 of 4 (0, 8, 15, 23)
    proc = _worker(repo_root, bad, "--out", tmp_path / "out", "--online", "--max-keyframes", 4)
    lines = _lines(proc)
    assert proc.returncode == 1
    assert lines[-1]["type"] == "error"
    assert "keyframe 2 (frame frame-000008)" in lines[-1]["message"]
    assert "frame-000008.depth.png" in lines[-1]["message"]
    assert not (tmp_path / "out" / "planes.json").exists()
    assert not (tmp_path / "out" / "partials").exists()

    # Following: a frame whose pose never arrives is reported once the folder stays idle.
    live = tmp_path / "live"
    live.mkdir()
    _copy_frames(box_room_capture, live, 1, 0.0)
    shutil.copy(box_room_capture / "frame-000001.color.png", live / "frame-000001.color.png")
    shutil.copy(box_room_capture / "frame-000001.depth.png", live / "frame-000001.depth.png")
    proc = _worker(repo_root, live, "--out", tmp_path / "out2", "--online", "--follow",
                   "--idle-timeout", 1)
    lines = _lines(proc)
    assert proc.returncode == 1 and "frame-000001.pose.txt" in lines[-1]["message"]


def test_online_needs_the_airplanes_method(repo_root, box_room_capture, tmp_path):
    proc = _worker(repo_root, box_room_capture, "--out", tmp_path, "--online",
                   "--method", "geometry")
    proc.wait(timeout=60)
    assert proc.returncode == 2 and "--online needs --method airplanes" in proc.stderr.read()


def test_reconstructor_gives_each_keyframe_its_index_and_grows_the_volume():
    from core.cues import make_provider
    from core.embeddings.mlp import MLPParams
    from core.online.reconstructor import OnlineReconstructor

    base, seen = make_provider("default"), []

    def provider(color, depth, K_, index=None):  # the real provider, recording its index
        seen.append(index)
        return base(color, depth, K_, index=index)

    rec = OnlineReconstructor(TSDFParams(voxel_size=0.08), MLPParams(iterations_per_keyframe=2),
                              provider=provider, grow_margin=0.0)
    dims = []
    for pose in camera_path(8)[::2]:
        depth = render_depth(pose)
        color = np.dstack([(np.clip(depth / 5, 0, 1) * 255).astype(np.uint8)] * 3)
        rec.add_keyframe(color, depth, K, pose)
        dims.append(np.prod(rec.volume.dims))
    assert seen == [0, 1, 2, 3]
    assert dims[-1] > dims[0]  # later cameras see beyond the first frame's box
    rec.wait_mlp()  # the last keyframe's MLP update runs beside the keyframe path
    assert rec.trainer.iterations == 8
    update = rec.update()
    assert update is not None and len(update.track_ids) >= 3
    assert update.changed_fraction is None  # the first assignment
    assert sorted(update.track_ids) == list(update.track_ids)


def test_mlp_overlap_gives_the_same_weights_and_planes_as_in_line():
    """The MLP update running in a worker thread beside the next keyframe's fusion and cues
    trains on the same keyframes in the same order: bit-identical weights and planes."""
    from core.cues import make_provider
    from core.embeddings.mlp import MLPParams
    from core.online.reconstructor import OnlineReconstructor

    recs = [OnlineReconstructor(TSDFParams(voxel_size=0.08), MLPParams(iterations_per_keyframe=3),
                                provider=make_provider("default"), overlap_mlp=overlap)
            for overlap in (False, True)]
    for pose in camera_path(8)[::2]:
        depth = render_depth(pose)
        color = np.dstack([(np.clip(depth / 5, 0, 1) * 255).astype(np.uint8)] * 3)
        for rec in recs:
            t = rec.add_keyframe(color, depth, K, pose)
            assert t["wall"] >= t["fusion"] + t["cues"]
    updates = [rec.update() for rec in recs]
    for rec in recs:
        assert rec.trainer.iterations == 12 and all("mlp" in t for t in rec.timings)
        rec.close()
    weights = [rec.trainer.model.state_dict() for rec in recs]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert np.array_equal(updates[0].labels, updates[1].labels)
    assert np.array_equal(updates[0].embeddings, updates[1].embeddings)


def test_background_planes_updates_equal_the_in_line_ones_whenever_they_run():
    """Planes updates queued in the planes thread and held back until every keyframe has been
    fused and trained on still see the TSDF and the MLP of their own keyframe: the same labels,
    ids, embeddings and planarized mesh as updates made in line, and the keyframe path that
    queued them did none of their work."""
    from core.cues import make_provider
    from core.embeddings.mlp import MLPParams
    from core.online.reconstructor import OnlineReconstructor

    recs = {bg: OnlineReconstructor(TSDFParams(voxel_size=0.08),
                                    MLPParams(iterations_per_keyframe=2),
                                    provider=make_provider("default"), background_planes=bg,
                                    max_queued_updates=8) for bg in (False, True)}
    gate = threading.Event()
    futures = {bg: [] for bg in recs}
    for i, pose in enumerate(camera_path(8)):
        depth = render_depth(pose)
        color = np.dstack([(np.clip(depth / 5, 0, 1) * 255).astype(np.uint8)] * 3)
        for bg, rec in recs.items():
            rec.add_keyframe(color, depth, K, pose)
            if i % 2 == 1:
                hold = bg and not futures[bg]  # the first update blocks the planes thread
                then = (lambda u: (gate.wait(30), u)[1]) if hold else None
                futures[bg].append(rec.request_update(then))
    assert not any(f.done() for f in futures[True])  # all still queued behind the first
    gate.set()
    updates = {bg: [f.result(timeout=120) for f in fs] for bg, fs in futures.items()}
    for rec in recs.values():
        rec.close()
    assert len(updates[True]) == 4 and all(u is not None for u in updates[True])
    for a, b in zip(updates[False], updates[True]):
        assert np.array_equal(a.labels, b.labels) and np.array_equal(a.track_ids, b.track_ids)
        assert np.array_equal(a.embeddings, b.embeddings)
        assert np.array_equal(a.planar.vertices, b.planar.vertices)
        assert a.changed_fraction == b.changed_fraction
    for bg, rec in recs.items():
        for t in rec.timings[1::2]:  # the keyframes that asked for an update
            planes = t["mesh"] + t["embed"] + t["clustering"]
            own = t["wall"] - t["fusion"] - t["cues"] - t["wait"]
            assert (own >= planes) if not bg else (own < planes and t["latency"] >= planes)


def test_a_failed_background_update_is_raised_by_the_next_request_or_close():
    from core.cues import make_provider
    from core.embeddings.mlp import MLPParams
    from core.online.reconstructor import OnlineReconstructor

    def fail(update):
        raise RuntimeError("disk full while writing the partial")

    for then_close in (False, True):
        rec = OnlineReconstructor(TSDFParams(voxel_size=0.08), MLPParams(iterations_per_keyframe=1),
                                  provider=make_provider("default"), max_queued_updates=1)
        pose = camera_path(8)[0]
        depth = render_depth(pose)
        color = np.dstack([(np.clip(depth / 5, 0, 1) * 255).astype(np.uint8)] * 3)
        rec.add_keyframe(color, depth, K, pose)
        failed = rec.request_update(fail)
        with pytest.raises(RuntimeError, match="disk full"):
            failed.result(timeout=120)
        with pytest.raises(RuntimeError, match="disk full"):
            if then_close:
                rec.close()
            else:
                rec.request_update()
        rec.close()  # the error was raised once; closing again is clean


def test_online_mlp_iterations_from_the_config_set_the_update_per_keyframe():
    """``--online-mlp-iterations`` is the number of MLP iterations each keyframe's update runs
    (the worker's own reconstructor, real cues and MLP)."""
    from core.config import ReconstructionConfig
    from core.cues import make_provider
    from core.online.pipeline import _reconstructor

    config = ReconstructionConfig(online_mlp_iterations=2, voxel_size=0.08)
    assert config.online_mlp_params().iterations_per_keyframe == 2
    rec = _reconstructor(config, make_provider("default"), "cpu")
    for pose in camera_path(6)[::2]:
        depth = render_depth(pose)
        color = np.dstack([(np.clip(depth / 5, 0, 1) * 255).astype(np.uint8)] * 3)
        rec.add_keyframe(color, depth, K, pose)
    rec.close()
    assert rec.trainer.iterations == 3 * 2
