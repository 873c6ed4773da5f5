"""Record3D ``.r3d`` files (the app's shared zip), read from the zip."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.readers import read_capture, record3d
from tests.core.reader_fixtures import GL, check_round_trip, dump, poses

SIZE = (192, 256)  # portrait, as the app records
DEPTH_SIZE = (96, 128)
K = np.array([[220.5, 0, 95.75], [0, 220.5, 127.25], [0, 0, 1.0]])
N = 3
POSES = poses(N, seed=13)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _stored(data: bytes) -> bytes:
    """What the fake decoder below gives back: the tests store the payload uncompressed."""
    return data


def write_r3d(path: Path, compress=_stored, n_poses=N) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pose_list = []
    for T in POSES[:n_poses]:
        T_gl = T @ GL  # ARKit camera axes
        pose_list.append([*Rotation.from_matrix(T_gl[:3, :3]).as_quat(), *T_gl[:3, 3]])
    meta = {"K": K.flatten(order="F").tolist(), "w": SIZE[0], "h": SIZE[1], "dw": DEPTH_SIZE[0],
            "dh": DEPTH_SIZE[1], "fps": 60, "cameraType": 1, "initPose": [0, 0, 0, 1, 0, 0, 0],
            "poses": pose_list}
    rng = np.random.default_rng(0)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("metadata", json.dumps(meta))
        z.writestr("icon", b"\x89PNG fake icon")
        for i in range(N):
            ok, jpg = cv2.imencode(".jpg", rng.integers(0, 255, (SIZE[1], SIZE[0], 3), np.uint8))
            z.writestr(f"rgbd/{i}.jpg", jpg.tobytes())
            z.writestr(f"rgbd/{i}.depth", compress(
                np.full(DEPTH_SIZE[::-1], 1.25, "<f4").tobytes()))
            conf = np.full(DEPTH_SIZE[::-1], 2, np.uint8)
            conf[:10] = 1
            z.writestr(f"rgbd/{i}.conf", compress(conf.tobytes()))
    return path


def test_r3d_round_trip_colour_only_without_a_decoder(tmp_path, monkeypatch):
    monkeypatch.setattr(record3d, "_lzfse_decompress", lambda: None)
    path = write_r3d(tmp_path / "Room.r3d")
    cap = read_capture(path)
    assert cap.format == "record3d" and cap.root == path
    check_round_trip(cap, POSES, K)
    assert not cap.has_depth and "pip install pyliblzfse" in cap.metadata["warnings"][0]


def test_r3d_depth_and_confidence_with_a_decoder(tmp_path, monkeypatch):
    monkeypatch.setattr(record3d, "_lzfse_decompress", lambda: _stored)
    cap = read_capture(write_r3d(tmp_path / "Room.r3d"))
    f = cap.frames[1]
    assert cap.has_depth and f.depth_size == DEPTH_SIZE and f.confidence_path is not None
    assert load_depth(cap, f)[20, 20] == pytest.approx(1.25)
    high = load_depth(cap, f, min_confidence=2)
    assert (high[:10] == 0).all() and (high[10:] > 0).all()


def test_r3d_with_the_real_lzfse_package(tmp_path):
    liblzfse = pytest.importorskip("liblzfse")
    cap = read_capture(write_r3d(tmp_path / "Room.r3d", compress=liblzfse.compress))
    assert load_depth(cap, cap.frames[0])[5, 5] == pytest.approx(1.25)


def test_r3d_is_what_blender_imports(tmp_path):
    try:  # the worker decodes depth when the package is there, and the test must match it
        import liblzfse

        compress = liblzfse.compress
    except ImportError:
        compress = _stored
    path = write_r3d(tmp_path / "Room.r3d", compress=compress)
    data = dump(path)
    assert data["format"] == "record3d" and len(data["frames"]) == N


def test_r3d_malformed_files_name_the_file(tmp_path):
    bad = tmp_path / "broken.r3d"
    bad.write_bytes(b"not a zip")
    with pytest.raises(CaptureError, match="broken.r3d: cannot open the .r3d file as a zip"):
        read_capture(bad)
    empty = tmp_path / "empty.r3d"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("rgbd/0.jpg", b"")
    with pytest.raises(CaptureError, match="empty.r3d: not a Record3D export"):
        read_capture(empty)
    short = write_r3d(tmp_path / "short.r3d", n_poses=2)
    with pytest.raises(CaptureError, match=r"short.r3d: .*metadata: 2 poses but image 2.jpg"):
        read_capture(short)
