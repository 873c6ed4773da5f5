"""Every capture format: one known set of cameras written by the test, read back.

Each writer below writes the cameras in the format's own conventions (OpenGL axes, quaternions,
pixel-corner principal points), straight from the format's definition, so a reader that converts
wrongly fails: poses must come back within 1e-6, K exactly, and a point in front of the source
camera must land in front (z > 0) and on the pixel the source convention puts it.
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.imageio import load_color
from core.readers import read_capture

SIZE = (320, 240)
# fx != fy, off-centre principal point; all exactly representable so "exact" means equal.
K = np.array([[300.5, 0.0, 170.25], [0.0, 280.25, 118.75], [0.0, 0.0, 1.0]])  # OpenCV pixels
DEPTH_SIZE = (160, 120)
GL = np.diag([1.0, -1.0, -1.0, 1.0])
N = 5


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _poses(n: int = N, seed: int = 0) -> np.ndarray:
    """Random rigid camera-to-world poses in OpenCV camera axes."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    T = np.repeat(np.eye(4)[None], n, axis=0)
    T[:, :3, :3] = R
    T[:, :3, 3] = rng.uniform(-2, 2, size=(n, 3))
    return T


POSES = _poses()
# A point in front of each camera (OpenCV camera coordinates), in world coordinates.
P_CAM = np.array([0.3, -0.2, 2.5])
POINTS = np.array([(T @ np.append(P_CAM, 1))[:3] for T in POSES])
PIXEL = (K @ P_CAM)[:2] / P_CAM[2]  # where OpenCV says it projects


def _image(path: Path, size=SIZE, seed=0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    cv2.imwrite(str(path), rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))


def _depth_mm(size=DEPTH_SIZE, value_m=2.0) -> np.ndarray:
    d = np.full((size[1], size[0]), int(value_m * 1000), np.uint16)
    d[0, 0] = 0
    return d


def _project(cap, i, X):
    f = cap.frames[i]
    Xc = np.linalg.inv(f.cam_to_world) @ np.append(X, 1)
    return Xc[:3], (f.K @ Xc[:3])[:2] / Xc[2]


def _check_round_trip(cap, fmt, source_pixel):
    assert cap.format == fmt and len(cap.frames) == N
    for i, f in enumerate(cap.frames):
        assert np.abs(f.cam_to_world - POSES[i]).max() < 1e-6, f"pose {i}"
        assert np.array_equal(f.K, K), f"K {i}: {f.K}"
        assert f.color_size == SIZE
        xc, uv = _project(cap, i, POINTS[i])
        assert xc[2] > 0, "the point in front of the source camera must be in front"
        assert np.allclose(uv, source_pixel(i), atol=1e-6), (uv, source_pixel(i))


# --------------------------------------------------------------------------- ScanNet

def write_scannet(root: Path, poses=POSES, bad=(), depth=True) -> Path:
    for d in ("color", "pose", "intrinsic", "depth"):
        (root / d).mkdir(parents=True, exist_ok=True)
    K4 = np.eye(4)
    K4[:3, :3] = K
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", K4)
    Kd = K4.copy()
    Kd[:2] *= 0.5
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", Kd)
    for i, T in enumerate(poses):
        _image(root / "color" / f"{i}.jpg", seed=i)
        np.savetxt(root / "pose" / f"{i}.txt", np.full((4, 4), -np.inf) if i in bad else T)
        if depth:
            cv2.imwrite(str(root / "depth" / f"{i}.png"), _depth_mm())
    return root


def test_scannet_round_trip(tmp_path):
    cap = read_capture(write_scannet(tmp_path / "scene0000_00"))
    _check_round_trip(cap, "scannet", lambda i: PIXEL)
    f = cap.frames[0]
    assert f.depth_size == DEPTH_SIZE and np.array_equal(f.depth_K[:2], K[:2] * 0.5)
    depth = load_depth(cap, f)
    assert depth.shape == (120, 160) and depth[0, 0] == 0 and np.isclose(depth[5, 5], 2.0)
    assert cap.metadata["metric"] is True and cap.metadata["skipped_frames"] == []


def test_scannet_skips_lost_tracking(tmp_path):
    cap = read_capture(write_scannet(tmp_path / "s", bad=(1, 3)))
    assert [f.name for f in cap.frames] == ["0", "2", "4"]
    assert cap.metadata["skipped_frames"] == ["1", "3"]
    assert "skipped 2 of 5" in cap.metadata["warnings"][0]


def test_scannet_all_poses_bad_is_an_error(tmp_path):
    with pytest.raises(CaptureError, match="every one of the 5 poses is invalid"):
        read_capture(write_scannet(tmp_path / "s", bad=range(N)))


def test_scannet_missing_and_mixed_files_name_the_file(tmp_path):
    root = write_scannet(tmp_path / "s")
    (root / "depth" / "3.png").unlink()
    with pytest.raises(CaptureError, match=r"depth[/\\]3\.png"):
        read_capture(root)
    root = write_scannet(tmp_path / "t")
    _image(root / "color" / "2.jpg", size=(640, 480))
    with pytest.raises(CaptureError, match=r"color[/\\]2\.jpg.*640x480"):
        read_capture(root)
    root = write_scannet(tmp_path / "u")
    (root / "pose" / "1.txt").write_text("1 2 3\n")
    with pytest.raises(CaptureError, match=r"pose[/\\]1\.txt"):
        read_capture(root)


def test_scannet_colour_only(tmp_path):
    cap = read_capture(write_scannet(tmp_path / "s", depth=False))
    assert not cap.has_depth and len(cap.frames) == N


# --------------------------------------------------------------------------- nerfstudio

def _ns_pixel(i):
    """nerfstudio's own projection: OpenGL camera, pixel centres at +0.5, cx/cy in that frame."""
    T_gl = POSES[i] @ GL
    x, y, z = (np.linalg.inv(T_gl) @ np.append(POINTS[i], 1))[:3]
    assert z < 0  # in front of an OpenGL camera
    u = K[0, 0] * x / -z + (K[0, 2] + 0.5)
    v = K[1, 1] * -y / -z + (K[1, 2] + 0.5)
    return np.array([u, v]) - 0.5  # continuous corner coordinates -> OpenCV pixel centres


def _ns_intrinsics():
    return {"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
            "w": SIZE[0], "h": SIZE[1]}


def write_transforms(root: Path, per_frame=False, depth=False, extra=None, frame_extra=None,
                     image_dir="images/sub") -> Path:
    meta = {} if per_frame else _ns_intrinsics()
    meta.update(extra or {})
    frames = []
    for i, T in enumerate(POSES):
        name = f"{image_dir}/frame_{i:05d}.png"
        _image(root / name, seed=i)
        f = {"file_path": name, "transform_matrix": (T @ GL).tolist()}
        if per_frame:
            f.update(_ns_intrinsics())
        if depth:
            f["depth_file_path"] = f"depths/frame_{i:05d}.png"
            (root / "depths").mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(root / f["depth_file_path"]), _depth_mm(SIZE))
        f.update(frame_extra or {})
        frames.append(f)
    meta["frames"] = frames[::-1]  # files out of order: the reader sorts by name
    root.mkdir(parents=True, exist_ok=True)
    (root / "transforms.json").write_text(json.dumps(meta))
    return root


@pytest.mark.parametrize("per_frame", [False, True])
def test_nerfstudio_round_trip(tmp_path, per_frame):
    cap = read_capture(write_transforms(tmp_path / "ns", per_frame=per_frame))
    _check_round_trip(cap, "nerfstudio", _ns_pixel)
    assert cap.frames[0].name == "images/sub/frame_00000"
    assert cap.frames[0].color_path.parent.name == "sub"  # nested image paths
    assert cap.metadata["metric"] is None and not cap.has_depth


def test_nerfstudio_json_file_and_depth(tmp_path):
    root = write_transforms(tmp_path / "ns", depth=True, extra={"depth_unit_scale_factor": 0.0005})
    cap = read_capture(root / "transforms.json")
    assert cap.format == "nerfstudio" and cap.has_depth and cap.depth_scale == 0.0005
    assert np.isclose(load_depth(cap, cap.frames[0])[3, 3], 1.0)  # 2000 units * 0.5 mm
    assert np.array_equal(cap.frames[0].depth_K, K) and cap.metadata["metric"] is True


def test_nerfstudio_camera_angle_and_image_size(tmp_path):
    root = tmp_path / "synthetic"
    root.mkdir()
    angle_x, angle_y = 0.9, 0.7
    frames = []
    for i, T in enumerate(POSES):
        _image(root / "train" / f"r_{i}.png", seed=i)
        frames.append({"file_path": f"./train/r_{i}", "transform_matrix": (T @ GL).tolist()})
    (root / "transforms.json").write_text(json.dumps(
        {"camera_angle_x": angle_x, "camera_angle_y": angle_y, "frames": frames}))
    cap = read_capture(root)
    Kr = cap.frames[0].K
    assert np.isclose(Kr[0, 0], 160 / np.tan(0.45)) and np.isclose(Kr[1, 1], 120 / np.tan(0.35))
    assert np.allclose(Kr[:2, 2], [159.5, 119.5])  # the image centre in OpenCV pixel centres
    assert cap.frames[0].color_size == SIZE


def test_nerfstudio_instant_ngp_scale_recorded_not_applied(tmp_path):
    root = write_transforms(tmp_path / "ngp", extra={"aabb_scale": 16, "scale": 0.33,
                                                     "offset": [0.5, 0.5, 0.5]})
    cap = read_capture(root)
    assert cap.metadata["instant_ngp"] == {"aabb_scale": 16, "scale": 0.33, "offset": [0.5] * 3}
    assert "not applied" in cap.metadata["warnings"][0]
    assert np.abs(cap.frames[1].cam_to_world - POSES[1]).max() < 1e-6


def _blob_image(path: Path, centre, size=SIZE):
    u, v = np.meshgrid(np.arange(size[0]), np.arange(size[1]))
    g = np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * 2.0**2))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.dstack([(g * 255).round().astype(np.uint8)] * 3))


def _blob_centre(image, near, radius=8):
    gray = image.mean(axis=2)
    u0, v0 = np.round(near).astype(int)
    win = gray[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    vv, uu = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    return np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()


@pytest.mark.parametrize("model", ["OPENCV", "OPENCV_FISHEYE"])
def test_nerfstudio_distortion_is_undistorted(tmp_path, model):
    """A dot drawn where the distorted lens sees a point lands where the pinhole K projects it."""
    X = np.array([[0.45, 0.3, 1.0]])  # well off-axis, where distortion moves pixels most
    if model == "OPENCV":
        coeffs = {"k1": -0.25, "k2": 0.06, "p1": 0.002, "p2": -0.001, "k3": 0.0}
        D = np.array([coeffs[k] for k in ("k1", "k2", "p1", "p2", "k3")])
        seen, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, D)
    else:
        coeffs = {"k1": 0.05, "k2": -0.01, "k3": 0.002, "k4": -0.001}
        D = np.array([coeffs[k] for k in ("k1", "k2", "k3", "k4")])
        seen, _ = cv2.fisheye.projectPoints(X[None], np.zeros(3), np.zeros(3), K, D)
    seen = seen.reshape(2)
    pinhole = (K @ X[0])[:2] / X[0, 2]
    assert np.linalg.norm(seen - pinhole) > 5  # the test means something
    root = tmp_path / "ns"
    _blob_image(root / "images" / "a.png", seen)
    cv2.imwrite(str(root / "d.png"), _depth_mm(DEPTH_SIZE))
    meta = {**_ns_intrinsics(), **coeffs, "camera_model": model,
            "frames": [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist(),
                        "depth_file_path": "d.png"}]}
    (root / "transforms.json").write_text(json.dumps(meta))
    cap = read_capture(root)
    f = cap.frames[0]
    if model == "OPENCV_FISHEYE":  # a wider K that keeps the fisheye's field of view
        assert f.K[0, 0] < K[0, 0] and f.K[1, 1] < K[1, 1]
        pinhole = (f.K @ X[0])[:2] / X[0, 2]
    else:
        assert np.array_equal(f.K, K)
    assert f.color_path != root / "images" / "a.png"
    assert str(tmp_path / "cache") in str(f.color_path) and "undistorted" in cap.metadata
    assert np.linalg.norm(_blob_centre(load_color(f), pinhole) - pinhole) < 0.3
    # Depth is remapped the same way, nearest-neighbour, at its own resolution.
    assert str(tmp_path / "cache") in str(f.depth_path) and f.depth_size == DEPTH_SIZE
    depth = load_depth(cap, f)
    assert np.isclose(depth[60, 80], 2.0) and set(np.unique(depth)) <= {0.0, 2.0}
    again = read_capture(root)  # the cached file is reused
    assert again.frames[0].color_path == f.color_path


@pytest.mark.parametrize("extra, match", [
    ({"k4": 0.01}, "'k4'"),
    ({"camera_model": "OPENCV_FISHEYE", "k1": 0.1, "p1": 0.01}, "'p1'"),
    ({"camera_model": "EQUIRECTANGULAR"}, "EQUIRECTANGULAR"),
])
def test_nerfstudio_refuses_unsupported_distortion(tmp_path, extra, match):
    root = write_transforms(tmp_path / "ns", extra=extra)
    with pytest.raises(CaptureError, match=match):
        read_capture(root)


def test_nerfstudio_bad_files_name_the_file(tmp_path):
    root = write_transforms(tmp_path / "a")
    (root / "images" / "sub" / "frame_00002.png").unlink()
    with pytest.raises(CaptureError, match="frame_00002.png"):
        read_capture(root)
    root = write_transforms(tmp_path / "b")
    (root / "transforms.json").write_text('{"frames": [')
    with pytest.raises(CaptureError, match="transforms.json: malformed JSON"):
        read_capture(root)
    root = write_transforms(tmp_path / "c")
    _image(root / "images" / "sub" / "frame_00003.png", size=(400, 300))
    with pytest.raises(CaptureError, match="frame_00003.png: image is 400x300"):
        read_capture(root)
    root = write_transforms(tmp_path / "d", frame_extra={"transform_matrix": [[1, 0], [0, 1]]})
    with pytest.raises(CaptureError, match="transforms.json"):
        read_capture(root)


# --------------------------------------------------------------------------- COLMAP

def _colmap_pixel(i):
    """COLMAP's own projection: world-to-camera (R, t), pixel centres at +0.5."""
    R = POSES[i][:3, :3].T
    t = -R @ POSES[i][:3, 3]
    x = R @ POINTS[i] + t
    uv = np.array([K[0, 0] * x[0] / x[2] + K[0, 2] + 0.5, K[1, 1] * x[1] / x[2] + K[1, 2] + 0.5])
    return uv - 0.5


def _colmap_images():
    out = []
    for i, T in enumerate(POSES):
        R = T[:3, :3].T
        t = -R @ T[:3, 3]
        qx, qy, qz, qw = Rotation.from_matrix(R).as_quat()
        out.append((i + 1, (qw, qx, qy, qz), tuple(t), 1, f"img_{i:03d}.png"))
    return out[::-1]  # image ids in no particular order


MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4,
             "FOV": 7}


def write_colmap_model(model: Path, binary: bool, camera=None, points=True) -> Path:
    model.mkdir(parents=True, exist_ok=True)
    cam_model, params = camera or ("PINHOLE", [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5])
    images = _colmap_images()
    pts = np.random.default_rng(1).normal(size=(20, 3))
    if binary:
        with open(model / "cameras.bin", "wb") as f:
            f.write(struct.pack("<Q", 1))
            f.write(struct.pack("<iiQQ", 1, MODEL_IDS[cam_model], *SIZE))
            f.write(struct.pack("<" + "d" * len(params), *params))
        with open(model / "images.bin", "wb") as f:
            f.write(struct.pack("<Q", len(images)))
            for im_id, q, t, cam_id, name in images:
                f.write(struct.pack("<idddddddi", im_id, *q, *t, cam_id))
                f.write(name.encode() + b"\x00")
                f.write(struct.pack("<Q", 2))
                f.write(struct.pack("<ddqddq", 10.0, 20.0, 0, 30.0, 40.0, -1))
        if points:
            with open(model / "points3D.bin", "wb") as f:
                f.write(struct.pack("<Q", len(pts)))
                for k, p in enumerate(pts):
                    f.write(struct.pack("<QdddBBBd", k, *p, 1, 2, 3, 0.5))
                    f.write(struct.pack("<Q", 2) + struct.pack("<iiii", 1, 0, 2, 0))
    else:
        (model / "cameras.txt").write_text(
            "# Camera list\n" + f"1 {cam_model} {SIZE[0]} {SIZE[1]} "
            + " ".join(repr(float(p)) for p in params) + "\n")
        lines = ["# Image list with two lines of data per image:"]
        for k, (im_id, q, t, cam_id, name) in enumerate(images):
            lines.append(" ".join(str(v) for v in (im_id, *q, *t, cam_id, name)))
            lines.append("" if k % 2 else "10.0 20.0 -1 30.0 40.0 5")  # empty POINTS2D lines too
        (model / "images.txt").write_text("\n".join(lines) + "\n")
        if points:
            (model / "points3D.txt").write_text("# 3D point list\n" + "".join(
                f"{k} {p[0]!r} {p[1]!r} {p[2]!r} 1 2 3 0.5 1 0 2 0\n" for k, p in enumerate(pts)))
    return model


def write_colmap_images(folder: Path):
    for i in range(N):
        _image(folder / f"img_{i:03d}.png", seed=i)


def write_depth_map(path: Path, depth: np.ndarray):
    """COLMAP's array format, as COLMAP's scripts/python/read_write_dense.py writes it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = depth.shape
    with open(path, "wb") as f:
        f.write(f"{w}&{h}&1&".encode())
        f.write(np.asarray(depth, "<f4").T.reshape(-1, order="F").tobytes())


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip(tmp_path, binary):
    root = tmp_path / "project"
    write_colmap_model(root / "sparse" / "0", binary)
    write_colmap_images(root / "images")
    cap = read_capture(root)
    _check_round_trip(cap, "colmap", _colmap_pixel)
    assert [f.name for f in cap.frames] == [f"img_{i:03d}" for i in range(N)]
    assert cap.metadata["metric"] is False and not cap.has_depth
    assert cap.metadata["points3d"]["count"] == 20
    lo, hi = cap.metadata["points3d"]["bounds"]
    assert all(a < b for a, b in zip(lo, hi))


@pytest.mark.parametrize("camera", [
    ("SIMPLE_PINHOLE", [300.5, 170.75, 118.75]),
    ("SIMPLE_RADIAL", [300.5, 170.75, 118.75, 0.0]),
])
def test_colmap_single_focal_models(tmp_path, camera):
    root = tmp_path / "p"
    write_colmap_model(root / "sparse", binary=False, camera=camera)
    write_colmap_images(root / "images")
    f = read_capture(root).frames[0]
    assert np.array_equal(f.K, [[300.5, 0, 170.25], [0, 300.5, 118.25], [0, 0, 1]])
    assert f.color_path.parent == root / "images"  # zero distortion: nothing undistorted


@pytest.mark.parametrize("model, params, D", [
    ("SIMPLE_RADIAL", [300.5, 170.75, 119.25, -0.2], [-0.2, 0, 0, 0]),
    ("RADIAL", [300.5, 170.75, 119.25, -0.2, 0.03], [-0.2, 0.03, 0, 0]),
    ("OPENCV", [300.5, 280.25, 170.75, 119.25, -0.2, 0.03, 0.001, -0.002],
     [-0.2, 0.03, 0.001, -0.002]),
])
def test_colmap_distortion_is_undistorted(tmp_path, model, params, D):
    root = tmp_path / "p"
    write_colmap_model(root / "sparse" / "0", binary=True, camera=(model, params))
    fy = 280.25 if model == "OPENCV" else 300.5
    Kc = np.array([[300.5, 0, 170.25], [0, fy, 118.75], [0, 0, 1]])  # COLMAP's centres - 0.5
    X = np.array([[0.4, 0.3, 1.0]])
    seen = cv2.projectPoints(X, np.zeros(3), np.zeros(3), Kc, np.array(D, float))[0].reshape(2)
    pinhole = (Kc @ X[0])[:2]
    assert np.linalg.norm(seen - pinhole) > 5
    for i in range(N):
        _blob_image(root / "images" / f"img_{i:03d}.png", seen)
    cap = read_capture(root)
    f = cap.frames[0]
    assert np.array_equal(f.K, Kc) and model in cap.metadata["undistorted"]["distortion"][0]
    assert np.linalg.norm(_blob_centre(load_color(f), pinhole) - pinhole) < 0.3


def test_colmap_refuses_other_camera_models(tmp_path):
    root = tmp_path / "p"
    fov = ("FOV", [300, 300, 160, 120, 0.9])
    write_colmap_model(root / "sparse" / "0", binary=True, camera=fov)
    write_colmap_images(root / "images")
    with pytest.raises(CaptureError, match="FOV model"):
        read_capture(root)


def test_colmap_dense_workspace_with_depth(tmp_path):
    root = tmp_path / "project"
    write_colmap_model(root / "sparse" / "0", binary=True,
                       camera=("OPENCV", [300.5, 280.25, 170.75, 119.25, -0.2, 0.0, 0.0, 0.0]))
    dense = root / "dense" / "0"
    write_colmap_model(dense / "sparse", binary=True)  # undistorted: PINHOLE
    write_colmap_images(dense / "images")
    rng = np.random.default_rng(2)
    depths = {}
    for i in range(N):
        d = rng.uniform(0.5, 4.0, size=(DEPTH_SIZE[1], DEPTH_SIZE[0])).astype(np.float32)
        d[0, :5] = [0, -1, np.nan, np.inf, 1.5]  # COLMAP's invalid values
        depths[i] = d
        write_depth_map(dense / "stereo" / "depth_maps" / f"img_{i:03d}.png.geometric.bin", d)
    cap = read_capture(root)
    _check_round_trip(cap, "colmap", _colmap_pixel)
    assert cap.has_depth and cap.depth_scale == 1.0
    assert cap.metadata["depth_source"].endswith("geometric.bin")
    assert cap.frames[0].color_path.parent == dense / "images"  # COLMAP's undistorted images
    f = cap.frames[2]
    assert f.depth_size == DEPTH_SIZE
    depth = load_depth(cap, f)
    assert np.array_equal(depth[0, :5], [0, 0, 0, 0, 1.5])
    assert np.array_equal(depth[1:], depths[2][1:])
    # The model folder itself finds its images and depth too.
    assert read_capture(dense / "sparse").has_depth


def test_colmap_images_without_depth_maps_are_skipped(tmp_path):
    dense = tmp_path / "dense"
    write_colmap_model(dense / "sparse", binary=False)
    write_colmap_images(dense / "images")
    for i in (0, 1, 3):
        write_depth_map(dense / "stereo" / "depth_maps" / f"img_{i:03d}.png.geometric.bin",
                        np.ones((12, 16), np.float32))
    cap = read_capture(dense)
    assert [f.name for f in cap.frames] == ["img_000", "img_001", "img_003"]
    assert cap.metadata["skipped_frames"] == ["img_002", "img_004"]


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
def test_colmap_truncated_binary_names_the_file(tmp_path, name):
    root = tmp_path / "p"
    model = write_colmap_model(root / "sparse" / "0", binary=True)
    write_colmap_images(root / "images")
    data = (model / name).read_bytes()
    (model / name).write_bytes(data[: len(data) - 7])
    with pytest.raises(CaptureError, match=f"{name}: truncated"):
        read_capture(root)


def test_colmap_malformed_text_and_missing_images(tmp_path):
    root = tmp_path / "p"
    model = write_colmap_model(root / "sparse" / "0", binary=False)
    write_colmap_images(root / "images")
    (root / "images" / "img_003.png").unlink()
    with pytest.raises(CaptureError, match="img_003.png"):
        read_capture(root)
    write_colmap_images(root / "images")
    (model / "images.txt").write_text("1 0.5 0.5 x 0.5 0 0 0 1 a.png\n\n")
    with pytest.raises(CaptureError, match="images.txt, line 1: malformed"):
        read_capture(root)
    write_colmap_model(root / "sparse" / "0", binary=False)
    (model / "cameras.txt").write_text("1 PINHOLE 320 240 300 280\n")
    with pytest.raises(CaptureError, match="cameras.txt, line 1: PINHOLE takes 4"):
        read_capture(root)
    dense = tmp_path / "d"
    write_colmap_model(dense / "sparse", binary=True)
    write_colmap_images(dense / "images")
    for i in range(N):
        write_depth_map(dense / "stereo" / "depth_maps" / f"img_{i:03d}.png.geometric.bin",
                        np.ones((12, 16), np.float32))
    bad = dense / "stereo" / "depth_maps" / "img_001.png.geometric.bin"
    bad.write_bytes(bad.read_bytes()[:100])
    with pytest.raises(CaptureError, match="img_001.png.geometric.bin: truncated"):
        read_capture(dense)


# --------------------------------------------------------------------------- ARKit capture.json

def _gl_pixel(i):
    """An OpenGL / ARKit camera's projection with OpenCV-convention intrinsics."""
    x, y, z = (np.linalg.inv(POSES[i] @ GL) @ np.append(POINTS[i], 1))[:3]
    assert z < 0
    return np.array([K[0, 0] * x / -z + K[0, 2], K[1, 1] * -y / -z + K[1, 2]])


def write_capture_json(root: Path, depth=None) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    frames = []
    for i, T in enumerate(POSES):
        _image(root / f"frame_{i}.jpg", seed=i)
        frames.append({"pose4x4": (T @ GL).flatten(order="F").tolist(),
                       "intrinsics": [K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0.0],
                       "resolution": list(SIZE)})
        if depth == "png":
            cv2.imwrite(str(root / f"depth_{i}.png"), _depth_mm())
        elif depth == "bin":
            np.full((DEPTH_SIZE[1], DEPTH_SIZE[0]), 1.25, "<f4").tofile(root / f"depth_{i}.bin")
    (root / "capture.json").write_text(json.dumps({"frames": frames}))
    return root


def test_arkit_round_trip(tmp_path):
    cap = read_capture(write_capture_json(tmp_path / "scan"))
    _check_round_trip(cap, "arkit", _gl_pixel)
    assert cap.metadata["up"] == [0.0, 1.0, 0.0] and not cap.has_depth


@pytest.mark.parametrize("kind, value", [("png", 2.0), ("bin", 1.25)])
def test_arkit_depth(tmp_path, kind, value):
    cap = read_capture(write_capture_json(tmp_path / "scan", depth=kind) / "capture.json")
    f = cap.frames[1]
    assert cap.has_depth and f.depth_size == DEPTH_SIZE
    assert np.isclose(load_depth(cap, f)[5, 7], value)
    assert np.allclose(f.depth_K[0], [150.25, 0, 84.875])


def test_arkit_bad_files(tmp_path):
    root = write_capture_json(tmp_path / "scan")
    (root / "frame_2.jpg").unlink()
    with pytest.raises(CaptureError, match="frame_2.jpg"):
        read_capture(root)
    meta = json.loads((root / "capture.json").read_text())
    del meta["frames"][1]["resolution"]
    (root / "capture.json").write_text(json.dumps(meta))
    with pytest.raises(CaptureError, match=r"capture.json \(frame 1\): missing 'resolution'"):
        read_capture(root)


# --------------------------------------------------------------------------- Record3D

def write_record3d(root: Path, depth=None) -> Path:
    (root / "rgbd").mkdir(parents=True, exist_ok=True)
    poses = []
    for i, T in enumerate(POSES):
        _image(root / "rgbd" / f"{i}.jpg", seed=i)
        T_gl = T @ GL
        poses.append([*Rotation.from_matrix(T_gl[:3, :3]).as_quat(), *T_gl[:3, 3]])
        d = np.full((DEPTH_SIZE[1], DEPTH_SIZE[0]), 1.75, "<f4")
        if depth == "raw":  # what an LZFSE decoder would give back; see the fake decoder below
            (root / "rgbd" / f"{i}.depth").write_bytes(d.tobytes())
        elif depth == "png":
            cv2.imwrite(str(root / "rgbd" / f"{i}.png"), _depth_mm())
    meta = {"K": K.flatten(order="F").tolist(), "w": SIZE[0], "h": SIZE[1],
            "dw": DEPTH_SIZE[0], "dh": DEPTH_SIZE[1], "fps": 30, "poses": poses}
    (root / "metadata.json").write_text(json.dumps(meta))
    return root


def test_record3d_round_trip(tmp_path):
    cap = read_capture(write_record3d(tmp_path / "r3d"))
    _check_round_trip(cap, "record3d", _gl_pixel)
    assert cap.metadata["up"] == [0.0, 1.0, 0.0]


def test_record3d_png_depth(tmp_path):
    cap = read_capture(write_record3d(tmp_path / "r3d", depth="png") / "metadata.json")
    assert cap.has_depth and cap.frames[0].depth_size == DEPTH_SIZE
    assert np.isclose(load_depth(cap, cap.frames[0])[4, 4], 2.0)


def test_record3d_lzfse_depth(tmp_path, monkeypatch):
    import types

    from core.readers import record3d

    root = write_record3d(tmp_path / "r3d", depth="raw")
    monkeypatch.setattr(record3d, "_lzfse_decompress", lambda: None)
    cap = read_capture(root)
    assert not cap.has_depth and "pip install pyliblzfse" in cap.metadata["warnings"][0]
    fake = types.SimpleNamespace(decompress=lambda data: data)  # stored uncompressed above
    monkeypatch.setattr(record3d, "_lzfse_decompress", lambda: fake.decompress)
    cap = read_capture(root)
    assert cap.has_depth and np.isclose(load_depth(cap, cap.frames[3])[6, 6], 1.75)
    assert np.allclose(cap.frames[0].depth_K[0], [150.25, 0, 84.875])


def test_record3d_exr_depth(tmp_path):
    root = write_record3d(tmp_path / "r3d")
    script = ("import sys, numpy as np, cv2\n"
              "for p in sys.argv[1:]:\n"
              "    d = np.full((120, 160), 1.5, np.float32); d[0, 0] = np.nan\n"
              "    cv2.imwrite(p, d)\n")
    env = {**__import__("os").environ, "OPENCV_IO_ENABLE_OPENEXR": "1"}
    subprocess.run([sys.executable, "-c", script,
                    *[str(root / "rgbd" / f"{i}.exr") for i in range(N)]], check=True, env=env)
    cap = read_capture(root)
    depth = load_depth(cap, cap.frames[0])
    assert cap.has_depth and depth[0, 0] == 0 and np.isclose(depth[1, 1], 1.5)


def test_record3d_bad_metadata(tmp_path):
    root = write_record3d(tmp_path / "r3d")
    meta = json.loads((root / "metadata.json").read_text())
    meta["poses"] = meta["poses"][:3]
    (root / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(CaptureError, match="metadata.json: 3 poses but image 4.jpg"):
        read_capture(root)
    (root / "metadata.json").write_text("{not json")
    with pytest.raises(CaptureError, match="metadata.json: malformed JSON"):
        read_capture(root)


# --------------------------------------------------------------------------- detection

def test_nothing_matches_lists_every_format(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(CaptureError) as err:
        read_capture(tmp_path)
    for what in ("camera-intrinsics.txt", "color/", "transforms.json", "capture.json",
                 "metadata.json", "sparse/0/"):
        assert what in str(err.value)
    with pytest.raises(CaptureError, match="not a capture"):
        read_capture(tmp_path / "notes.txt")
