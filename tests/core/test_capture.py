"""Reading the 7-Scenes frame layout, and the errors bad captures give."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from core.capture import scale_intrinsics, validate_pose
from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.imageio import load_color
from core.keyframes import select_keyframes
from core.readers import read_capture


def _copy(src, tmp_path):
    dst = tmp_path / "capture"
    shutil.copytree(src, dst)
    return dst


def test_reads_box_room(box_room_capture):
    cap = read_capture(box_room_capture)
    assert cap.format == "7scenes" and len(cap.frames) == 24 and cap.has_depth
    f = cap.frames[0]
    assert f.color_size == (160, 120) and f.depth_size == (160, 120)
    depth = load_depth(cap, f)
    assert depth.dtype == np.float32 and 0.5 < depth.max() < 5.0
    assert load_color(f, (80, 60)).shape == (60, 80, 3)


def test_reads_redkitchen(redkitchen):
    cap = read_capture(redkitchen)
    assert len(cap.frames) == 334
    assert np.allclose(cap.frames[0].K[0, 0], 585.0)
    depth = load_depth(cap, cap.frames[0])
    assert depth.shape == (480, 640) and depth.max() < 10 and (depth == 0).any()


def test_missing_pose_names_the_frame(box_room_capture, tmp_path):
    cap = _copy(box_room_capture, tmp_path)
    (cap / "frame-000005.pose.txt").unlink()
    with pytest.raises(CaptureError, match="frame-000005"):
        read_capture(cap)


@pytest.mark.parametrize("bad, match", [
    ("nan 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "non-finite"),
    ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not a rigid"),
    ("1 0 0\n0 1 0\n0 0 1\n", "4x4"),
    ("garbage\n", "cannot read"),
])
def test_bad_pose_names_the_file(box_room_capture, tmp_path, bad, match):
    cap = _copy(box_room_capture, tmp_path)
    (cap / "frame-000003.pose.txt").write_text(bad)
    with pytest.raises(CaptureError, match=match) as err:
        read_capture(cap)
    assert "frame-000003.pose.txt" in str(err.value)


def test_corrupt_image_names_the_file(box_room_capture, tmp_path):
    cap = _copy(box_room_capture, tmp_path)
    (cap / "frame-000002.depth.png").write_bytes(b"not a png")
    capture = read_capture(cap)
    with pytest.raises(CaptureError, match="frame-000002.depth.png"):
        load_depth(capture, capture.frames[2])


def test_wrong_intrinsics_are_refused(box_room_capture, tmp_path):
    cap = _copy(box_room_capture, tmp_path)
    np.savetxt(cap / "camera-intrinsics.txt", np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]))
    with pytest.raises(CaptureError, match="principal point"):
        read_capture(cap)


def test_not_a_capture_lists_what_was_looked_for(tmp_path):
    with pytest.raises(CaptureError, match="Looked for.*camera-intrinsics.txt"):
        read_capture(tmp_path)
    with pytest.raises(CaptureError, match="not found"):
        read_capture(tmp_path / "nope")


def test_depth_size_differs_scales_intrinsics(box_room_capture, tmp_path):
    import cv2

    cap = _copy(box_room_capture, tmp_path)
    for p in cap.glob("*.depth.png"):
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(p), cv2.resize(d, (80, 60), interpolation=cv2.INTER_NEAREST))
    f = read_capture(cap).frames[0]
    assert f.depth_size == (80, 60)
    assert np.isclose(f.depth_K[0, 0], 60.0) and np.isclose(f.depth_K[0, 2], 39.5)


def test_scale_intrinsics_keeps_pixel_centres():
    K = np.array([[100.0, 0, 49.5], [0, 100, 29.5], [0, 0, 1]])
    K2 = scale_intrinsics(K, (100, 60), (200, 120))
    assert np.allclose(K2, [[200, 0, 99.5], [0, 200, 59.5], [0, 0, 1]])


def test_validate_pose_accepts_rigid():
    R = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [1, 2, 3]
    assert np.array_equal(validate_pose(T, "x"), T)


def test_keyframes_by_motion():
    poses = np.repeat(np.eye(4)[None], 30, axis=0)
    poses[:, 0, 3] = np.arange(30) * 0.04  # 4 cm per frame: a keyframe every 3rd frame
    assert select_keyframes(poses) == list(range(0, 30, 3))
    thinned = select_keyframes(poses, max_keyframes=4)
    assert len(thinned) == 4 and thinned[0] == 0 and thinned[-1] == 27
    rot = np.repeat(np.eye(4)[None], 3, axis=0)
    c, s = np.cos(np.deg2rad(11)), np.sin(np.deg2rad(11))
    rot[1, :3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    rot[2] = rot[1]
    assert select_keyframes(rot) == [0, 1]


def test_scaled_capture_scales_positions_and_depth(box_room_capture):
    cap = read_capture(box_room_capture)
    half = cap.scaled(0.5)
    assert np.allclose(half.poses()[:, :3, 3], 0.5 * cap.poses()[:, :3, 3])
    assert np.allclose(half.poses()[:, :3, :3], cap.poses()[:, :3, :3])
    assert np.allclose(load_depth(half, half.frames[0]), 0.5 * load_depth(cap, cap.frames[0]))
    with pytest.raises(CaptureError, match="positive"):
        cap.scaled(-1.0)


def test_inverse_intrinsics_matches_the_general_inverse():
    from core.capture import inverse_intrinsics

    K = np.array([[585.0, 0.4, 320.5], [0.0, 580.0, 241.0], [0.0, 0.0, 1.0]])
    Ks = np.stack([K, np.diag([2.0, 2.0, 1.0]) @ K])
    assert np.allclose(inverse_intrinsics(K), np.linalg.inv(K), rtol=0, atol=1e-12)
    assert np.allclose(inverse_intrinsics(Ks) @ Ks, np.eye(3), rtol=0, atol=1e-12)
