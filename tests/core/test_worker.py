"""The worker as the add-on runs it: a real `python -m core reconstruct` subprocess."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from core.results.ply import read_ply
from core.results.writer import MANIFEST
from tests.box_room import PLANES


def run_worker(repo_root, *args):
    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", *map(str, args)],
                          cwd=repo_root, capture_output=True, text=True, timeout=600)
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    return proc, lines


@pytest.fixture(scope="module")
def box_room_result(repo_root, box_room_capture, tmp_path_factory):
    out = tmp_path_factory.mktemp("result")
    proc, lines = run_worker(repo_root, box_room_capture, "--out", out, "--method", "geometry")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return out, lines


def test_protocol_lines(box_room_result):
    _, lines = box_room_result
    assert all(line["type"] == "progress" for line in lines[:-1])
    progress = [line["progress"] for line in lines[:-1]]
    assert progress == sorted(progress) and 0 <= progress[0] and progress[-1] <= 1
    assert {"read", "fusion", "mesh", "grouping", "planarize", "write"} <= {
        line["stage"] for line in lines[:-1]}
    assert lines[-1]["type"] == "done" and lines[-1]["summary"]["planes"] >= 5


def _match_planes(planes):
    """Each seen box-room plane matched by exactly one result plane (normal 2 deg, offset 2 cm)."""
    seen = {name: (np.array(n, float), d) for name, (n, d) in PLANES.items() if name != "ceiling"}
    for name, (normal, offset) in seen.items():
        match = [p for p in planes if np.dot(p["normal"], normal) > np.cos(np.deg2rad(2))
                 and abs(p["offset"] - offset) < 0.02]
        assert len(match) == 1, f"{name}: {len(match)} planes match"
    return seen


def test_airplanes_method_finds_the_box_room_planes(repo_root, box_room_capture, tmp_path):
    proc, lines = run_worker(repo_root, box_room_capture, "--out", tmp_path, "--method",
                             "airplanes")
    assert proc.returncode == 0, proc.stderr[-3000:]
    planes = json.loads((tmp_path / "planes.json").read_text())["planes"]
    seen = _match_planes([p for p in planes if p["area"] > 0.2])
    assert len([p for p in planes if p["area"] > 0.2]) == len(seen)
    _, _, attrs = read_ply(tmp_path / "planar_mesh.ply")
    assert {"emb_0", "emb_1", "emb_2"} <= set(attrs)
    report = json.loads((tmp_path / "report.json").read_text())
    assert {"cues", "embeddings", "grouping"} <= set(report["stage_seconds"])
    assert report["planar_mask_threshold"] == 0.0  # auto with the training-free cues: off


def test_planar_threshold_leaves_voxels_out(repo_root, box_room_capture, tmp_path):
    counts = {}
    for threshold in ("0", "0.9"):
        out = tmp_path / threshold
        proc, _ = run_worker(repo_root, box_room_capture, "--out", out, "--method", "airplanes",
                             "--planar-threshold", threshold, "--mlp-iterations", "5")
        assert proc.returncode == 0, proc.stderr[-3000:]
        report = json.loads((out / "report.json").read_text())
        assert report["planar_mask_threshold"] == float(threshold)
        counts[threshold] = report["counts"]["mesh_vertices"]
    assert counts["0.9"] < 0.95 * counts["0"]


@pytest.mark.parametrize("cues,given,used", [("default", None, 0.0), ("oracle", None, 0.25),
                                             ("learned", None, 0.25), ("default", 0.4, 0.4),
                                             ("oracle", 0.0, 0.0)])
def test_planar_mask_threshold_auto(cues, given, used):
    from core.config import ReconstructionConfig

    config = ReconstructionConfig(cues=cues, planar_threshold=given)
    assert config.planar_mask_threshold() == used


def test_embedding_grouping_options_reach_ransac():
    from core.cli.reconstruct import parse_config

    _, paper = parse_config(["capture", "--out", "o", "--embedding-radius", "0.5",
                             "--embedding-normal-threshold", "0"])
    params = paper.grouping_params()
    assert (params.embedding_radius, params.embedding_normal_threshold) == (0.5, 0.0)
    default = parse_config(["capture", "--out", "o"])[1].grouping_params()
    assert (default.embedding_radius, default.embedding_normal_threshold) == (0.7, 0.6)


def test_finds_the_box_room_planes(box_room_result):
    out, _ = box_room_result
    planes = json.loads((out / "planes.json").read_text())["planes"]
    _match_planes(planes)
    seen = {name: (np.array(n, float), d) for name, (n, d) in PLANES.items() if name != "ceiling"}
    for name, (normal, offset) in seen.items():
        match = [p for p in planes if np.dot(p["normal"], normal) > np.cos(np.deg2rad(2))
                 and abs(p["offset"] - offset) < 0.02]
        assert len(match) == 1, f"{name}: {len(match)} planes match"
    assert len(planes) == len(seen)  # the ceiling is never in view; nothing else is planar
    kinds = sorted(p["kind"] for p in planes)
    assert kinds == ["floor", "table_top", "wall", "wall", "wall", "wall"]


def test_planar_mesh_lies_on_its_planes(box_room_result):
    out, _ = box_room_result
    planes = json.loads((out / "planes.json").read_text())["planes"]
    v, f, attrs = read_ply(out / "planar_mesh.ply")
    pid = attrs["plane_id"]
    normals = np.array([p["normal"] for p in planes])[pid]
    offsets = np.array([p["offset"] for p in planes])[pid]
    assert np.abs((v * normals).sum(1) + offsets).max() < 1e-4
    assert (pid >= 0).all() and len(f) > 0
    assert {"red", "green", "blue"} <= set(attrs)
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] and set(report["stage_seconds"]) >= {"fusion", "grouping"}
    assert sorted(p.name for p in out.iterdir()) == [
        MANIFEST, "mesh.ply", "planar_mesh.ply", "planes.json", "report.json"]
    manifest = json.loads((out / MANIFEST).read_text())["files"]  # the sizes as committed
    assert manifest == {p.name: p.stat().st_size for p in out.iterdir() if p.name != MANIFEST}


def test_deterministic(repo_root, box_room_capture, box_room_result, tmp_path):
    out, _ = box_room_result
    proc, _ = run_worker(repo_root, box_room_capture, "--out", tmp_path, "--method", "geometry")
    assert proc.returncode == 0
    assert (tmp_path / "planar_mesh.ply").read_bytes() == (out / "planar_mesh.ply").read_bytes()


def _assert_failed_cleanly(proc, lines, out, match):
    assert proc.returncode == 1
    assert lines[-1]["type"] == "error" and match in lines[-1]["message"], lines[-1]
    assert not out.exists() or list(out.iterdir()) == []


@pytest.mark.parametrize("name, damage, match", [
    ("frame-000004.depth.png", None, "frame-000004"),
    ("frame-000007.depth.png", b"\x89PNG broken", "frame-000007.depth.png"),
    ("frame-000001.pose.txt", b"1 0 0 0\n0 1 0 0\n0 0 1 inf\n0 0 0 1\n", "frame-000001.pose.txt"),
], ids=["missing depth", "corrupt depth", "non-finite pose"])
def test_bad_frame_fails_cleanly(repo_root, box_room_capture, tmp_path, name, damage, match):
    cap = tmp_path / "cap"
    shutil.copytree(box_room_capture, cap)
    if damage is None:
        (cap / name).unlink()
    else:
        (cap / name).write_bytes(damage)
    out = tmp_path / "out"
    proc, lines = run_worker(repo_root, cap, "--out", out, "--method", "geometry")
    _assert_failed_cleanly(proc, lines, out, match)


def test_empty_mesh_fails_cleanly(repo_root, box_room_capture, tmp_path):
    cap = tmp_path / "cap"
    shutil.copytree(box_room_capture, cap)
    out = tmp_path / "out"
    # Every surface is further than 0.3 m: nothing is fused.
    proc, lines = run_worker(repo_root, cap, "--out", out, "--max-depth", "0.3")
    _assert_failed_cleanly(proc, lines, out, "")
    assert "depth" in lines[-1]["message"]


def test_volume_too_large_is_refused_with_advice(repo_root, box_room_capture, tmp_path):
    out = tmp_path / "out"
    proc, lines = run_worker(repo_root, box_room_capture, "--out", out, "--voxel-size", "0.005",
                             "--memory-budget-gib", "0.05")
    _assert_failed_cleanly(proc, lines, out, "voxel")


def test_old_results_survive_a_failed_run(repo_root, box_room_capture, box_room_result, tmp_path):
    out, _ = box_room_result
    before = (out / "planes.json").read_bytes()
    proc, lines = run_worker(repo_root, tmp_path / "nope", "--out", out)
    assert proc.returncode == 1 and "not found" in lines[-1]["message"]
    assert (out / "planes.json").read_bytes() == before
    assert not [p for p in out.iterdir() if p.name.startswith(".staging")]


def test_redkitchen_planes(repo_root, redkitchen, tmp_path):
    proc, lines = run_worker(repo_root, redkitchen, "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    planes = json.loads((tmp_path / "planes.json").read_text())["planes"]
    assert len(planes) >= 5
    big = [p for p in planes if p["area"] > 0.3]
    assert len(big) >= 4
