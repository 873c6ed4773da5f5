"""Replica scenes in the NICE-SLAM layout, written as its download holds them, read back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.readers import read_capture
from tests.core.reader_fixtures import check_round_trip, depth_png, dump, image, poses

SIZE = (120, 68)  # small, the aspect of Replica's 1200 x 680
K = np.array([[60.0, 0, 59.5], [0, 60.0, 33.5], [0, 0, 1.0]])
N = 4
# Poses far from the origin: the reader must keep them as they are.
POSES = poses(N, seed=5, offset=(1000.0, -250.0, 40.0))


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def write_replica(root: Path, depth=True, params=True) -> Path:
    for i in range(N):
        image(root / "results" / f"frame{i:06d}.jpg", SIZE, seed=i)
        if depth:
            depth_png(root / "results" / f"depth{i:06d}.png", SIZE, 13107)  # 2 m at 6553.5
    np.savetxt(root / "traj.txt", POSES.reshape(N, 16), fmt="%.17g")
    if params:
        cam = {"w": SIZE[0], "h": SIZE[1], "fx": 60.0, "fy": 60.0, "cx": 59.5, "cy": 33.5,
               "scale": 6553.5}
        (root.parent / "cam_params.json").write_text(json.dumps({"camera": cam}))
    return root


def test_replica_round_trip_and_depth_scale(tmp_path):
    root = write_replica(tmp_path / "Replica" / "room0")
    cap = read_capture(root)
    assert cap.format == "replica" and cap.metadata["warnings"] == []
    check_round_trip(cap, POSES, K)
    assert load_depth(cap, cap.frames[2])[3, 3] == pytest.approx(2.0)
    assert load_depth(cap, cap.frames[2])[0, 0] == 0
    assert dump(root)["format"] == "replica"


def test_replica_without_cam_params_uses_nice_slam_defaults(tmp_path):
    root = write_replica(tmp_path / "office0", params=False)
    with pytest.raises(CaptureError, match=r"frame000000.jpg: image is 120x68 but the capture "
                                           "says 1200x680"):
        read_capture(root)
    for i in range(N):
        image(root / "results" / f"frame{i:06d}.jpg", (1200, 680))
        depth_png(root / "results" / f"depth{i:06d}.png", (1200, 680), 6553)
    cap = read_capture(root)
    assert cap.frames[0].K[0, 2] == 599.5 and "NICE-SLAM" in cap.metadata["warnings"][0]
    assert cap.depth_scale == pytest.approx(1 / 6553.5)


def test_replica_malformed_files_name_the_file(tmp_path):
    root = write_replica(tmp_path / "Replica" / "room1")
    np.savetxt(root / "traj.txt", POSES[:3].reshape(3, 16))
    with pytest.raises(CaptureError, match=r"traj.txt: 3 poses, but frame000003.jpg needs line 4"):
        read_capture(root)
    np.savetxt(root / "traj.txt", POSES[:, :3].reshape(N, 12))
    with pytest.raises(CaptureError, match="traj.txt: expected 16 numbers"):
        read_capture(root)
    bad = POSES.copy()
    bad[1, :3, :3] *= 2.0  # a scaled rotation: not a camera pose
    np.savetxt(root / "traj.txt", bad.reshape(N, 16))
    with pytest.raises(CaptureError, match=r"traj.txt, line 2: pose is not a rigid transform"):
        read_capture(root)
    write_replica(root)
    (root / "results" / "depth000002.png").unlink()
    with pytest.raises(CaptureError, match="missing depth image depth000002.png"):
        read_capture(root)
    write_replica(root)
    (root.parent / "cam_params.json").write_text(json.dumps({"camera": {"w": 120}}))
    with pytest.raises(CaptureError, match="cam_params.json: missing 'h'"):
        read_capture(root)
