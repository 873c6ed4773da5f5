"""COLMAP's SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE cameras, and fisheye undistortion with a K
that keeps the field of view."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import CaptureError
from core.imageio import load_color
from core.readers import read_capture
from core.readers.undistort import fisheye_pinhole_K

SIZE = (320, 240)
F, CX, CY = 150.0, 160.0, 120.0  # COLMAP's pixel convention (centre of top-left pixel: 0.5)
K_CV = np.array([[F, 0, CX - 0.5], [0, F, CY - 0.5], [0, 0, 1.0]])


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _blob(path: Path, centre) -> None:
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    g = np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * 2.0**2))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.dstack([(g * 255).round().astype(np.uint8)] * 3))


def _centre(image, near, radius=8):
    gray = image.mean(axis=2)
    u0, v0 = np.round(near).astype(int)
    win = gray[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    vv, uu = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    return np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()


def _write_model(root: Path, model: str, params: list[float]) -> None:
    """A COLMAP text model as COLMAP writes it: one camera, one image at the origin."""
    sparse = root / "sparse" / "0"
    sparse.mkdir(parents=True)
    (sparse / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 {model} {SIZE[0]} {SIZE[1]} {' '.join(repr(p) for p in params)}\n")
    (sparse / "images.txt").write_text(
        "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n"
        "1 1 0 0 0 0 0 0 1 a.png\n\n")
    (sparse / "points3D.txt").write_text("")


@pytest.mark.parametrize("model, params, D", [
    ("SIMPLE_RADIAL_FISHEYE", [F, CX, CY, 0.08], [0.08, 0, 0, 0]),
    ("RADIAL_FISHEYE", [F, CX, CY, 0.08, -0.02], [0.08, -0.02, 0, 0]),
])
def test_colmap_fisheye_models_are_undistorted(tmp_path, model, params, D):
    """A dot where the fisheye sees a point lands where the new pinhole K projects it."""
    D = np.array(D, float).reshape(4, 1)
    X = np.array([[[0.9, 0.55, 1.0]]])  # far off-axis: 46 degrees
    seen = cv2.fisheye.projectPoints(X, np.zeros(3), np.zeros(3), K_CV, D)[0].reshape(2)
    root = tmp_path / "ws"
    _write_model(root, model, params)
    _blob(root / "images" / "a.png", seen)
    cap = read_capture(root)
    f = cap.frames[0]
    assert model in cap.metadata["undistorted"]["distortion"][0]
    pinhole = (f.K @ X[0, 0])[:2] / X[0, 0, 2]
    assert np.linalg.norm(pinhole - seen) > 5  # the test means something
    assert 0 < pinhole[0] < SIZE[0] and 0 < pinhole[1] < SIZE[1]
    assert np.linalg.norm(_centre(load_color(f), pinhole) - pinhole) < 0.3
    # The field of view is kept: the fisheye's edge rays meet the pinhole image's edges.
    for u, v in ((-0.5, CY - 0.5), (SIZE[0] - 0.5, CY - 0.5), (CX - 0.5, -0.5),
                 (CX - 0.5, SIZE[1] - 0.5)):
        ray = cv2.fisheye.undistortPoints(np.array([[[u, v]]]), K_CV, D).reshape(2)
        edge = (f.K @ np.append(ray, 1.0))[:2]
        assert np.allclose(edge[0] if u in (-0.5, SIZE[0] - 0.5) else edge[1],
                           u if u in (-0.5, SIZE[0] - 0.5) else v, atol=1e-3)
    assert f.K[0, 0] < F  # wider than the fisheye's own K, which would crop


def test_fisheye_pinhole_K_keeps_the_field_of_view_of_a_known_lens():
    """No distortion terms: the equidistant image edge at theta = r / f maps to tan(theta)."""
    K = fisheye_pinhole_K(K_CV, [0, 0, 0, 0], SIZE)
    half_w = SIZE[0] / 2  # from the principal point (159.5) to the edge at -0.5
    assert K[0, 0] == pytest.approx(half_w / np.tan(half_w / F), rel=1e-6)
    assert K[0, 2] == pytest.approx(CX - 0.5) and K[1, 2] == pytest.approx(CY - 0.5)


def test_fisheye_of_180_degrees_is_refused_clearly(tmp_path):
    root = tmp_path / "wide"
    _write_model(root, "SIMPLE_RADIAL_FISHEYE", [80.0, CX, CY, 0.0])  # 160 px from centre: 115 deg
    _blob(root / "images" / "a.png", (100, 100))
    with pytest.raises(CaptureError, match="180 degrees or more"):
        read_capture(root)


def test_colmap_fisheye_parameter_count_is_checked(tmp_path):
    root = tmp_path / "bad"
    _write_model(root, "RADIAL_FISHEYE", [F, CX, CY, 0.1])
    _blob(root / "images" / "a.png", (100, 100))
    with pytest.raises(CaptureError, match="cameras.txt, line 3: RADIAL_FISHEYE takes 5"):
        read_capture(root)
