"""--min-depth-confidence through the real worker: the box room as a Polycam export whose floor
depth ARKit marked low-confidence; dropping low confidence removes the floor plane, and only it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.box_room import PLANES, SIZE, K, camera_path, render_depth
from tests.core.reader_fixtures import GL

pytestmark = pytest.mark.slow


def write_polycam_box_room(root: Path, n: int = 12) -> Path:
    kf = root / "keyframes"
    for d in ("images", "cameras", "depth", "confidence"):
        (kf / d).mkdir(parents=True, exist_ok=True)
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    for i, pose in enumerate(camera_path(n)):
        stamp = 5000000 + 16667 * i
        depth = render_depth(pose)
        mm = np.where(np.isfinite(depth), np.round(depth * 1000), 0).astype(np.uint16)
        z_world = (rays * depth[..., None]) @ pose[:3, :3].T[:, 2] + pose[2, 3]
        conf = np.where(z_world < 0.02, 0, 2).astype(np.uint8)  # the floor: low confidence
        shade = (np.clip(mm / 5000.0, 0, 1) * 200).astype(np.uint8)
        cv2.imwrite(str(kf / "images" / f"{stamp}.jpg"), np.dstack([shade] * 3))
        cv2.imwrite(str(kf / "depth" / f"{stamp}.png"), mm)
        cv2.imwrite(str(kf / "confidence" / f"{stamp}.png"), conf)
        T = pose @ GL
        cam = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": SIZE[0],
               "height": SIZE[1], "timestamp": stamp, "blur_score": 200.0}
        cam.update({f"t_{r}{c}": float(T[r, c]) for r in range(3) for c in range(4)})
        (kf / "cameras" / f"{stamp}.json").write_text(json.dumps(cam))
    return root


def _planes(repo_root, capture, out, *flags) -> list[dict]:
    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", str(capture), "--out",
                           str(out), "--method", "geometry", *flags], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr + proc.stdout[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert report["capture_format"] == "polycam"
    return json.loads((out / "planes.json").read_text())["planes"]


def _has(planes, name) -> bool:
    normal, offset = np.array(PLANES[name][0], float), PLANES[name][1]
    return any(np.dot(p["normal"], normal) > np.cos(np.deg2rad(3)) and abs(p["offset"] - offset)
               < 0.03 for p in planes)


def test_min_depth_confidence_drops_the_low_confidence_floor(repo_root, tmp_path):
    capture = write_polycam_box_room(tmp_path / "box-polycam")
    kept = _planes(repo_root, capture, tmp_path / "all")
    dropped = _planes(repo_root, capture, tmp_path / "high", "--min-depth-confidence", "1")
    assert _has(kept, "floor") and not _has(dropped, "floor")
    for name in ("wall_x0", "wall_x4", "wall_y0", "wall_y3", "table_top"):
        assert _has(kept, name) == _has(dropped, name), name
