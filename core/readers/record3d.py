"""Record3D exports (the iPhone LiDAR app): ``metadata.json`` + ``rgbd/``.

::

    metadata.json  {"K": [9 numbers, column-major 3x3, for w x h], "w", "h", "dw", "dh",
                    "poses": [[qx, qy, qz, qw, tx, ty, tz], ...]}   (frame i <-> poses[i])
    rgbd/<i>.jpg   colour, w x h
    rgbd/<i>.depth depth, dw x dh float32 metres, LZFSE-compressed; or rgbd/<i>.exr (float metres)
                   or rgbd/<i>.png (16-bit millimetres)
    rgbd/<i>.conf  optional depth confidence, dw x dh uint8 (ARKit's 0, 1, 2), LZFSE-compressed

The app's shared ``.r3d`` file is this folder zipped (``metadata`` without an extension), read by
:mod:`core.readers.record3d_zip`.

Conventions converted: the poses are ARKit camera-to-world (quaternion x y z w, scalar last) with
OpenGL camera axes, converted to OpenCV axes; the world is ARKit's (metres, +y up:
``metadata["up"] = [0, 1, 0]``). K is taken as it is (OpenCV pixel centres) and scaled to the
depth size for the depth images.

Decoding ``.depth`` needs an LZFSE decoder, which is not among this project's dependencies: when
the ``liblzfse`` module (PyPI ``pyliblzfse``) or ``lzfse`` is importable it is used; otherwise
``.exr`` or ``.png`` depth is used when present, and failing that the capture is colour-only with
a line in ``metadata["warnings"]`` saying what to install.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache, derived_path, exr_depth_tiffs, float_depth_tiff, write_image
from .common import (
    GL_TO_CV,
    as_matrix,
    check_size,
    image_size,
    number,
    quat_wxyz_to_matrix,
    read_json,
    rigid,
)

LOOKS_FOR = "metadata.json with an rgbd/ folder (Record3D export)"


def _root(path: Path) -> Path | None:
    root = path if path.is_dir() else path.parent
    if path.is_file() and path.name not in ("metadata.json", "metadata"):
        return None
    has_metadata = any((root / m).is_file() for m in ("metadata.json", "metadata"))
    return root if has_metadata and (root / "rgbd").is_dir() else None


def looks_like(path: Path) -> bool:
    return _root(path) is not None


def _lzfse_decompress():
    for module in ("liblzfse", "lzfse"):
        try:
            return __import__(module).decompress
        except (ImportError, AttributeError):
            continue
    return None


def _quat_xyzw_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return quat_wxyz_to_matrix((w, x, y, z))


def _decode_depth(decompress, size: tuple[int, int]):
    def decode(path: Path) -> np.ndarray:
        try:
            data = decompress(path.read_bytes())
        except Exception as exc:  # noqa: BLE001 - the decoder's own error types vary
            raise CaptureError(f"{path}: cannot decompress LZFSE depth ({exc})") from None
        if len(data) != 4 * size[0] * size[1]:
            raise CaptureError(f"{path}: depth holds {len(data) // 4} values, not "
                               f"{size[0]}x{size[1]} (dw x dh in metadata.json)")
        return np.frombuffer(data, dtype="<f4").reshape(size[1], size[0])
    return decode


def _confidence_paths(cache: Path, rgbd: Path, indices: list[int], decompress,
                      size: tuple[int, int]) -> list[Path | None]:
    """8-bit PNGs (in the cache) of the ``rgbd/<i>.conf`` maps: LZFSE-compressed uint8, dw x dh,
    ARKit's levels 0 low, 1 medium, 2 high; None for every frame when a map is missing."""
    sources = [rgbd / f"{i}.conf" for i in indices]
    if not all(p.is_file() for p in sources):
        return [None] * len(indices)
    out = []
    for src in sources:
        dst = derived_path(cache, "confidence", src, ".png")
        if not dst.is_file():
            try:
                data = decompress(src.read_bytes())
            except Exception as exc:  # noqa: BLE001 - the decoder's own error types vary
                raise CaptureError(f"{src}: cannot decompress LZFSE confidence ({exc})") from None
            if len(data) != size[0] * size[1]:
                raise CaptureError(f"{src}: confidence holds {len(data)} values, not "
                                   f"{size[0]}x{size[1]} (dw x dh in the metadata)")
            write_image(dst, np.frombuffer(data, np.uint8).reshape(size[1], size[0]))
        out.append(dst)
    return out


def read(path: Path) -> Capture:
    root = _root(path)
    if root is None:
        raise CaptureError(f"{path}: no Record3D metadata.json with an rgbd/ folder")
    meta_path = root / "metadata.json" if (root / "metadata.json").is_file() else root / "metadata"
    meta = read_json(meta_path)
    where = str(meta_path)
    size = (int(number(meta, "w", where)), int(number(meta, "h", where)))
    if "K" not in meta or "poses" not in meta:
        raise CaptureError(f"{where}: needs 'K' and 'poses'")
    K = validate_intrinsics(as_matrix(meta["K"], (3, 3), f"{where} 'K'", column_major=True),
                            size, f"{where} 'K'")
    try:
        poses = np.asarray(meta["poses"], dtype=np.float64).reshape(-1, 7)
    except (TypeError, ValueError):
        raise CaptureError(
            f"{where}: 'poses' must be a list of [qx, qy, qz, qw, tx, ty, tz]") from None

    rgbd = root / "rgbd"
    colors = sorted(((int(p.stem), p) for p in rgbd.iterdir()
                     if p.suffix.lower() in (".jpg", ".jpeg") and p.stem.isdigit()),
                    key=lambda item: item[0])
    if not colors:
        raise CaptureError(f"{rgbd}: no <i>.jpg colour images")
    if colors[-1][0] >= len(poses):
        raise CaptureError(f"{where}: {len(poses)} poses but image {colors[-1][1].name} needs "
                           f"pose {colors[-1][0]}")

    warnings: list[str] = []
    cache = capture_cache(root)
    depth_size = None
    depth_paths: list[Path] | None = None
    depth_scale, depth_invalid = 1.0, (0,)
    indices = [i for i, _ in colors]
    decompress = _lzfse_decompress()
    has = {ext: all((rgbd / f"{i}.{ext}").is_file() for i in indices)
           for ext in ("depth", "exr", "png")}
    if has["depth"] and decompress is not None:
        depth_size = (int(number(meta, "dw", where)), int(number(meta, "dh", where)))
        decode = _decode_depth(decompress, depth_size)
        depth_paths = [float_depth_tiff(cache, rgbd / f"{i}.depth", decode) for i in indices]
    elif has["exr"]:
        depth_paths = exr_depth_tiffs(cache, [rgbd / f"{i}.exr" for i in indices])
    elif has["png"]:
        depth_paths = [rgbd / f"{i}.png" for i in indices]
        depth_scale, depth_invalid = 0.001, (0, 65535)
    elif has["depth"]:
        warnings.append("rgbd/*.depth is LZFSE-compressed and no LZFSE decoder is installed "
                        "(pip install pyliblzfse): the capture is colour-only")
    confidence = [None] * len(indices)
    if has["depth"] and decompress is not None:
        confidence = _confidence_paths(cache, rgbd, indices, decompress, depth_size)
    if depth_paths is not None:
        depth_size = image_size(depth_paths[0])
    depth_K = scale_intrinsics(K, size, depth_size) if depth_paths is not None else None

    frames = []
    for k, (i, color_path) in enumerate(colors):
        qx, qy, qz, qw, tx, ty, tz = poses[i]
        pose = rigid(_quat_xyzw_to_matrix((qx, qy, qz, qw)), (tx, ty, tz))
        pose = validate_pose(pose, f"{where} (pose {i})") @ GL_TO_CV
        check_size(color_path, size)
        depth_path = depth_paths[k] if depth_paths is not None else None
        if depth_path is not None:
            check_size(depth_path, depth_size, "depth image")
        frames.append(Frame(name=str(i), color_path=color_path, K=K, cam_to_world=pose,
                            color_size=size, depth_path=depth_path, depth_K=depth_K,
                            depth_size=depth_size if depth_path is not None else None,
                            confidence_path=confidence[k]))
    return Capture(root=root, format="record3d", frames=frames, depth_scale=depth_scale,
                   depth_invalid=depth_invalid,
                   metadata={"metric": True, "up": [0.0, 1.0, 0.0], "warnings": warnings})
