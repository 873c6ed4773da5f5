"""ARKitScenes raw sequences written in the data set's layout, read back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.readers import read_capture
from tests.core.reader_fixtures import check_round_trip, depth_png, dump, image, poses

SIZE = (256, 192)
K = np.array([[211.5, 0, 127.75], [0, 211.5, 95.25], [0, 0, 1.0]])
N = 4
POSES = poses(N, seed=11)
VIDEO = "41069025"
STAMPS = [6845.7061 + 0.1 * i for i in range(N)]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def write_arkitscenes(root: Path, traj_offset=0.0) -> Path:
    frames = root / VIDEO / f"{VIDEO}_frames"
    lines = []
    for i, (T, t) in enumerate(zip(POSES, STAMPS)):
        name = f"{VIDEO}_{t:.3f}"
        image(frames / "lowres_wide" / f"{name}.png", SIZE, seed=i)
        depth_png(frames / "lowres_depth" / f"{name}.png", SIZE, 1800)
        conf = np.full((SIZE[1], SIZE[0]), 2, np.uint8)
        conf[:, :50] = 0
        (frames / "confidence").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(frames / "confidence" / f"{name}.png"), conf)
        (frames / "lowres_wide_intrinsics").mkdir(parents=True, exist_ok=True)
        (frames / "lowres_wide_intrinsics" / f"{name}.pincam").write_text(
            f"{SIZE[0]} {SIZE[1]} {K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]}\n")
        w2c = np.linalg.inv(T)
        rv = Rotation.from_matrix(w2c[:3, :3]).as_rotvec()
        # The trajectory's own timestamps differ from the file names by under 5 ms.
        lines.append(f"{t + 0.0021 + traj_offset:.6f} " +
                     " ".join(f"{v:.12f}" for v in (*rv, *w2c[:3, 3])))
    (frames / "lowres_wide.traj").write_text("\n".join(reversed(lines)) + "\n")
    return root / VIDEO


def test_arkitscenes_round_trip_and_confidence(tmp_path):
    root = write_arkitscenes(tmp_path)
    cap = read_capture(root)
    assert cap.format == "arkitscenes" and cap.metadata["metric"] is True
    check_round_trip(cap, POSES, K)
    assert [f.name for f in cap.frames] == [f"{VIDEO}_{t:.3f}" for t in STAMPS]
    f = cap.frames[2]
    assert load_depth(cap, f)[5, 5] == pytest.approx(1.8)
    dropped = load_depth(cap, f, min_confidence=1)
    assert (dropped[:, :50] == 0).all() and dropped[5, 60] == pytest.approx(1.8)
    assert read_capture(root / f"{VIDEO}_frames").format == "arkitscenes"
    assert dump(root)["format"] == "arkitscenes"


def test_arkitscenes_malformed_files_name_the_file(tmp_path):
    root = write_arkitscenes(tmp_path, traj_offset=1.0)
    with pytest.raises(CaptureError, match="lowres_wide.traj: no pose within 0.005 s"):
        read_capture(root)
    root = write_arkitscenes(tmp_path)
    frames = root / f"{VIDEO}_frames"
    pincam = frames / "lowres_wide_intrinsics" / f"{VIDEO}_{STAMPS[1]:.3f}.pincam"
    pincam.write_text("256 192 211.5 211.5 127.75\n")
    with pytest.raises(CaptureError, match=r"\.pincam: expected 6 numbers"):
        read_capture(root)
    pincam.unlink()
    with pytest.raises(CaptureError, match=r"missing file: .*\.pincam"):
        read_capture(root)
    write_arkitscenes(tmp_path)
    with open(frames / "lowres_wide.traj", "a") as f:
        f.write("6900.1 0.1 0.2\n")
    with pytest.raises(CaptureError, match=r"lowres_wide.traj, line 5: expected 7 fields"):
        read_capture(root)
