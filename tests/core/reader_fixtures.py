"""Shared pieces of the per-format reader tests: known cameras and the round-trip checks.

The tests write these cameras in each format's own conventions and read them back: poses must
come back within 1e-6, K exactly, and a point in front of a source camera must land on the pixel
the source convention puts it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

GL = np.diag([1.0, -1.0, -1.0, 1.0])
P_CAM = np.array([0.3, -0.2, 2.5])  # a point in front of each camera, OpenCV camera axes
REPO = Path(__file__).resolve().parents[2]


def poses(n: int, seed: int = 0, spread: float = 2.0, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``n`` random rigid camera-to-world poses (OpenCV camera axes)."""
    rng = np.random.default_rng(seed)
    T = np.repeat(np.eye(4)[None], n, axis=0)
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.uniform(-spread, spread, size=(n, 3)) + np.asarray(offset)
    return T


def image(path: Path, size: tuple[int, int], seed: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    ok = cv2.imwrite(str(path), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    assert ok, path


def depth_png(path: Path, size: tuple[int, int], value: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    d = np.full((size[1], size[0]), value, np.uint16)
    d[0, 0] = 0
    assert cv2.imwrite(str(path), d)


def pixel_of(frame, world_point) -> np.ndarray:
    """Where the capture's frame puts a world point (OpenCV pixels); asserts it is in front."""
    Xc = np.linalg.inv(frame.cam_to_world) @ np.append(world_point, 1.0)
    assert Xc[2] > 0, "the point must be in front of the camera"
    return (frame.K @ Xc[:3])[:2] / Xc[2]


def check_round_trip(cap, expected_poses: np.ndarray, K: np.ndarray) -> None:
    """Poses within 1e-6, K exact, and P_CAM of each camera on K's pixel."""
    assert len(cap.frames) == len(expected_poses)
    source_pixel = (K @ P_CAM)[:2] / P_CAM[2]
    for i, f in enumerate(cap.frames):
        assert np.abs(f.cam_to_world - expected_poses[i]).max() < 1e-6, f"pose {i}"
        assert np.array_equal(f.K, K), f"K {i}: {f.K}"
        X = (expected_poses[i] @ np.append(P_CAM, 1.0))[:3]
        assert np.allclose(pixel_of(f, X), source_pixel, atol=1e-6)


def dump(path: Path) -> dict:
    """What Blender's Import Posed Capture reads: ``python -m core.readers.dump PATH``."""
    done = subprocess.run([sys.executable, "-m", "core.readers.dump", str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)
