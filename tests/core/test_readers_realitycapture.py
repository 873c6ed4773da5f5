"""RealityCapture XMP sidecars written as RealityCapture writes them, read back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from core.errors import CaptureError
from core.readers import read_capture
from tests.core.reader_fixtures import check_round_trip, dump, image, poses

SIZE = (320, 240)
F35, U, V, ASPECT = 28.0, 0.0125, -0.00625, 1.0
F = F35 * 320 / 36.0
K = np.array([[F, 0, 160 + U * 320 - 0.5], [0, F * ASPECT, 120 + V * 320 - 0.5], [0, 0, 1.0]])
N = 3
POSES = poses(N, seed=23, offset=(512.0, 260.0, -31.0))


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _xmp(T: np.ndarray, coeffs=(0, 0, 0, 0, 0, 0), pose=True) -> str:
    R = T[:3, :3].T  # world-to-camera
    body = ""
    if pose:
        body = (f"<xcr:Rotation>{' '.join(repr(float(v)) for v in R.ravel())}</xcr:Rotation>"
                f"<xcr:Position>{' '.join(repr(float(v)) for v in T[:3, 3])}</xcr:Position>")
    return f"""<x:xmpmeta xmlns:x="adobe:ns:meta/">
  <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
    <rdf:Description xmlns:xcr="http://www.capturingreality.com/ns/xcr/1.1#"
       xcr:Version="3" xcr:PosePrior="locked" xcr:Coordinates="absolute"
       xcr:DistortionModel="brown3" xcr:FocalLength35mm="{F35}" xcr:Skew="0"
       xcr:AspectRatio="{ASPECT}" xcr:PrincipalPointU="{U}" xcr:PrincipalPointV="{V}"
       xcr:CalibrationPrior="exact" xcr:CalibrationGroup="-1" xcr:DistortionGroup="-1"
       xcr:InTexturing="1" xcr:InMeshing="1">
      {body}
      <xcr:DistortionCoeficients>{' '.join(str(c) for c in coeffs)}</xcr:DistortionCoeficients>
    </rdf:Description>
  </rdf:RDF>
</x:xmpmeta>
"""


def write_rc(root: Path, coeffs=(0, 0, 0, 0, 0, 0)) -> Path:
    for i, T in enumerate(POSES):
        image(root / f"DSC{i:05d}.JPG", SIZE, seed=i)
        (root / f"DSC{i:05d}.xmp").write_text(_xmp(T, coeffs))
    return root


def test_realitycapture_round_trip(tmp_path):
    root = write_rc(tmp_path / "photos")
    cap = read_capture(root)
    assert cap.format == "realitycapture" and cap.metadata["metric"] is None
    check_round_trip(cap, POSES, K)
    assert dump(root)["format"] == "realitycapture"


def test_realitycapture_radial_distortion_is_undistorted(tmp_path):
    cap = read_capture(write_rc(tmp_path / "photos", (-0.1, 0.02, 0.001, 0, 0, 0)))
    assert "undistorted" in cap.metadata and np.array_equal(cap.frames[0].K, K)


def test_realitycapture_calibration_only_sidecar_is_skipped(tmp_path):
    root = write_rc(tmp_path / "photos")
    image(root / "extra.jpg", SIZE)
    (root / "extra.xmp").write_text(_xmp(np.eye(4), pose=False))
    cap = read_capture(root)
    assert len(cap.frames) == N and cap.metadata["skipped_frames"] == ["extra"]


def test_realitycapture_malformed_files_name_the_file(tmp_path):
    root = write_rc(tmp_path / "photos", (0, 0, 0, 0, 0.001, 0))
    with pytest.raises(CaptureError, match=r"DSC00000.xmp: distortion k4/t1/t2"):
        read_capture(root)
    root = write_rc(tmp_path / "p3", (-0.1, 0, 0, 0, 0, 0))
    for xmp in root.glob("*.xmp"):
        xmp.write_text(xmp.read_text().replace('"brown3"', '"division"'))
    with pytest.raises(CaptureError, match="DistortionModel 'division' is not supported"):
        read_capture(root)
    root = write_rc(tmp_path / "p2")
    text = (root / "DSC00001.xmp").read_text()
    (root / "DSC00001.xmp").write_text(text.replace(f'xcr:FocalLength35mm="{F35}"', ""))
    with pytest.raises(CaptureError, match="DSC00001.xmp: missing xcr:FocalLength35mm"):
        read_capture(root)
    (root / "DSC00001.xmp").write_text(text.replace("</xcr:Position>", " 1</xcr:Position>"))
    with pytest.raises(CaptureError, match="DSC00001.xmp: xcr:Position must hold 3"):
        read_capture(root)
    (root / "DSC00001.xmp").write_text(text)
    (root / "DSC00002.JPG").unlink()
    with pytest.raises(CaptureError, match=r"DSC00002.xmp \(its image\): missing file"):
        read_capture(root)
