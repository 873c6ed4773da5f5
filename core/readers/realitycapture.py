"""RealityCapture (RealityScan) camera exports as XMP sidecars ("Export > Registration > Metadata
(XMP)"), one ``<image>.xmp`` beside each ``<image>.jpg``; colour-only.

::

    <x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF ...><rdf:Description
        xmlns:xcr="http://www.capturingreality.com/ns/xcr/1.1#" xcr:Version="3"
        xcr:PosePrior="locked" xcr:Coordinates="absolute" xcr:DistortionModel="brown3"
        xcr:FocalLength35mm="24.3" xcr:Skew="0" xcr:AspectRatio="1"
        xcr:PrincipalPointU="-0.002" xcr:PrincipalPointV="0.001" ...>
      <xcr:Rotation>r00 r01 r02 r10 ... r22</xcr:Rotation>      world-to-camera, row-major
      <xcr:Position>x y z</xcr:Position>                        the camera centre in the world
      <xcr:DistortionCoeficients>k1 k2 k3 k4 t1 t2</xcr:DistortionCoeficients>
    </rdf:Description></rdf:RDF></x:xmpmeta>

Conventions converted: the camera axes are OpenCV's (x right, y down, z forward), so the pose is
``[R^T | C]``. The focal length is 35 mm-equivalent on the image's longer side:
``f = FocalLength35mm * max(w, h) / 36``; ``fy = f * AspectRatio``. The principal point is an
offset from the image centre in units of the longer side: ``cx = w / 2 + U * max(w, h) - 0.5``
(pixel corners to OpenCV pixel centres, as for Metashape). Radial distortion k1 k2 k3 is
undistorted into the cache; k4, the tangential t1 t2 (whose sign convention RealityCapture does
not document), a non-zero skew and sidecars without a pose are refused or skipped, naming the
file. The scale is the project's: metres when it was georeferenced or scaled, else arbitrary
(``metadata["metric"]`` None).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache
from .capture_paths import IMAGE_SUFFIXES, resolve_capture_path
from .common import image_size, listing, natural_key, pinhole, rigid
from .undistort import Distortion, Undistorter

LOOKS_FOR = "<image>.xmp sidecars with xcr:Rotation and xcr:Position (RealityCapture)"
XCR = "{http://www.capturingreality.com/ns/xcr/1.1#}"
RDF = "{http://www.w3.org/1999/02/22-rdf-syntax-ns#}"


def _sidecars(folder: Path) -> list[Path]:
    return sorted((p for p in folder.iterdir() if p.suffix.lower() == ".xmp" and p.is_file()),
                  key=lambda p: natural_key(p.name))


def looks_like(path: Path) -> bool:
    if not path.is_dir():
        return False
    for p in _sidecars(path)[:3]:
        try:
            with open(p, "rb") as f:
                if b"capturingreality.com/ns/xcr" in f.read(4096):
                    return True
        except OSError:
            continue
    return False


def _value(desc: ET.Element, name: str, where: str, default: float | None = None) -> float:
    raw = desc.get(XCR + name)
    if raw is None:
        child = desc.find(XCR + name)
        raw = child.text if child is not None else None
    if raw is None:
        if default is None:
            raise CaptureError(f"{where}: missing xcr:{name}")
        return default
    try:
        v = float(raw)
    except ValueError:
        raise CaptureError(f"{where}: xcr:{name} must be a number, got {raw!r}") from None
    if not np.isfinite(v):
        raise CaptureError(f"{where}: xcr:{name} must be finite")
    return v


def _vector(desc: ET.Element, name: str, count: int, where: str) -> np.ndarray | None:
    child = desc.find(XCR + name)
    if child is None or not (child.text or "").strip():
        return None
    try:
        v = np.array([float(x) for x in child.text.split()])
    except ValueError:
        raise CaptureError(f"{where}: xcr:{name} must hold numbers") from None
    if v.size != count or not np.isfinite(v).all():
        raise CaptureError(f"{where}: xcr:{name} must hold {count} finite numbers, got {v.size}")
    return v


def _description(path: Path) -> ET.Element:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise CaptureError(f"{path}: malformed XML ({exc})") from None
    for desc in root.iter(RDF + "Description"):
        if any(k.startswith(XCR) for k in desc.attrib) or desc.find(XCR + "Rotation") is not None:
            return desc
    raise CaptureError(f"{path}: no rdf:Description with xcr: camera data")


def _camera(desc: ET.Element, size: tuple[int, int], where: str):
    w, h = size
    long_side = max(w, h)
    f = _value(desc, "FocalLength35mm", where) * long_side / 36.0
    fy = f * _value(desc, "AspectRatio", where, 1.0)
    if _value(desc, "Skew", where, 0.0):
        raise CaptureError(f"{where}: a non-zero xcr:Skew is not supported")
    cx = w / 2 + _value(desc, "PrincipalPointU", where, 0.0) * long_side - 0.5
    cy = h / 2 + _value(desc, "PrincipalPointV", where, 0.0) * long_side - 0.5
    K = validate_intrinsics(pinhole(f, fy, cx, cy), size, where)
    coeffs = _vector(desc, "DistortionCoeficients", 6, where)
    if coeffs is None:
        return K, None
    k1, k2, k3, k4, t1, t2 = coeffs
    model = (desc.get(XCR + "DistortionModel") or "brown3").lower()
    if not model.startswith("brown") and model not in ("none", "perspective") and any(coeffs):
        raise CaptureError(f"{where}: xcr:DistortionModel '{model}' is not supported (the brown "
                           "models are)")
    if k4 or t1 or t2:
        raise CaptureError(f"{where}: distortion k4/t1/t2 ({k4}, {t1}, {t2}) are not supported "
                           "(their convention is not documented); export undistorted images "
                           "with their XMP, or use the brown3 model")
    dist = Distortion("opencv", (k1, k2, 0.0, 0.0, k3))
    return K, None if dist.is_identity else dist


def read(path: Path) -> Capture:
    sidecars = _sidecars(path)
    if not sidecars:
        raise CaptureError(f"{path}: no .xmp sidecars")
    cache = capture_cache(path)
    undistorter = Undistorter(cache)
    frames, skipped, distortions = [], [], set()
    for xmp in sidecars:
        where = str(xmp)
        desc = _description(xmp)
        R = _vector(desc, "Rotation", 9, where)
        C = _vector(desc, "Position", 3, where)
        if R is None or C is None:
            skipped.append(xmp.stem)  # a sidecar with calibration only
            continue
        color = resolve_capture_path(path, xmp.stem, f"{where} (its image)", IMAGE_SUFFIXES)
        size = image_size(color)
        K, dist = _camera(desc, size, where)
        R = R.reshape(3, 3)
        pose = validate_pose(rigid(R.T, C), f"{where} (xcr:Rotation, xcr:Position)")
        frame = Frame(name=xmp.stem, color_path=color, K=K, cam_to_world=pose, color_size=size)
        if dist is not None:
            distortions.add(dist.describe())
            frame = undistorter.frame(frame, dist)
        frames.append(frame)
    if not frames:
        raise CaptureError(f"{path}: none of the {len(sidecars)} .xmp sidecars has a pose "
                           "(xcr:Rotation and xcr:Position)")
    warnings = []
    if skipped:
        warnings.append(f"skipped {len(skipped)} sidecars without a pose: {listing(skipped)}")
    metadata: dict = {"metric": None, "warnings": warnings, "skipped_frames": skipped}
    if distortions:
        metadata["undistorted"] = {"distortion": sorted(distortions), "cache": str(cache)}
    return Capture(root=path, format="realitycapture", frames=frames, metadata=metadata)
