"""Metashape camera XML exports written as Metashape writes them, read back."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.errors import CaptureError
from core.imageio import load_color
from core.readers import read_capture
from tests.core.reader_fixtures import P_CAM, check_round_trip, dump, image, poses

SIZE = (320, 240)
F, CX, CY, B1 = 300.5, 10.25, -1.25, 0.5  # cx, cy: offsets from the image centre
K = np.array([[F + B1, 0, SIZE[0] / 2 + CX - 0.5], [0, F, SIZE[1] / 2 + CY - 0.5], [0, 0, 1.0]])
N = 4
LOCAL = poses(N, seed=17)  # camera-to-chunk
S_ROT = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
S_T, S_S = np.array([3.0e3, -1.5e3, 250.0]), 2.5


LOCAL_CS = ('LOCAL_CS["Local Coordinates (m)",LOCAL_DATUM["Local Datum",0],'
            'UNIT["metre",1,AUTHORITY["EPSG","9001"]]]')


def _world(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = S_ROT @ T[:3, :3]
    out[:3, 3] = S_S * S_ROT @ T[:3, 3] + S_T
    return out


WORLD = np.stack([_world(T) for T in LOCAL])


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _nums(a) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(a))


def write_xml(root: Path, coeffs: dict | None = None, component=True, sensor_type="frame",
              unaligned=True, images=True) -> Path:
    calib = "".join(f"<{k}>{v!r}</{k}>" for k, v in (coeffs or {}).items())
    cams = "".join(
        f'<camera id="{i}" sensor_id="0" component_id="0" label="IMG_{i:04d}">'
        f"<transform>{_nums(T)}</transform><reference x=\"1\" y=\"2\" z=\"3\" enabled=\"true\"/>"
        "</camera>" for i, T in enumerate(LOCAL))
    if unaligned:
        cams += '<camera id="9" sensor_id="0" component_id="0" label="IMG_0099"/>'
    transform = (f"<transform><rotation locked=\"true\">{_nums(S_ROT)}</rotation>"
                 f"<translation locked=\"true\">{_nums(S_T)}</translation>"
                 f"<scale locked=\"true\">{S_S!r}</scale></transform>")
    xml = f"""<?xml version="1.0" encoding="UTF-8"?>
<document version="1.5.0">
  <chunk label="Chunk 1" enabled="true">
    <sensors next_id="1">
      <sensor id="0" label="Canon EOS (24 mm)" type="{sensor_type}">
        <resolution width="{SIZE[0]}" height="{SIZE[1]}"/>
        <property name="pixel_width" value="0.0053"/>
        <property name="focal_length" value="24"/>
        <calibration type="{sensor_type}" class="initial">
          <resolution width="{SIZE[0]}" height="{SIZE[1]}"/><f>280</f>
        </calibration>
        <calibration type="{sensor_type}" class="adjusted">
          <resolution width="{SIZE[0]}" height="{SIZE[1]}"/>
          <f>{F!r}</f><cx>{CX!r}</cx><cy>{CY!r}</cy><b1>{B1!r}</b1>{calib}
        </calibration>
        <covariance/>
      </sensor>
    </sensors>
    <components next_id="1" active_id="0">
      <component id="0" label="Component 1">{transform if component else ""}
        <region><center>0 0 0</center><size>1 1 1</size><R>1 0 0 0 1 0 0 0 1</R></region>
      </component>
    </components>
    <cameras next_id="10" next_group_id="0">{cams}</cameras>
    <reference>{LOCAL_CS}</reference>
    <region><center>0 0 0</center><size>1 1 1</size><R>1 0 0 0 1 0 0 0 1</R></region>
    <settings><property name="accuracy_tiepoints" value="1"/></settings>
  </chunk>
</document>
"""
    root.mkdir(parents=True, exist_ok=True)
    if images:
        for i in range(N):  # upper-case extensions, as cameras write them; labels have none
            image(root / "images" / f"IMG_{i:04d}.JPG", SIZE, seed=i)
    path = root / "cameras.xml"
    path.write_text(xml)
    return path


def test_metashape_round_trip(tmp_path):
    path = write_xml(tmp_path / "project")
    cap = read_capture(path)
    assert cap.format == "metashape" and cap.metadata["metric"] is True
    check_round_trip(cap, WORLD, K)
    assert cap.metadata["skipped_frames"] == ["IMG_0099"]
    assert cap.frames[0].color_path.name == "IMG_0000.JPG"
    assert dump(path)["format"] == "metashape"


def test_metashape_without_transform_is_arbitrary_scale(tmp_path):
    cap = read_capture(write_xml(tmp_path / "p", component=False))
    check_round_trip(cap, LOCAL, K)
    assert cap.metadata["metric"] is False and "--scale" in cap.metadata["warnings"][-1]


def _metashape_project(Xc: np.ndarray, c: dict) -> np.ndarray:
    """A camera-space point to pixels, by the formulas of Metashape's manual (frame camera)."""
    c = {"k3": 0.0, "k4": 0.0, "b2": 0.0, **c}
    x, y = Xc[0] / Xc[2], Xc[1] / Xc[2]
    r2 = x * x + y * y
    radial = 1 + c["k1"] * r2 + c["k2"] * r2**2 + c["k3"] * r2**3 + c["k4"] * r2**4
    xd = x * radial + c["p1"] * (r2 + 2 * x * x) + 2 * c["p2"] * x * y
    yd = y * radial + c["p2"] * (r2 + 2 * y * y) + 2 * c["p1"] * x * y
    u = SIZE[0] * 0.5 + CX + xd * (F + B1) + yd * c["b2"]  # pixel corners: top-left centre 0.5
    v = SIZE[1] * 0.5 + CY + yd * F
    return np.array([u - 0.5, v - 0.5])  # to OpenCV pixel centres


@pytest.mark.parametrize("coeffs", [
    {"k1": -0.25, "k2": 0.03, "k3": 0.0, "p1": 0.012, "p2": -0.008},
    # The terms a real Metashape 2.0 drone calibration has (DJI M3M: b2, k4 and all), scaled up.
    {"b2": -0.9, "k1": -0.0919, "k2": -0.0763, "k3": 0.1163, "k4": -0.0761, "p1": -0.0031,
     "p2": 0.0012},
])
def test_metashape_distortion_with_its_own_model(tmp_path, coeffs):
    Xc = np.array([0.35, 0.25, 1.0])
    seen = _metashape_project(Xc, coeffs)
    pinhole = (K @ Xc)[:2] / Xc[2]
    assert np.linalg.norm(seen - pinhole) > 2
    # Taking P1, P2 in OpenCV's order (and no k4, no skew) puts the point elsewhere.
    D_unswapped = np.array([coeffs[k] for k in ("k1", "k2", "p1", "p2", "k3")])
    wrong = cv2.projectPoints(Xc[None], np.zeros(3), np.zeros(3), K, D_unswapped)[0].reshape(2)
    assert np.linalg.norm(wrong - seen) > 0.5
    root = tmp_path / "d"
    path = write_xml(root, coeffs, images=False)
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    g = np.exp(-((u - seen[0]) ** 2 + (v - seen[1]) ** 2) / 8.0)
    for i in range(N):
        (root / "images").mkdir(exist_ok=True)
        cv2.imwrite(str(root / "images" / f"IMG_{i:04d}.png"),
                    np.dstack([(g * 255).round().astype(np.uint8)] * 3))
    cap = read_capture(path)
    gray = load_color(cap.frames[0]).mean(axis=2)
    u0, v0 = np.round(pinhole).astype(int)
    win = gray[v0 - 8:v0 + 9, u0 - 8:u0 + 9]
    vv, uu = np.mgrid[v0 - 8:v0 + 9, u0 - 8:u0 + 9]
    centre = np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()
    assert np.linalg.norm(centre - pinhole) < 0.3
    assert "undistorted" in cap.metadata and np.array_equal(cap.frames[0].K, K)  # no skew left


def test_metashape_fisheye_sensor_is_read(tmp_path):
    cap = read_capture(write_xml(tmp_path / "f", {"k1": 0.02}, sensor_type="fisheye"))
    assert cap.frames[0].K[0, 0] < K[0, 0]  # the wider pinhole that keeps the field of view
    X = (WORLD[0] @ np.append(P_CAM, 1))[:3]
    Xc = np.linalg.inv(cap.frames[0].cam_to_world) @ np.append(X, 1)
    assert np.allclose(Xc[:3], P_CAM, atol=1e-6)


@pytest.mark.parametrize("coeffs, kind, match", [
    ({"p3": 0.01}, "frame", "<p3>"),
    ({"p1": 0.01}, "fisheye", "<p1> = 0.01 on a fisheye"),
    ({"b2": 0.3}, "fisheye", "<b2> = 0.3 on a fisheye"),
    ({}, "spherical", "spherical sensors are not supported"),
])
def test_metashape_refuses_what_opencv_cannot_undistort(tmp_path, coeffs, kind, match):
    with pytest.raises(CaptureError, match=match):
        read_capture(write_xml(tmp_path / "r", coeffs, sensor_type=kind))


def test_metashape_malformed_files_name_the_file(tmp_path):
    path = write_xml(tmp_path / "m")
    text = path.read_text()
    path.write_text(text.replace("<f>300.5</f>", ""))
    with pytest.raises(CaptureError, match=r"cameras.xml \(sensor 0\): missing <f>"):
        read_capture(path)
    path.write_text(text.replace(f"<transform>{_nums(LOCAL[2])}",
                                 f"<transform>{_nums(LOCAL[2])[:-6]}"))
    with pytest.raises(CaptureError, match=r"camera IMG_0002\) <transform>: expected 16"):
        read_capture(path)
    path.write_text(text[:-40])
    with pytest.raises(CaptureError, match="cameras.xml: malformed XML"):
        read_capture(path)
    path.write_text(text)
    (tmp_path / "m" / "images" / "IMG_0001.JPG").unlink()
    with pytest.raises(CaptureError, match=r"camera IMG_0001\): no image named IMG_0001"):
        read_capture(path)


def test_metashape_unused_uncalibrated_sensor_is_no_error(tmp_path):
    path = write_xml(tmp_path / "u")
    extra = '<sensor id="1" label="unknown" type="frame"><resolution width="10" height="10"/>' \
            "</sensor></sensors>"
    path.write_text(path.read_text().replace("</sensors>", extra))
    assert len(read_capture(path).frames) == N
    path.write_text(path.read_text().replace('sensor_id="0" component_id="0" label="IMG_0001"',
                                             'sensor_id="1" component_id="0" label="IMG_0001"'))
    with pytest.raises(CaptureError, match=r"cameras.xml \(sensor 1\): no <calibration>"):
        read_capture(path)


def test_photoscan_1_2_fx_fy_and_corner_principal_point(tmp_path):
    path = write_xml(tmp_path / "old")
    text = path.read_text()
    adjusted = text.split('class="adjusted">')[1].split("</calibration>")[0]
    old_style = (f'<resolution width="{SIZE[0]}" height="{SIZE[1]}"/><fx>301.0</fx><fy>300.5</fy>'
                 "<cx>170.25</cx><cy>118.5</cy><skew>0</skew><k1>0</k1>")
    path.write_text(text.replace(adjusted, old_style))
    K_old = np.array([[301.0, 0, 169.75], [0, 300.5, 118.0], [0, 0, 1.0]])
    check_round_trip(read_capture(path), WORLD, K_old)
