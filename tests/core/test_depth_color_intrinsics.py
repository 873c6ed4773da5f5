"""--color-intrinsics: a capture's colour camera intrinsics replaced, its depth camera's kept.

A 7-Scenes-layout capture whose one intrinsics file is the depth camera's (as 7-Scenes gives
585 for both of Kinect v1's cameras): depth is a tilted plane rendered with that K. With the
colour focal overridden, the sensor depth must still be unprojected with the depth K, and
brought into colour pixels it must match the plane rendered with the colour K.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.capture import scale_intrinsics
from core.config import ReconstructionConfig
from core.depth.sensor import (
    depth_intrinsics,
    load_color_for_depth,
    load_depth,
    load_depth_in_color,
)
from core.errors import CaptureError
from core.readers import read_capture
from core.readers.color_intrinsics import with_color_intrinsics

W, H = 160, 120
K_DEPTH = np.array([[146.25, 0, 80.0], [0, 146.25, 60.0], [0, 0, 1]])  # 585 at 640 wide
NORMAL, OFFSET = np.array([0.3, -0.2, 1.0]), 2.0  # camera-frame plane n . X = d


def plane_depth(K: np.ndarray) -> np.ndarray:
    """Z-depth of the plane at every pixel of a camera with intrinsics ``K``."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    return (OFFSET / (rays @ NORMAL)).astype(np.float32)


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("seven_scenes")
    np.savetxt(root / "camera-intrinsics.txt", K_DEPTH)
    rng = np.random.default_rng(0)
    for i in range(2):
        name = f"frame-{i:06d}"
        cv2.imwrite(str(root / f"{name}.color.png"), rng.integers(0, 255, (H, W, 3), np.uint8))
        cv2.imwrite(str(root / f"{name}.depth.png"), np.round(plane_depth(K_DEPTH) * 1000)
                    .astype(np.uint16))
        pose = np.eye(4)
        pose[0, 3] = 0.1 * i
        np.savetxt(root / f"{name}.pose.txt", pose)
    return root


def test_colour_override_keeps_the_depth_cameras_intrinsics(capture_dir):
    cap = with_color_intrinsics(read_capture(capture_dir), "33,34,79,61")
    f = cap.frames[0]
    assert np.allclose(f.K, [[33, 0, 79], [0, 34, 61], [0, 0, 1]])
    assert np.allclose(depth_intrinsics(f, (W, H)), K_DEPTH)
    assert np.allclose(depth_intrinsics(f, (W // 2, H // 2)),
                       scale_intrinsics(K_DEPTH, (W, H), (W // 2, H // 2)))
    assert cap.metadata["color_intrinsics"] == [33, 34, 79, 61]
    assert with_color_intrinsics(read_capture(capture_dir), "").frames[0].K is not None


def test_sensor_depth_is_reprojected_into_the_colour_camera(capture_dir):
    K_color = K_DEPTH.copy()
    K_color[0, 0] = K_color[1, 1] = 131.25  # 525 at 640 wide
    cap = with_color_intrinsics(read_capture(capture_dir), "131.25,131.25,80,60")
    got = load_depth_in_color(cap, cap.frames[0], (W, H))
    want = plane_depth(K_color)
    inside = got > 0
    # The wider colour view (shorter focal) sees past the depth image's border: empty there.
    assert 0.78 < inside.mean() < 0.83 and not inside[0].any() and inside[H // 2, W // 2]
    rel = np.abs(got[inside] - want[inside]) / want[inside]
    assert np.median(rel) < 0.005 and np.percentile(rel, 99) < 0.02
    # Without the override the two are one camera: the plain depth image.
    plain = read_capture(capture_dir)
    assert np.array_equal(load_depth_in_color(plain, plain.frames[0], (W, H)),
                          load_depth(plain, plain.frames[0], (W, H)))
    # The depth camera's own depth is unchanged by the override.
    assert np.array_equal(load_depth(cap, cap.frames[0], (W, H)),
                          load_depth(plain, plain.frames[0], (W, H)))


@pytest.mark.parametrize("bad", ["525,525,320", "a,b,c,d", "525,0,320,240", "525,,320,240"])
def test_bad_values_are_refused_by_the_config(bad):
    with pytest.raises(ValueError, match="--color-intrinsics"):
        ReconstructionConfig(color_intrinsics=bad)


def test_a_principal_point_outside_the_images_names_the_flag_and_frame(capture_dir):
    with pytest.raises(CaptureError, match=r"--color-intrinsics .*frame-000000.*outside"):
        with_color_intrinsics(read_capture(capture_dir), "100,100,640,240")


def test_cli_refuses_a_bad_value(tmp_path, capture_dir):
    base = [sys.executable, "-m", "core", "reconstruct", str(capture_dir), "--out",
            str(tmp_path / "out")]
    bad = subprocess.run(base + ["--color-intrinsics", "525,525"], capture_output=True,
                         text=True, check=False)
    assert bad.returncode == 2 and "--color-intrinsics must be four numbers" in bad.stderr
    online = subprocess.run(base + ["--color-intrinsics", "100,100,640,60", "--online"],
                            capture_output=True, text=True, check=False)
    assert online.returncode == 1 and "--color-intrinsics" in online.stdout
    assert "frame-000000" in online.stdout
    assert not (tmp_path / "out").exists()


def test_the_online_mode_reads_colour_with_the_override(capture_dir):
    """The online loader warps colour into the depth pixels with the overridden colour K: the
    colour it gives is the offline loader's for the same overridden frame, and differs from the
    colour without the override."""
    from core.online.pipeline import _load

    config = ReconstructionConfig(color_intrinsics="120,120,80,60")
    plain = read_capture(capture_dir)
    fixed = with_color_intrinsics(plain, config.color_intrinsics)
    color, depth, K, _ = _load(fixed, 1, config, 1)
    size = depth.shape[::-1]
    want = load_color_for_depth(fixed.frames[1], size)
    np.testing.assert_array_equal(color, want)
    np.testing.assert_allclose(K, depth_intrinsics(plain.frames[1], size))
    assert np.abs(color.astype(float) - _load(plain, 1, config, 1)[0]).mean() > 1.0
