"""Poses far from the origin (issue #16): a capture a million metres out is re-centred in float64
before the float32 stages and every output is put back in its own frame, offline and online."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.capture import origin_offset
from core.readers import read_capture
from core.results.ply import read_ply

SHIFT = np.array([1.0e6, -2.0e6, 1.0e6])  # metres; float32 keeps 6-25 cm out here


def _translated(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    for path in dst.glob("*.pose.txt"):
        pose = np.loadtxt(path)
        pose[:3, 3] += SHIFT
        np.savetxt(path, pose, fmt="%.10f")
    return dst


def _run(repo_root, capture: Path, out: Path, *extra) -> list[dict]:
    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", str(capture), "--out",
                           str(out), "--max-keyframes", "8", *map(str, extra)], cwd=repo_root,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def _result(out: Path) -> dict:
    planes = json.loads((out / "planes.json").read_text())["planes"]
    return {"planes": planes, "report": json.loads((out / "report.json").read_text()),
            "planar": read_ply(out / "planar_mesh.ply")[0], "mesh": read_ply(out / "mesh.ply")[0]}


# Tolerances. The geometry method is exact up to float64's rounding of the shift (1e-10 m). The
# embedding MLP's training amplifies a 1e-10 m change of the poses (measured: the untranslated
# capture with 1e-10 m added to every camera changes plane vertex counts by up to 0.5% and
# normals by up to 0.3 degrees), so after the exact TSDF mesh the AirPlanes methods are held to
# centimetres; float32 without re-centring rounds every position a million metres out to 6-25 cm.
EXACT = {"normal": 1e-7, "offset": 1e-6, "centroid": 1e-6, "count": 0.0, "vertex": 1e-6}
MLP = {"normal": 1e-2, "offset": 5e-3, "centroid": 2e-2, "count": 0.03, "vertex": 1e-6}


def _same_in_original_frame(near: dict, far: dict, tol: dict) -> None:
    """``far`` (the translated capture's result) equals ``near`` once SHIFT is taken off: the
    TSDF mesh exactly, and every plane (with EXACT) or every large plane (with MLP: small planes
    split or merge with the embedding's chaos) matched to the far plane nearest its centroid."""
    assert far["report"]["origin_offset"] == SHIFT.tolist()
    assert near["report"]["origin_offset"] == [0.0, 0.0, 0.0]
    assert any("re-centred by" in w for w in far["report"]["warnings"])
    assert not any("re-centred" in w for w in near["report"]["warnings"])
    assert far["planar"].dtype == np.float64 and near["planar"].dtype == np.float32
    assert far["mesh"].shape == near["mesh"].shape  # the TSDF mesh comes before the MLP
    assert np.abs(far["mesh"] - SHIFT - near["mesh"]).max() <= tol["vertex"]
    if tol is EXACT:
        assert len(far["planes"]) == len(near["planes"]) > 0
        assert np.abs(far["planar"] - SHIFT - near["planar"]).max() <= tol["vertex"]
    far_centroids = np.array([p["centroid"] for p in far["planes"]]) - SHIFT
    large = [p for p in near["planes"] if tol is EXACT or p["vertex_count"] >= 1000]
    assert len(large) >= 5  # the box room's floor, walls and ceiling at least
    for a in large:
        b = far["planes"][int(np.argmin(np.linalg.norm(far_centroids - a["centroid"], axis=1)))]
        assert np.abs(np.subtract(b["normal"], a["normal"])).max() <= tol["normal"]
        # The far plane n' . x + d' = 0 passes through the near plane's centroid moved by SHIFT
        # (n' . SHIFT + d' first: both are millions, their sum is the room's offset).
        nb = np.asarray(b["normal"])
        assert abs(float(nb @ a["centroid"]) + (b["offset"] + float(nb @ SHIFT))) <= tol["offset"]
        assert np.abs(np.subtract(b["centroid"], SHIFT) - a["centroid"]).max() <= tol["centroid"]
        assert abs(b["vertex_count"] - a["vertex_count"]) <= tol["count"] * a["vertex_count"]


@pytest.fixture(scope="module")
def far_capture(box_room_capture, tmp_path_factory) -> Path:
    return _translated(box_room_capture, tmp_path_factory.mktemp("far") / "capture")


def test_offset_is_whole_kilometres_and_only_when_far():
    assert not origin_offset(np.array([[999.0, -5.0, 2.0]])).any()
    assert origin_offset(np.array([[1e6 + 3.2, 4.0, -2e6 - 0.4]])).tolist() == [1e6, 0.0, -2e6]
    assert not origin_offset(np.zeros((0, 3))).any()


def test_the_reader_keeps_the_frame_and_recentring_is_exact(box_room_capture, far_capture):
    near, far = read_capture(box_room_capture), read_capture(far_capture)
    local = far.recentred()
    assert local.origin_offset.tolist() == SHIFT.tolist()
    assert near.recentred() is near
    np.testing.assert_allclose(far.poses()[:, :3, 3] - SHIFT, near.poses()[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(local.poses(), near.poses(), atol=1e-9)


@pytest.mark.parametrize("method, tol", [("geometry", EXACT), ("airplanes", MLP)])
def test_offline_far_capture_gives_the_same_planes_in_its_own_frame(
        repo_root, box_room_capture, far_capture, tmp_path, method, tol):
    _run(repo_root, box_room_capture, tmp_path / "near", "--method", method)
    _run(repo_root, far_capture, tmp_path / "far", "--method", method)
    _same_in_original_frame(_result(tmp_path / "near"), _result(tmp_path / "far"), tol)


def test_online_far_capture_result_in_its_own_frame(repo_root, box_room_capture, far_capture,
                                                    tmp_path):
    """The TSDF mesh equals the near run's once SHIFT is taken off, and every plane is written in
    the capture's frame: inside the moved room, its equation through its own centroid. The planes
    themselves are not compared with the near run's: the online mean-shift on the MLP's
    embeddings amplifies float rounding (on one machine the far run's floor took in part of a
    wall, with the code before and after 2c3478f alike)."""
    args = ("--online", "--online-every", 4)
    _run(repo_root, box_room_capture, tmp_path / "near", *args)
    _run(repo_root, far_capture, tmp_path / "far", *args)
    near, far = _result(tmp_path / "near"), _result(tmp_path / "far")
    assert far["report"]["origin_offset"] == SHIFT.tolist()
    assert far["mesh"].dtype == np.float64 and far["mesh"].shape == near["mesh"].shape
    assert np.abs(far["mesh"] - SHIFT - near["mesh"]).max() <= MLP["vertex"]
    assert len(far["planes"]) >= 5
    for plane in far["planes"]:
        n, local = np.asarray(plane["normal"]), np.subtract(plane["centroid"], SHIFT)
        assert local.min() > -0.2 and (local < [4.2, 3.2, 2.7]).all()  # the room, moved
        assert abs(n @ local + plane["offset"] + n @ SHIFT) < 1e-6


def test_online_far_capture_partial_in_its_own_frame(repo_root, far_capture, tmp_path):
    """The first partial folder, read while the run is stopped (SIGSTOP) right after announcing
    it, with eight keyframes still to go."""
    out = tmp_path / "far"
    proc = subprocess.Popen([sys.executable, "-m", "core", "reconstruct", str(far_capture),
                             "--out", str(out), "--online", "--online-every", "4",
                             "--max-keyframes", "12"], cwd=repo_root, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        for line in proc.stdout:
            if '"partial"' in line:
                proc.send_signal(signal.SIGSTOP)
                staged = _result(Path(json.loads(line)["partial"]["out"]))
                break
        else:
            raise AssertionError("no partial was announced")
    finally:
        proc.kill()
        proc.wait()
    assert staged["report"]["partial"] is True
    assert staged["report"]["origin_offset"] == SHIFT.tolist()
    for key in ("planar", "mesh"):
        local = staged[key] - SHIFT
        assert staged[key].dtype == np.float64
        assert local.min() > -0.2 and (local.max(0) < [4.2, 3.2, 2.7]).all()  # the room, moved
    for plane in staged["planes"]:
        n = np.asarray(plane["normal"])
        assert abs(n @ np.subtract(plane["centroid"], SHIFT) + plane["offset"] + n @ SHIFT) < 1e-6


def _charts_match(near: Path, far: Path) -> None:
    a = json.loads((near / "textures.json").read_text())["planes"]
    b = json.loads((far / "textures.json").read_text())["planes"]
    assert len(a) == len(b) > 0
    for pa, pb in zip(a, b):
        assert pa["size"] == pb["size"] and pa["image"] == pb["image"]
        assert np.abs(np.subtract(pb["origin"], SHIFT) - pa["origin"]).max() < 1e-6
        assert abs(pb["offset"] + float(np.asarray(pb["normal"]) @ SHIFT) - pa["offset"]) < 1e-6
        assert (near / pa["image"]).read_bytes() == (far / pb["image"]).read_bytes()


def test_textures_of_a_far_capture_in_its_own_frame(repo_root, box_room_capture, far_capture,
                                                    tmp_path):
    """Charts baked on the re-centred poses, written in the capture's frame: in the
    reconstruction (--texture) and in a later rebake (python -m core texture)."""
    for name, capture in (("near", box_room_capture), ("far", far_capture)):
        _run(repo_root, capture, tmp_path / name, "--method", "geometry", "--texture")
    _charts_match(tmp_path / "near", tmp_path / "far")
    for name in ("near", "far"):
        proc = subprocess.run([sys.executable, "-m", "core", "texture", str(tmp_path / name),
                               "--texel", "0.03"], cwd=repo_root, capture_output=True, text=True,
                              timeout=900)
        assert proc.returncode == 0, proc.stderr[-2000:]
    _charts_match(tmp_path / "near", tmp_path / "far")
