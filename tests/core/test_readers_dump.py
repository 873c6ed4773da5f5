"""``python -m core.readers.dump``: what the Blender side reads a capture through."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from core.planes.kinds import z_up_alignment

REPO = Path(__file__).resolve().parents[2]
K = np.array([[500.0, 0.0, 300.2], [0.0, 450.0, 190.7], [0.0, 0.0, 1.0]])


def _write(root: Path, n: int = 3) -> list[np.ndarray]:
    root.mkdir()
    np.savetxt(root / "camera-intrinsics.txt", K)
    poses = []
    for i in range(n):
        pose = np.eye(4)
        pose[:3, 3] = [0.1 * i, 0.0, 0.0]
        cv2.imwrite(str(root / f"frame-{i:06d}.color.png"), np.zeros((400, 640, 3), np.uint8))
        np.savetxt(root / f"frame-{i:06d}.pose.txt", pose)
        poses.append(pose)
    return poses


def _dump(path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "core.readers.dump", str(path)], cwd=REPO,
                          capture_output=True, text=True)


def test_dump_prints_frames_and_alignment(tmp_path):
    poses = _write(tmp_path / "room")
    run = _dump(tmp_path / "room")
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["name"] == "room" and data["format"] == "7scenes"
    assert [f["name"] for f in data["frames"]] == ["frame-000000", "frame-000001", "frame-000002"]
    for frame, pose in zip(data["frames"], poses):
        np.testing.assert_allclose(frame["K"], K)
        np.testing.assert_allclose(frame["cam_to_world"], pose)
        assert frame["color_size"] == [640, 400]
        assert frame["color_path"].endswith(".color.png")
    np.testing.assert_allclose(data["z_up_alignment"], z_up_alignment(data["up"]))


def test_dump_of_a_missing_capture_says_so(tmp_path):
    run = _dump(tmp_path / "nowhere")
    assert run.returncode == 2 and run.stdout == ""
    assert "capture not found" in run.stderr
