"""Polycam "raw data" exports (LiDAR and Room modes, developer-mode export), unzipped.

::

    keyframes/images/<timestamp>.jpg       colour
    keyframes/cameras/<timestamp>.json     {"fx", "fy", "cx", "cy", "width", "height",
                                            "t_00" ... "t_23", "timestamp", "blur_score", ...}
    keyframes/depth/<timestamp>.png        16-bit millimetres, 0 = none (256 x 192 on iPhones)
    keyframes/confidence/<timestamp>.png   8-bit depth confidence, same size as depth
    keyframes/corrected_images/, corrected_cameras/   the same after Polycam's own optimisation
    mesh_info.json, raw.glb, ...           not read

``corrected_cameras`` (with ``corrected_images``) are used when present, as they are the better
poses. ``t_RC`` is row R, column C of the 3x4 camera-to-world transform in ARKit's conventions:
OpenGL camera axes (converted to OpenCV here), a metric world with +y up
(``metadata["up"] = [0, 1, 0]``). ``fx fy cx cy`` are for the ``width`` x ``height`` colour image
(ARKit's pixel centres, as OpenCV's) and are scaled to the depth size for depth. Confidence maps
hold either ARKit's levels 0/1/2 or 8-bit values (0 low, 255 high, others medium); which one is
read from the first map. Frames are ordered by their timestamp names; a camera file without its
image, or with missing keys, is a CaptureError naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..errors import CaptureError
from ..imageio import read_image
from .capture_paths import IMAGE_SUFFIXES, resolve_capture_path
from .common import GL_TO_CV, check_size, image_size, natural_key, number, pinhole, read_json

LOOKS_FOR = "keyframes/ with images/ and cameras/ (Polycam raw data export)"
_T_KEYS = [f"t_{r}{c}" for r in range(3) for c in range(4)]


def _keyframes(path: Path) -> Path | None:
    for k in (path / "keyframes", path.resolve()):
        cameras = ("cameras", "corrected_cameras")
        if k.name == "keyframes" and any((k / c).is_dir() for c in cameras):
            return k
    return None


def looks_like(path: Path) -> bool:
    return path.is_dir() and _keyframes(path) is not None


def _confidence_levels(path: Path) -> tuple[int, int, int]:
    raw = read_image(path, what="confidence map")
    return (0, 1, 2) if int(raw.max()) <= 2 else (0, 1, 255)


def _camera(path: Path) -> tuple[np.ndarray, tuple[int, int], np.ndarray]:
    """(K, (w, h), camera-to-world in OpenCV axes) of one camera JSON."""
    data = read_json(path)
    where = str(path)
    size = (int(number(data, "width", where)), int(number(data, "height", where)))
    K = pinhole(*(number(data, k, where) for k in ("fx", "fy", "cx", "cy")))
    K = validate_intrinsics(K, size, where)
    T = np.eye(4)
    T[:3, :4] = np.array([number(data, k, where) for k in _T_KEYS]).reshape(3, 4)
    return K, size, validate_pose(T, where) @ GL_TO_CV


def read(path: Path) -> Capture:
    keyframes = _keyframes(path)
    if keyframes is None:
        raise CaptureError(f"{path}: no Polycam keyframes/cameras folder")
    corrected = (keyframes / "corrected_cameras").is_dir() and \
        (keyframes / "corrected_images").is_dir()
    cameras = keyframes / ("corrected_cameras" if corrected else "cameras")
    images = keyframes / ("corrected_images" if corrected else "images")
    files = sorted((p for p in cameras.iterdir() if p.suffix.lower() == ".json"),
                   key=lambda p: natural_key(p.name))
    if not files:
        raise CaptureError(f"{cameras}: no camera .json files")
    depth_dir, conf_dir = keyframes / "depth", keyframes / "confidence"
    has_depth = depth_dir.is_dir() and any(depth_dir.iterdir())
    frames = []
    for cam_path in files:
        stem = cam_path.stem
        K, size, pose = _camera(cam_path)
        color = resolve_capture_path(images, stem, f"{cam_path} (its image)", IMAGE_SUFFIXES)
        check_size(color, size)
        depth = depth_K = depth_size = confidence = None
        if has_depth:
            depth = resolve_capture_path(depth_dir, stem, f"{cam_path} (its depth)", (".png",))
            depth_size = image_size(depth)
            depth_K = scale_intrinsics(K, size, depth_size)
            c = conf_dir / f"{stem}.png"
            confidence = c if c.is_file() else None
        frames.append(Frame(name=stem, color_path=color, K=K, cam_to_world=pose,
                            color_size=size, depth_path=depth, depth_K=depth_K,
                            depth_size=depth_size, confidence_path=confidence))
    confs = [f.confidence_path for f in frames]
    levels = (0, 1, 2)
    if any(c is not None for c in confs):
        levels = _confidence_levels(next(c for c in confs if c is not None))
    warnings = []
    if corrected:
        warnings.append("Polycam's corrected_cameras / corrected_images are used")
    return Capture(root=keyframes.parent, format="polycam", frames=frames, depth_scale=0.001,
                   depth_invalid=(0,), confidence_levels=levels,
                   metadata={"metric": True, "up": [0.0, 1.0, 0.0], "warnings": warnings})
