"""nerfstudio / instant-ngp ``transforms.json``.

- Poses: ``frames[i].transform_matrix``, camera-to-world with OpenGL camera axes (x right, y up,
  z backward), converted here to OpenCV axes. The world frame is kept as it is.
- Intrinsics: global keys, overridden per frame: ``fl_x fl_y cx cy w h``, or ``camera_angle_x``
  (+ ``camera_angle_y``) as horizontal (vertical) field of view in radians; ``fl_y`` defaults to
  ``fl_x``, ``cx cy`` to the image centre, ``w h`` to the image's own size. These formats put the
  centre of the top-left pixel at (0.5, 0.5), so the principal point moves half a pixel to
  OpenCV's convention: ``cx_opencv = cx - 0.5``.
- Distortion (``k1 k2 k3 k4 p1 p2``; ``camera_model`` ``OPENCV`` (default) or ``OPENCV_FISHEYE``,
  or instant-ngp's ``is_fisheye``): images are undistorted into the cache (see
  :mod:`core.readers.undistort`) and the capture is pinhole with the file's K. nerfstudio's
  perspective model has ``k4`` as an r^8 term, which OpenCV has not: a non-zero ``k4`` there is
  refused, as is ``p1``/``p2`` on a fisheye and any other ``camera_model``.
- Depth: ``depth_file_path`` on every frame or none. 16-bit PNG is read as it is, in units of
  ``depth_unit_scale_factor`` (or instant-ngp's ``integer_depth_scale``) metres, 0.001 by default;
  float depth (``.npy``, ``.exr``, float TIFF) is in metres unless such a factor is given.
- ``dataparser_transforms.json`` beside ``transforms.json`` (``ns-train``'s, copied there): the
  similarity into nerfstudio's training frame goes to ``metadata["nerfstudio"]["to_nerfstudio"]``
  (:mod:`core.readers.nerfstudio_frame`).
- instant-ngp's ``aabb_scale``, ``scale`` and ``offset`` (and nerfstudio's ``applied_transform``,
  ``applied_scale``) are recorded in ``metadata`` and not applied: they say how those tools
  normalise the scene, not how large it is. The poses are in the file's units, which are metres
  only when the capture came from a metric source (phone AR, depth sensor): ``metadata["metric"]``
  is True when there is depth (depth and poses must agree in scale) and None (unknown) otherwise.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache, exr_depth_tiffs, float_depth_tiff
from .common import (
    GL_TO_CV,
    HALF_PIXEL,
    as_matrix,
    check_size,
    image_size,
    natural_key,
    number,
    pinhole,
    read_json,
    resolve_file,
)
from .nerfstudio_frame import DATAPARSER_JSON, to_nerfstudio_matrix
from .undistort import Distortion, Undistorter

LOOKS_FOR = "transforms.json (nerfstudio / instant-ngp), or that JSON file itself"
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
_PERSPECTIVE = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "PERSPECTIVE")
_NGP_KEYS = ("aabb_scale", "scale", "offset")
_NS_KEYS = ("applied_transform", "applied_scale")
_PATH_KEYS = ("file_path", "depth_file_path")


def _json_path(path: Path) -> Path | None:
    if path.is_dir():
        return path / "transforms.json" if (path / "transforms.json").is_file() else None
    return path if path.suffix.lower() == ".json" and path.is_file() else None


def looks_like(path: Path) -> bool:
    json_path = _json_path(path)
    if json_path is None:
        return False
    if path.is_dir():
        return True
    try:  # a JSON file given by name: only if it holds nerfstudio-style frames
        import json

        head = json.loads(json_path.read_text(encoding="utf-8"))
        frames = head.get("frames") if isinstance(head, dict) else None
        return bool(frames) and isinstance(frames[0], dict) and "transform_matrix" in frames[0]
    except (OSError, ValueError, UnicodeDecodeError):
        return json_path.name == "transforms.json"


def _get(frame: dict, meta: dict, key: str):
    return frame[key] if key in frame else meta.get(key)


def _intrinsics(frame: dict, meta: dict, where: str, color_path: Path):
    """(K in OpenCV's pixel convention, (w, h)) of one frame."""
    merged = {**{k: v for k, v in meta.items() if k != "frames"}, **frame}
    if "w" in merged and "h" in merged:
        size = (int(number(merged, "w", where)), int(number(merged, "h", where)))
    else:
        size = image_size(color_path)
    w, h = size
    if "fl_x" in merged:
        fx = number(merged, "fl_x", where)
    elif "camera_angle_x" in merged:
        fx = 0.5 * w / math.tan(0.5 * number(merged, "camera_angle_x", where))
    else:
        raise CaptureError(f"{where}: no focal length (neither 'fl_x' nor 'camera_angle_x')")
    if "fl_y" in merged:
        fy = number(merged, "fl_y", where)
    elif "camera_angle_y" in merged:
        fy = 0.5 * h / math.tan(0.5 * number(merged, "camera_angle_y", where))
    else:
        fy = fx
    cx = number(merged, "cx", where, w / 2.0) - HALF_PIXEL
    cy = number(merged, "cy", where, h / 2.0) - HALF_PIXEL
    return validate_intrinsics(pinhole(fx, fy, cx, cy), size, where), size


def _distortion(frame: dict, meta: dict, where: str) -> Distortion | None:
    merged = {**meta, **frame}
    c = {k: number(merged, k, where, 0.0) for k in ("k1", "k2", "k3", "k4", "p1", "p2")}
    model = str(_get(frame, meta, "camera_model") or "OPENCV").upper()
    fisheye = model == "OPENCV_FISHEYE" or bool(_get(frame, meta, "is_fisheye"))
    if fisheye:
        for key in ("p1", "p2"):
            if c[key]:
                raise CaptureError(f"{where}: tangential distortion '{key}' = {c[key]} on a "
                                   "fisheye camera is not supported (OpenCV's fisheye model "
                                   "has none)")
        dist = Distortion("fisheye", (c["k1"], c["k2"], c["k3"], c["k4"]))
    elif model in _PERSPECTIVE:
        if c["k4"]:
            raise CaptureError(f"{where}: distortion 'k4' = {c['k4']} (nerfstudio's r^8 radial "
                               "term) has no OpenCV equivalent; undistort the images first")
        dist = Distortion("opencv", (c["k1"], c["k2"], c["p1"], c["p2"], c["k3"]))
    else:
        raise CaptureError(f"{where}: camera_model '{model}' is not supported (only pinhole, "
                           "OPENCV and OPENCV_FISHEYE cameras)")
    return None if dist.is_identity else dist


def _depth_paths(json_path: Path, frames: list[dict], base: Path, cache: Path, meta: dict):
    """(depth paths in the order of ``frames`` or None, depth_scale, depth_invalid)."""
    given = ["depth_file_path" in f for f in frames]
    if not any(given):
        return None, 0.001, (0, 65535)
    if not all(given):
        missing = frames[given.index(False)].get("file_path")
        raise CaptureError(f"{json_path}: 'depth_file_path' is on some frames but not on the one "
                           f"for {missing}; give it on every frame or on none")
    paths = [resolve_file(base, str(f["depth_file_path"]), str(json_path)) for f in frames]
    suffixes = {p.suffix.lower() for p in paths}
    if len(suffixes) > 1:
        raise CaptureError(f"{json_path}: depth images of mixed types {sorted(suffixes)}")
    suffix = suffixes.pop()
    factor = None
    for key in ("depth_unit_scale_factor", "integer_depth_scale"):
        if key in meta:
            factor = number(meta, key, str(json_path))
            break
    if suffix == ".png":
        return paths, factor or 0.001, (0, 65535)
    if suffix == ".npy":
        paths = [float_depth_tiff(cache, p, _load_npy) for p in paths]
    elif suffix == ".exr":
        paths = exr_depth_tiffs(cache, paths)
    elif suffix not in (".tif", ".tiff"):
        raise CaptureError(f"{paths[0]}: unsupported depth file type '{suffix}' (PNG, TIFF, NPY, "
                           "EXR are read)")
    return paths, factor or 1.0, (0,)


def _load_npy(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise CaptureError(f"{path}: cannot read the depth array ({exc})") from None


def _pose(value, where: str) -> np.ndarray:
    """Camera-to-world in OpenCV axes from a 4x4 (or 3x4) OpenGL-axes ``transform_matrix``."""
    try:
        n = np.asarray(value, dtype=np.float64).size
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: 'transform_matrix' must be a 4x4 matrix of numbers") from None
    T = as_matrix(value, (4, 4), where) if n == 16 else \
        np.vstack([as_matrix(value, (3, 4), where), [0, 0, 0, 1]])
    return validate_pose(T, where) @ GL_TO_CV


def read(path: Path) -> Capture:
    json_path = _json_path(path)
    if json_path is None:
        raise CaptureError(f"{path}: no transforms.json")
    meta = read_json(json_path)
    base = json_path.parent
    raw = meta.get("frames")
    if not isinstance(raw, list) or not raw:
        raise CaptureError(f"{json_path}: no 'frames' list")
    for i, f in enumerate(raw):
        if not isinstance(f, dict) or "file_path" not in f or "transform_matrix" not in f:
            raise CaptureError(f"{json_path}: frame {i} needs 'file_path' and 'transform_matrix'")
    # Windows separators, as some tools write them (images\\0001.jpg), read as "/".
    raw = [{**f, **{k: str(f[k]).replace("\\", "/") for k in _PATH_KEYS if k in f}} for f in raw]
    raw = sorted(raw, key=lambda f: natural_key(str(f["file_path"])))
    cache = capture_cache(base)
    depth_paths, depth_scale, depth_invalid = _depth_paths(json_path, raw, base, cache, meta)
    undistorter = Undistorter(cache)
    frames, distortions = [], set()
    for i, f in enumerate(raw):
        where = f"{json_path} (frame {f['file_path']})"
        color_path = resolve_file(base, str(f["file_path"]), where, _IMAGE_SUFFIXES)
        K, size = _intrinsics(f, meta, where, color_path)
        check_size(color_path, size)
        pose = _pose(f["transform_matrix"], where)
        depth_path = depth_K = depth_size = None
        if depth_paths is not None:
            depth_path = depth_paths[i]
            depth_size = image_size(depth_path)
            depth_K = scale_intrinsics(K, size, depth_size)
        name = Path(str(f["file_path"])).with_suffix("").as_posix().lstrip("./") or str(i)
        frame = Frame(name=name, color_path=color_path, K=K, cam_to_world=pose, color_size=size,
                      depth_path=depth_path, depth_K=depth_K, depth_size=depth_size)
        dist = _distortion(f, meta, where)
        if dist is not None:
            distortions.add(dist.describe())
            frame = undistorter.frame(frame, dist)
        frames.append(frame)
    metadata: dict = {"metric": True if depth_paths is not None else None, "warnings": [],
                      "source": str(json_path)}
    if distortions:
        metadata["undistorted"] = {"distortion": sorted(distortions), "cache": str(cache)}
    ngp = {k: meta[k] for k in _NGP_KEYS if k in meta}
    if ngp:
        metadata["instant_ngp"] = ngp
        metadata["warnings"].append(
            "instant-ngp's aabb_scale/scale/offset are recorded, not applied: they normalise the "
            "scene for training and say nothing about its metric size")
    ns = {k: meta[k] for k in _NS_KEYS if k in meta}
    dataparser = base / DATAPARSER_JSON
    if dataparser.is_file():  # ns-train's output, copied beside the capture
        ns["to_nerfstudio"] = to_nerfstudio_matrix(dataparser,
                                                   meta.get("applied_transform")).tolist()
        metadata["warnings"].append(
            f"{DATAPARSER_JSON}: planes are written in the capture's frame; python -m "
            "core.readers.nerfstudio_frame moves them into nerfstudio's")
    if ns:
        metadata["nerfstudio"] = ns
    return Capture(root=base, format="nerfstudio", frames=frames, depth_scale=depth_scale,
                   depth_invalid=depth_invalid, metadata=metadata)
