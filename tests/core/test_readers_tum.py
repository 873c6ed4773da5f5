"""TUM RGB-D sequences written as the benchmark ships them, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.depth.sensor import load_depth
from core.errors import CaptureError
from core.readers import read_capture
from core.readers.timed import associate
from tests.core.reader_fixtures import check_round_trip, depth_png, dump, image, poses

SIZE = (640, 480)
N = 4
POSES = poses(N, seed=3)
T0 = 1305031102.1753  # groundtruth.txt has 4 decimals, rgb.txt 6
FR3_K = np.array([[535.4, 0, 320.1], [0, 539.2, 247.6], [0, 0, 1.0]])


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _gt_line(t: float, T: np.ndarray) -> str:
    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    return f"{t:.4f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], qx, qy, qz, qw))


def write_tum(root: Path, depth=True, gt_shift=0.0) -> Path:
    stamps = [T0 + 0.5 * i for i in range(N)]
    rgb = ["# color images", "# file: 'rgbd_dataset_freiburg3_test.bag'", "# timestamp filename"]
    dep = ["# depth maps", "# timestamp filename"]
    gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for i in reversed(range(N)):  # listed out of order: the reader sorts by time
        t = stamps[i]
        image(root / "rgb" / f"{t:.6f}.png", SIZE, seed=i)
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png")
        if depth:
            td = t + 0.012
            depth_png(root / "depth" / f"{td:.6f}.png", SIZE, 10000)  # 2 m at 5000 per metre
            dep.append(f"{td:.6f} depth/{td:.6f}.png")
        # Two trajectory samples around the image time with the same pose: interpolation is exact.
        gt += [_gt_line(t - 0.004 + gt_shift, POSES[i]), _gt_line(t + 0.006 + gt_shift, POSES[i])]
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    if depth:
        (root / "depth.txt").write_text("\n".join(dep) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


def test_tum_round_trip_and_depth_scale(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_long_office")
    cap = read_capture(root)
    assert cap.format == "tum" and cap.metadata["metric"] is True
    check_round_trip(cap, POSES, FR3_K)
    assert [f.name for f in cap.frames] == [f"{T0 + 0.5 * i:.6f}" for i in range(N)]
    assert cap.has_depth and "undistorted" not in cap.metadata
    depth = load_depth(cap, cap.frames[1])
    assert depth[0, 0] == 0 and depth[5, 5] == pytest.approx(2.0)
    assert dump(root)["format"] == "tum"  # what Blender's Import Posed Capture runs


def test_tum_interpolates_between_trajectory_samples(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_x")
    a, b = POSES[0], POSES[1]
    t = T0 + 0.25  # half-way between two samples: mean translation, rotation half-way
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines += [_gt_line(t - 0.04, a), _gt_line(t + 0.04, b)]
    (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    image(root / "rgb" / "extra.png", SIZE)
    depth_png(root / "depth" / "extra.png", SIZE, 5000)
    with open(root / "rgb.txt", "a") as f:
        f.write(f"{t:.6f} rgb/extra.png\n")
    with open(root / "depth.txt", "a") as f:
        f.write(f"{t + 0.001:.6f} depth/extra.png\n")
    cap = read_capture(root)
    mid = next(f for f in cap.frames if f.name == "extra")
    # 1e-5: a 1.3e9 s timestamp holds ~1e-7 s, a few millionths of the 0.08 s between samples.
    assert np.allclose(mid.cam_to_world[:3, 3], (a[:3, 3] + b[:3, 3]) / 2, atol=1e-5)
    rel = Rotation.from_matrix(a[:3, :3].T @ mid.cam_to_world[:3, :3]).magnitude()
    full = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()
    assert rel == pytest.approx(full / 2, abs=1e-5)


def test_tum_freiburg1_is_undistorted_with_its_calibration(tmp_path):
    cap = read_capture(write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz"))
    assert np.array_equal(cap.frames[0].K, np.array([[517.3, 0, 318.6], [0, 516.5, 255.3],
                                                     [0, 0, 1.0]]))
    assert "0.2624" in cap.metadata["undistorted"]["distortion"][0]
    assert "cache" in str(cap.frames[0].color_path) and "cache" in str(cap.frames[0].depth_path)


def test_tum_unknown_sensor_warns_and_uses_ros_default(tmp_path):
    cap = read_capture(write_tum(tmp_path / "my_sequence"))
    assert cap.frames[0].K[0, 0] == 525.0 and "ROS's default" in cap.metadata["warnings"][0]


def test_tum_colour_only_and_skipped_frames(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_y", depth=False)
    assert not read_capture(root).has_depth
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_z")
    image(root / "rgb" / "late.png", SIZE)
    with open(root / "rgb.txt", "a") as f:
        f.write(f"{T0 + 100:.6f} rgb/late.png\n")  # no depth, no pose that late
    cap = read_capture(root)
    assert len(cap.frames) == N and cap.metadata["skipped_frames"] == ["rgb/late.png"]


def test_tum_malformed_files_name_the_file(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_bad")
    gt = (root / "groundtruth.txt").read_text()
    (root / "groundtruth.txt").write_text(gt + "1305031199.0 1 2 3 0 0 0\n")
    with pytest.raises(CaptureError, match=r"groundtruth.txt, line \d+: expected 8 fields"):
        read_capture(root)
    write_tum(root, gt_shift=50.0)  # a trajectory of another time span
    with pytest.raises(CaptureError, match="groundtruth.txt: no pose within"):
        read_capture(root)
    write_tum(root)
    (root / "depth.txt").write_text(f"{T0 + 30:.6f} depth/x.png\n")
    with pytest.raises(CaptureError, match="depth.txt: no depth image within"):
        read_capture(root)
    write_tum(root)
    (root / "rgb" / f"{T0:.6f}.png").unlink()
    with pytest.raises(CaptureError, match=r"rgb.txt.*missing file"):
        read_capture(root)


def test_associate_pairs_closest_first_each_once():
    a = np.array([0.0, 1.0, 2.0])
    b = np.array([1.01, 0.015, 1.005, 5.0])
    assert associate(a, b, 0.02) == [(0, 1), (1, 2)]
