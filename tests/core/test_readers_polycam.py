"""Polycam raw-data exports written as the app writes them, read back; confidence drops depth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.config import ReconstructionConfig
from core.depth.keyframes import load_keyframe_depth
from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.readers import read_capture
from tests.core.reader_fixtures import GL, check_round_trip, dump, image, poses

SIZE = (256, 192)
DEPTH_SIZE = (128, 96)
K = np.array([[210.5, 0, 127.25], [0, 209.75, 95.5], [0, 0, 1.0]])
N = 4
POSES = poses(N, seed=7)
STAMPS = [262195552056 + 33333 * i for i in range(N)]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _camera_json(T: np.ndarray, stamp: int) -> dict:
    T_gl = T @ GL  # Polycam (ARKit) camera axes: x right, y up, z backward
    cam = {"blur_score": 165.6, "center_depth": 1.47, "angular_velocity": 3.4028234663852886e38,
           "cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1], "width": SIZE[0],
           "height": SIZE[1], "manual_keyframe": False, "neighbors": [], "timestamp": stamp}
    cam.update({f"t_{r}{c}": float(T_gl[r, c]) for r in range(3) for c in range(4)})
    return cam


def write_polycam(root: Path, confidence="8bit", corrected=False) -> Path:
    kf = root / "keyframes"
    images, cameras = ("corrected_images", "corrected_cameras") if corrected else \
        ("images", "cameras")
    for i, (T, stamp) in enumerate(zip(POSES, STAMPS)):
        image(kf / images / f"{stamp}.jpg", SIZE, seed=i)
        (kf / cameras).mkdir(parents=True, exist_ok=True)
        (kf / cameras / f"{stamp}.json").write_text(json.dumps(_camera_json(T, stamp)))
        (kf / "depth").mkdir(parents=True, exist_ok=True)
        d = np.full((DEPTH_SIZE[1], DEPTH_SIZE[0]), 1500, np.uint16)
        cv2.imwrite(str(kf / "depth" / f"{stamp}.png"), d)
        if confidence:
            high, mid = (255, 54) if confidence == "8bit" else (2, 1)
            c = np.full(d.shape, high, np.uint8)
            c[:, :32] = 0  # low confidence
            c[:, 32:64] = mid  # medium
            (kf / "confidence").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(kf / "confidence" / f"{stamp}.png"), c)
    (root / "mesh_info.json").write_text(json.dumps({"alignmentTransform": list(range(16))}))
    return root


def test_polycam_round_trip(tmp_path):
    root = write_polycam(tmp_path / "export")
    cap = read_capture(root)
    assert cap.format == "polycam" and cap.metadata["up"] == [0.0, 1.0, 0.0]
    check_round_trip(cap, POSES, K)
    f = cap.frames[0]
    assert f.depth_size == DEPTH_SIZE and np.allclose(f.depth_K[0], [105.25, 0, 63.375])
    assert load_depth(cap, f)[10, 10] == pytest.approx(1.5)
    assert read_capture(root / "keyframes").format == "polycam"  # the folder inside, too
    assert dump(root)["format"] == "polycam"


@pytest.mark.parametrize("encoding", ["8bit", "levels"])
def test_polycam_confidence_drops_depth(tmp_path, encoding):
    cap = read_capture(write_polycam(tmp_path / "export", confidence=encoding))
    f = cap.frames[1]
    all_depth = load_depth(cap, f)
    assert (all_depth[:, :64] > 0).mean() > 0.99  # 0 keeps all
    no_low = load_depth(cap, f, min_confidence=1)
    assert (no_low[:, :32] == 0).all() and (no_low[:, 32:] > 0).mean() > 0.99
    only_high = load_depth(cap, f, min_confidence=2, size=(64, 48))
    assert (only_high[:, :32] == 0).all() and (only_high[:, 32:] > 0).all()
    # Through the config, as fusion loads keyframe depth.
    config = ReconstructionConfig(min_depth_confidence=2)
    frames = load_keyframe_depth(cap, [0, 1], config)
    half = frames.depths.shape[2] // 2
    assert (frames.depths[:, :, :half] == 0).all() and (frames.depths[:, :, half:] > 0).all()


def test_polycam_prefers_corrected_cameras(tmp_path):
    cap = read_capture(write_polycam(tmp_path / "export", corrected=True))
    assert "corrected_images" in str(cap.frames[0].color_path)
    assert "corrected_cameras" in cap.metadata["warnings"][0]


def test_polycam_malformed_files_name_the_file(tmp_path):
    root = write_polycam(tmp_path / "export")
    cam = root / "keyframes" / "cameras" / f"{STAMPS[2]}.json"
    data = json.loads(cam.read_text())
    del data["t_13"]
    cam.write_text(json.dumps(data))
    with pytest.raises(CaptureError, match=rf"{STAMPS[2]}.json: missing 't_13'"):
        read_capture(root)
    data["t_13"], data["width"] = 0.0, 1024  # intrinsics of another resolution
    cam.write_text(json.dumps(data))
    with pytest.raises(CaptureError, match=rf"{STAMPS[2]}.jpg: image is 256x192"):
        read_capture(root)
    write_polycam(root)
    (root / "keyframes" / "images" / f"{STAMPS[1]}.jpg").unlink()
    with pytest.raises(CaptureError, match=rf"{STAMPS[1]}.json \(its image\): missing file"):
        read_capture(root)
