"""Agisoft Metashape camera exports (File > Export > Export Cameras, "Agisoft XML"), colour-only.

::

    <document version="1.5.0"><chunk>
      <sensors><sensor id="0" type="frame|fisheye">
        <resolution width= height=/>
        <calibration type= class="adjusted|initial">
          <resolution/> <f/> <cx/> <cy/> <b1/> <b2/> <k1/>..<k4/> <p1/> <p2/>
      </calibration></sensor></sensors>
      <components><component id="0"><transform><rotation/><translation/><scale/></transform>
      </component></components>
      <cameras><camera id= sensor_id= component_id= label="IMG_0001"><transform>16 numbers
      </transform></camera></cameras>
      <transform><rotation/><translation/><scale/></transform>  (older files: the chunk's)
      <reference>LOCAL_CS[...] or a geographic system</reference>
    </chunk></document>

The images are found by camera ``label`` (with or without extension, any case) beside the XML or
in ``images/`` there. Conventions converted, from Metashape's manual (camera models appendix):

- a camera ``transform`` is camera-to-chunk with OpenCV camera axes; the component's transform
  (or, in files without components, the chunk's) ``[s R | t]`` takes the chunk to the world, so
  the pose is ``[R Rc | s R tc + t]``; without one the scale is arbitrary (``metric`` False);
- pixel coordinates put the centre of the top-left pixel at (0.5, 0.5) and ``cx cy`` are offsets
  from the image centre: ``cx_opencv = w / 2 + cx - 0.5``; ``fx = f + b1``, ``fy = f``;
- ``frame`` sensors use Metashape's own model (K1..K4, P1 and P2 in its order, skew b2), remapped
  by :mod:`core.readers.metashape_lens` onto the same K without skew; ``fisheye`` sensors are the
  equidistant model with K1..K4 = OpenCV's fisheye k1..k4 (onto a wider K). Images are
  undistorted into the cache. P3/P4, P or b2 on a fisheye, and spherical or cylindrical sensors
  are refused, naming the parameter;
- PhotoScan 1.2 and older write ``fx fy`` and a principal point from the top-left corner instead
  of ``f`` and offsets: both are read.

A geographic (geocentric) reference puts cameras millions of metres from the origin: the poses
are then moved by minus their mean position (``metadata["origin_offset"]``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache
from .capture_paths import IMAGE_SUFFIXES, resolve_capture_path
from .common import check_size, listing
from .undistort import Distortion, Undistorter

LOOKS_FOR = "a Metashape camera export .xml (<document><chunk><sensors>, <cameras>)"
_COEFFS = ("b1", "b2", "k1", "k2", "k3", "k4", "p1", "p2", "p3", "p4")


def looks_like(path: Path) -> bool:
    if not (path.is_file() and path.suffix.lower() == ".xml"):
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(4096).decode("utf-8", errors="replace")
    except OSError:
        return False
    return "<document" in head and ("<chunk" in head or "<sensors" in head)


def _parse(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise CaptureError(f"{path}: malformed XML ({exc})") from None
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc})") from None


def _numbers(element: ET.Element | None, count: int, where: str) -> np.ndarray:
    if element is None or element.text is None:
        raise CaptureError(f"{where}: missing")
    try:
        v = np.array([float(x) for x in element.text.split()])
    except ValueError:
        raise CaptureError(f"{where}: expected numbers, got {element.text[:60]!r}") from None
    if v.size != count or not np.isfinite(v).all():
        raise CaptureError(f"{where}: expected {count} finite numbers, got {v.size}")
    return v


def _similarity(transform: ET.Element | None, where: str) -> np.ndarray | None:
    """The 4x4 ``[s R | t]`` of a <transform> with <rotation>, <translation>, <scale>."""
    if transform is None:
        return None
    T = np.eye(4)
    rot = transform.find("rotation")
    R = _numbers(rot, 9, f"{where} <rotation>").reshape(3, 3) if rot is not None else np.eye(3)
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5:
        raise CaptureError(f"{where}: <rotation> is not a rotation matrix")
    tr = transform.find("translation")
    t = _numbers(tr, 3, f"{where} <translation>") if tr is not None else np.zeros(3)
    sc = transform.find("scale")
    s = float(_numbers(sc, 1, f"{where} <scale>")[0]) if sc is not None else 1.0
    if s <= 0:
        raise CaptureError(f"{where}: <scale> must be positive, got {s}")
    T[:3, :3], T[:3, 3] = s * R, t
    return T


def _sensor(sensor: ET.Element, where: str):
    """(K, (w, h), Distortion or None) of a <sensor>."""
    kind = sensor.get("type", "frame")
    if kind not in ("frame", "fisheye"):
        raise CaptureError(f"{where}: {kind} sensors are not supported (frame and fisheye are)")
    calibs = sensor.findall("calibration")
    calib = next((c for c in calibs if c.get("class") == "adjusted"), calibs[0] if calibs else None)
    if calib is None:
        raise CaptureError(f"{where}: no <calibration> (align the photos in Metashape first)")
    res = calib.find("resolution") if calib.find("resolution") is not None \
        else sensor.find("resolution")
    try:
        size = (int(res.get("width")), int(res.get("height")))
    except (AttributeError, TypeError, ValueError):
        raise CaptureError(f"{where}: missing <resolution width= height=>") from None

    def value(name: str, default: float | None = 0.0) -> float:
        e = calib.find(name)
        if e is None:
            if default is None:
                raise CaptureError(f"{where}: missing <{name}>")
            return default
        return float(_numbers(e, 1, f"{where} <{name}>")[0])

    c = {k: value(k) for k in _COEFFS}
    w, h = size
    if calib.find("f") is None and calib.find("fx") is not None:
        # PhotoScan 1.2 and older: fx, fy and the principal point from the top-left corner.
        fx, fy = value("fx", None), value("fy", None)
        cx, cy = value("cx", None) - 0.5, value("cy", None) - 0.5
        c["b2"] = value("skew")
    else:
        fy = value("f", None)
        fx = fy + c["b1"]
        cx, cy = w / 2 + value("cx") - 0.5, h / 2 + value("cy") - 0.5
    K = validate_intrinsics(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), size,
                            where)
    for k in ("p3", "p4"):
        if c[k]:
            raise CaptureError(f"{where}: <{k}> = {c[k]} has no OpenCV equivalent")
    if kind == "fisheye":
        for k in ("p1", "p2", "b2"):
            if c[k]:
                raise CaptureError(f"{where}: <{k}> = {c[k]} on a fisheye sensor is not supported "
                                   "(OpenCV's fisheye model has no tangential terms or skew)")
        dist = Distortion("fisheye", (c["k1"], c["k2"], c["k3"], c["k4"]))
    else:  # Metashape's own model (r^8 term, skew, its P1/P2 order): core.readers.metashape_lens
        dist = Distortion("metashape", tuple(c[k] for k in ("b2", "k1", "k2", "k3", "k4", "p1",
                                                            "p2")))
    return K, size, None if dist.is_identity else dist


def _images_dir(path: Path) -> list[Path]:
    return [d for d in (path.parent / "images", path.parent) if d.is_dir()]


def _find_image(folders: list[Path], label: str, where: str) -> Path:
    for folder in folders:
        try:
            return resolve_capture_path(folder, label, where, IMAGE_SUFFIXES)
        except CaptureError:
            continue
    raise CaptureError(f"{where}: no image named {label} (with or without .jpg/.png) in "
                       f"{' or '.join(str(f) for f in folders)}")


def read(path: Path) -> Capture:
    doc = _parse(path)
    chunk = doc.find("chunk") if doc.tag == "document" else None
    if chunk is None:
        raise CaptureError(f"{path}: no <document><chunk> (not a Metashape camera export)")
    sensors = {}
    for s in chunk.iterfind("sensors/sensor"):
        try:  # a sensor no aligned camera uses may be uncalibrated: fail only when one does
            sensors[s.get("id")] = _sensor(s, f"{path} (sensor {s.get('id')})")
        except CaptureError as exc:
            sensors[s.get("id")] = exc
    components = {c.get("id"): _similarity(c.find("transform"), f"{path} (component "
                                                                 f"{c.get('id')})")
                  for c in chunk.iterfind("components/component")}
    chunk_T = _similarity(chunk.find("transform"), f"{path} (chunk transform)")
    cams = list(chunk.iterfind("cameras/camera")) + list(chunk.iterfind("cameras/group/camera"))
    if not cams:
        raise CaptureError(f"{path}: no <cameras>")
    folders = _images_dir(path)
    cache = capture_cache(path.parent)
    undistorter = Undistorter(cache)
    frames, skipped, distortions, metric = [], [], set(), []
    for cam in cams:
        label = cam.get("label") or cam.get("id")
        where = f"{path} (camera {label})"
        if cam.find("transform") is None or cam.get("enabled", "true") == "false":
            skipped.append(label)  # not aligned, or disabled
            continue
        if cam.get("sensor_id") not in sensors:
            raise CaptureError(f"{where}: sensor_id {cam.get('sensor_id')} is not in <sensors>")
        if isinstance(sensors[cam.get("sensor_id")], CaptureError):
            raise sensors[cam.get("sensor_id")]
        K, size, dist = sensors[cam.get("sensor_id")]
        Tc = _numbers(cam.find("transform"), 16, f"{where} <transform>").reshape(4, 4)
        Tc = validate_pose(Tc, f"{where} <transform>")
        S = components.get(cam.get("component_id"))
        S = S if S is not None else chunk_T
        metric.append(S is not None)
        pose = Tc if S is None else S @ Tc
        pose[:3, :3] /= np.cbrt(np.linalg.det(pose[:3, :3]))  # the rotation without the scale
        pose = validate_pose(pose, where)
        color = _find_image(folders, label, where)
        check_size(color, size)
        frame = Frame(name=Path(label).stem, color_path=color, K=K, cam_to_world=pose,
                      color_size=size)
        if dist is not None:
            distortions.add(dist.describe())
            frame = undistorter.frame(frame, dist)
        frames.append(frame)
    if not frames:
        raise CaptureError(f"{path}: none of the {len(cams)} cameras is aligned (no <transform>)")
    warnings, metadata = [], {}
    if skipped:
        warnings.append(f"skipped {len(skipped)} cameras that are not aligned or are disabled: "
                        f"{listing(skipped)}")
    reference = (chunk.findtext("reference") or "").upper()
    if all(metric) and ("GEOGCS" in reference or "GEOCCS" in reference):
        offset = np.mean([f.cam_to_world[:3, 3] for f in frames], axis=0)
        frames = [_moved(f, -offset) for f in frames]
        metadata["origin_offset"] = offset.tolist()
        warnings.append("geographic reference: poses moved by minus their mean position "
                        f"{np.round(offset, 3).tolist()} (metadata origin_offset)")
    if not all(metric):
        warnings.append("no chunk or component transform: the scale is arbitrary (set --scale)")
    metadata.update({"metric": all(metric), "warnings": warnings, "skipped_frames": skipped,
                     "source": str(path)})
    if distortions:
        metadata["undistorted"] = {"distortion": sorted(distortions), "cache": str(cache)}
    return Capture(root=path.parent, format="metashape", frames=frames, metadata=metadata)


def _moved(frame: Frame, by: np.ndarray) -> Frame:
    pose = frame.cam_to_world.copy()
    pose[:3, 3] += by
    return replace(frame, cam_to_world=pose)
