"""ARKit-style ``capture.json``, the layout of the paper authors' own phone captures (VDR scans).

::

    capture.json   {"frames": [{"pose4x4": [16 numbers, column-major], "intrinsics": [fx, fy, cx,
                   cy, ...], "resolution": [w, h]}, ...]}
    frame_<i>.jpg  colour of frames[i] (or the frame's own "image" / "file_path" entry)
    depth_<i>.png  optional depth, 16-bit millimetres; or depth_<i>.bin, raw little-endian float32
                   metres, its size from the frame's "depth_resolution" [w, h] or, failing that,
                   the one size with the colour image's aspect ratio that fits the file

Conventions converted: ``pose4x4`` is ARKit's camera-to-world with OpenGL camera axes (x right,
y up, z backward), converted to OpenCV axes. The world is ARKit's: metres, gravity-aligned with
+y up, recorded as ``metadata["up"] = [0, 1, 0]``. ARKit's intrinsics are taken as they are
(pixel centres at integers, as OpenCV). The extra fifth ``intrinsics`` number of some exports is
ignored. The ``.bin`` depth layout is inferred from the authors' loader, which never reads it;
a file that fits no size is a CaptureError naming it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache, float_depth_tiff
from .common import GL_TO_CV, as_matrix, check_size, image_size, pinhole, read_json, resolve_file

LOOKS_FOR = "capture.json (ARKit-style frames with pose4x4, intrinsics, resolution)"
_IMAGE_KEYS = ("image", "image_path", "file_path", "filename")


def _json_path(path: Path) -> Path | None:
    if path.is_dir():
        return path / "capture.json" if (path / "capture.json").is_file() else None
    return path if path.name == "capture.json" and path.is_file() else None


def looks_like(path: Path) -> bool:
    return _json_path(path) is not None


def _raw_depth_size(path: Path, color_size: tuple[int, int], given) -> tuple[int, int]:
    n = path.stat().st_size
    if n % 4:
        raise CaptureError(f"{path}: {n} bytes is not a whole number of float32 depth values")
    n //= 4
    if given is not None:
        w, h = int(given[0]), int(given[1])
        if w * h != n:
            raise CaptureError(f"{path}: holds {n} depth values, not {w}x{h}")
        return w, h
    w = round(math.sqrt(n * color_size[0] / color_size[1]))
    if w <= 0 or n % w:
        raise CaptureError(f"{path}: cannot tell the size of this raw depth map ({n} values, no "
                           f"size with the colour image's aspect {color_size[0]}:{color_size[1]})")
    return w, n // w


def read(path: Path) -> Capture:
    json_path = _json_path(path)
    if json_path is None:
        raise CaptureError(f"{path}: no capture.json")
    meta = read_json(json_path)
    base = json_path.parent
    raw = meta.get("frames")
    if not isinstance(raw, list) or not raw:
        raise CaptureError(f"{json_path}: no 'frames' list")
    cache = capture_cache(base)
    frames = []
    depth_kinds = set()
    for i, f in enumerate(raw):
        where = f"{json_path} (frame {i})"
        if not isinstance(f, dict):
            raise CaptureError(f"{where}: a frame must be a JSON object")
        for key in ("pose4x4", "intrinsics", "resolution"):
            if key not in f:
                raise CaptureError(f"{where}: missing '{key}'")
        try:
            intr = [float(v) for v in f["intrinsics"]]
            w, h = (int(v) for v in f["resolution"])
        except (TypeError, ValueError):
            raise CaptureError(f"{where}: 'intrinsics' must be [fx, fy, cx, cy] and 'resolution' "
                               "[w, h]") from None
        if len(intr) < 4:
            raise CaptureError(f"{where}: 'intrinsics' must be [fx, fy, cx, cy], got {intr}")
        K = validate_intrinsics(pinhole(*intr[:4]), (w, h), where)
        pose = validate_pose(as_matrix(f["pose4x4"], (4, 4), where, column_major=True), where)
        pose = pose @ GL_TO_CV
        image_key = next((k for k in _IMAGE_KEYS if k in f), None)
        color_path = resolve_file(base, str(f[image_key]) if image_key else f"frame_{i}.jpg", where)
        check_size(color_path, (w, h))
        depth_path = depth_K = depth_size = None
        if (base / f"depth_{i}.png").is_file():
            depth_path, kind = base / f"depth_{i}.png", "png"
            depth_size = image_size(depth_path)
        elif (base / f"depth_{i}.bin").is_file():
            src, kind = base / f"depth_{i}.bin", "bin"
            depth_size = _raw_depth_size(src, (w, h), f.get("depth_resolution"))
            size = depth_size
            depth_path = float_depth_tiff(
                cache, src, lambda p: np.fromfile(p, dtype="<f4").reshape(size[1], size[0]),
                str(size))
        else:
            kind = None
        if depth_path is not None:
            depth_K = scale_intrinsics(K, (w, h), depth_size)
        depth_kinds.add(kind)
        frames.append(Frame(name=Path(color_path).stem, color_path=color_path, K=K,
                            cam_to_world=pose, color_size=(w, h), depth_path=depth_path,
                            depth_K=depth_K, depth_size=depth_size))
    if len(depth_kinds) > 1:
        raise CaptureError(f"{base}: depth images are missing for some frames or of mixed types "
                           f"({sorted(str(k) for k in depth_kinds)}); give depth_<i>.png or "
                           "depth_<i>.bin for every frame or for none")
    kind = depth_kinds.pop()
    return Capture(root=base, format="arkit", frames=frames,
                   depth_scale=0.001 if kind == "png" else 1.0,
                   depth_invalid=(0, 65535) if kind == "png" else (0,),
                   metadata={"metric": True, "up": [0.0, 1.0, 0.0], "warnings": []})
