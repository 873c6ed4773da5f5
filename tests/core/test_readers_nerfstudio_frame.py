"""nerfstudio's dataparser_transforms.json, planes moved into nerfstudio's frame, and
transforms.json files as tools write them (Windows separators, no extensions, upper case)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import CaptureError
from core.readers import read_capture
from core.readers.nerfstudio_frame import planes_in_frame, to_nerfstudio_matrix
from core.results.ply import read_ply, write_ply
from tests.core.reader_fixtures import GL, REPO, check_round_trip, image, poses

SIZE = (160, 120)
K = np.array([[150.5, 0, 80.25], [0, 140.25, 59.75], [0, 0, 1.0]])
N = 4
POSES = poses(N, seed=19, offset=(40.0, -12.0, 3.0))
T_DP = np.eye(4)
T_DP[:3, :3] = Rotation.from_euler("zyx", [30, -15, 80], degrees=True).as_matrix()
T_DP[:3, 3] = [-0.4, 1.25, -0.7]
S_DP = 0.137


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def write_capture(root: Path, applied=None) -> Path:
    frames = []
    for i, T in enumerate(POSES):
        # Windows separators; names with an upper-case extension, or none (then .png, .jpg).
        name = f"{i:04d}.JPG" if i % 2 else f"{i:04d}.png"
        image(root / "images" / name, SIZE, seed=i)
        given = f"images\\{name}" if i % 2 else f"images\\{i:04d}"
        frames.append({"file_path": given, "transform_matrix": (T @ GL).tolist()})
    meta = {"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
            "w": SIZE[0], "h": SIZE[1], "camera_model": "OPENCV", "frames": frames[::-1]}
    if applied is not None:
        meta["applied_transform"] = applied[:3].tolist()
    (root / "transforms.json").write_text(json.dumps(meta))
    (root / "dataparser_transforms.json").write_text(
        json.dumps({"transform": T_DP[:3].tolist(), "scale": S_DP}))
    return root


def _ns_point(x: np.ndarray, A=None) -> np.ndarray:
    """What nerfstudio's dataparser does to a point of the data (before ``applied_transform``)."""
    x_orig = x if A is None else (np.linalg.inv(A) @ np.append(x, 1))[:3]
    return S_DP * (T_DP @ np.append(x_orig, 1))[:3]


def test_windows_separators_and_missing_extensions(tmp_path):
    cap = read_capture(write_capture(tmp_path / "ns"))
    check_round_trip(cap, POSES, K)
    assert [f.name for f in cap.frames] == [f"images/{i:04d}" for i in range(N)]
    assert [f.color_path.suffix for f in cap.frames] == [".png", ".JPG"] * (N // 2)


@pytest.mark.parametrize("applied", [False, True])
def test_dataparser_transform_maps_the_capture_into_nerfstudio(tmp_path, applied):
    A = None
    if applied:  # ns-process-data's own axis swap for COLMAP data
        A = np.eye(4)
        A[:3, :3] = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
    cap = read_capture(write_capture(tmp_path / "ns", A))
    M = np.asarray(cap.metadata["nerfstudio"]["to_nerfstudio"])
    assert "nerfstudio_frame" in cap.metadata["warnings"][-1]
    for f in cap.frames:
        c = f.cam_to_world[:3, 3]
        assert np.allclose((M @ np.append(c, 1))[:3], _ns_point(c, A), atol=1e-9)


def test_planes_move_with_their_points(tmp_path):
    M = to_nerfstudio_matrix(write_capture(tmp_path / "ns") / "dataparser_transforms.json")
    rng = np.random.default_rng(1)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    d = -2.5
    on_plane = rng.normal(size=(5, 3))
    on_plane -= (on_plane @ n + d)[:, None] * n  # project onto n . x + d = 0
    plane = {"id": 0, "normal": n.tolist(), "offset": d, "centroid": on_plane.mean(0).tolist(),
             "area": 2.0}
    (moved,) = planes_in_frame([plane], M)
    n2, d2 = np.asarray(moved["normal"]), moved["offset"]
    pts = np.array([_ns_point(p) for p in on_plane])
    assert np.allclose(pts @ n2 + d2, 0, atol=1e-9) and np.isclose(np.linalg.norm(n2), 1)
    assert np.allclose(moved["centroid"], pts.mean(0)) and moved["area"] == pytest.approx(
        2.0 * S_DP**2)


def test_cli_writes_the_planes_in_nerfstudio_frame(tmp_path):
    root = write_capture(tmp_path / "ns")
    result = tmp_path / "result"
    result.mkdir()
    planes = [{"id": 0, "normal": [0, 0, 1.0], "offset": -1.0, "centroid": [1, 2, 1.0],
               "area": 3.0}]
    (result / "planes.json").write_text(json.dumps({"version": 1, "capture": str(root),
                                                    "planes": planes}))
    square = np.array([[0, 0, 1.0], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.float32)
    write_ply(result / "planar_mesh.ply", square, np.array([[0, 1, 2], [0, 2, 3]]),
              {"plane_id": np.zeros(4, np.int32)})
    out = tmp_path / "planes_ns.json"
    done = subprocess.run([sys.executable, "-m", "core.readers.nerfstudio_frame", str(result),
                           str(root / "dataparser_transforms.json"), "--out", str(out),
                           "--mesh", str(tmp_path / "mesh_ns.ply")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    data = json.loads(out.read_text())
    assert data["frame"] == "nerfstudio"
    assert np.allclose(data["planes"][0]["centroid"], _ns_point(np.array([1, 2, 1.0])))
    vertices, faces, attrs = read_ply(tmp_path / "mesh_ns.ply")
    assert np.allclose(vertices, [_ns_point(v) for v in square.astype(float)], atol=1e-5)
    n2, d2 = np.asarray(data["planes"][0]["normal"]), data["planes"][0]["offset"]
    assert np.allclose(vertices @ n2 + d2, 0, atol=1e-5)  # the mesh lies on its moved plane
    assert faces.shape == (2, 3) and "plane_id" in attrs
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"transform": T_DP[:3].tolist()}))
    done = subprocess.run([sys.executable, "-m", "core.readers.nerfstudio_frame", str(result),
                           str(bad), "--out", str(out)], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 1 and "bad.json: missing 'scale'" in done.stderr  # failure: 1


def test_malformed_dataparser_names_the_file(tmp_path):
    root = write_capture(tmp_path / "ns")
    path = root / "dataparser_transforms.json"
    path.write_text(json.dumps({"transform": (2 * T_DP[:3]).tolist(), "scale": 1.0}))
    with pytest.raises(CaptureError, match="dataparser_transforms.json: 'transform' is not a "
                                           "rotation"):
        read_capture(root)
    path.write_text(json.dumps({"transform": [[1, 0, 0]], "scale": 1.0}))
    with pytest.raises(CaptureError, match="dataparser_transforms.json 'transform': expected 12"):
        read_capture(root)


def test_a_transforms_json_written_on_windows(tmp_path):
    """The keys and values of a real nerfstudio transforms.json made on Windows (one frame of
    it, quoted in a public repository's docstring): OPENCV distortion, a Windows path."""
    T = [[0.2231971415763487, -0.9588444697581704, 0.1755001960292933, -0.5456329668801857],
         [0.8525012253216967, 0.2793146619321971, 0.4418427100843786, 0.5479332166190242],
         [-0.4726782169903253, 0.05099610224198986, 0.8797583195054035, 6.0685035316099265],
         [0.0, 0.0, 0.0, 1.0]]
    meta = {"fl_x": 386.77627031025804, "fl_y": 387.0815437667829, "cx": 319.556497088614,
            "cy": 244.210178136688, "w": 640, "h": 480, "camera_model": "OPENCV",
            "k1": -0.04320926712496241, "k2": 0.03283919508795189, "p1": -0.003930289929289693,
            "p2": 0.001183353703859939,
            "frames": [{"file_path": "images\\frame_00944.jpg", "transform_matrix": T}]}
    root = tmp_path / "processed-data"
    image(root / "images" / "frame_00944.jpg", (640, 480))
    root.mkdir(exist_ok=True)
    (root / "transforms.json").write_text(json.dumps(meta, indent=4))
    cap = read_capture(root)
    f = cap.frames[0]
    assert f.name == "images/frame_00944" and "undistorted" in cap.metadata
    assert np.array_equal(f.K, [[386.77627031025804, 0, 319.556497088614 - 0.5],
                                [0, 387.0815437667829, 244.210178136688 - 0.5], [0, 0, 1]])
    assert np.abs(f.cam_to_world - np.asarray(T) @ GL).max() < 1e-6
