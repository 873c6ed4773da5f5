"""COLMAP's sparse model files, text and binary, parsed as COLMAP writes them.

``cameras.txt|bin``, ``images.txt|bin``, ``points3D.txt|bin`` (src/colmap/scene/reconstruction_io
in COLMAP; ``scripts/python/read_write_model.py`` reads the same). Binary files are little-endian;
a file that ends early or holds an unknown camera model is a CaptureError naming it. Only what a
capture needs is kept: cameras, image poses and names, and a summary of the 3-D points.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CaptureError

# model id -> (name, number of parameters), as in COLMAP's camera model list.
CAMERA_MODELS = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5),
    4: ("OPENCV", 8), 5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4), 9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12),
    11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}
MODEL_PARAMS = {name: n for name, n in CAMERA_MODELS.values()}


@dataclass(frozen=True)
class Camera:
    id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]


@dataclass(frozen=True)
class Image:
    id: int
    qvec: tuple[float, float, float, float]  # world-to-camera rotation, w x y z
    tvec: tuple[float, float, float]  # world-to-camera translation
    camera_id: int
    name: str


@dataclass(frozen=True)
class PointsSummary:
    count: int
    bounds: tuple[list[float], list[float]] | None  # 1st and 99th percentile per axis


def find_model_file(folder: Path, stem: str) -> Path | None:
    for suffix in (".bin", ".txt"):
        if (folder / f"{stem}{suffix}").is_file():
            return folder / f"{stem}{suffix}"
    return None


def is_model(folder: Path) -> bool:
    return folder.is_dir() and all(find_model_file(folder, s) for s in ("cameras", "images"))


class _Bytes:
    """A cursor over a binary file that names the file when it ends early."""

    def __init__(self, path: Path):
        self.path = path
        self.data = path.read_bytes()
        self.pos = 0

    def _need(self, size: int) -> None:
        if self.pos + size > len(self.data):
            raise CaptureError(f"{self.path}: truncated binary file (it ends at byte "
                               f"{len(self.data)}, the next record needs {self.pos + size})")

    def unpack(self, fmt: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        self._need(size)
        values = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += size
        return values

    def skip(self, size: int) -> None:
        self._need(size)
        self.pos += size

    def cstring(self) -> str:
        end = self.data.find(b"\x00", self.pos)
        if end < 0:
            raise CaptureError(f"{self.path}: truncated binary file (an image name has no end)")
        text = self.data[self.pos:end].decode("utf-8", errors="replace")
        self.pos = end + 1
        return text


def _text_lines(path: Path):
    """(line number, stripped line) of the data lines of a COLMAP text file."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc})") from None
    return list(enumerate(text.splitlines(), start=1))


def _bad_line(path: Path, number: int, what: str) -> CaptureError:
    return CaptureError(f"{path}, line {number}: malformed {what}")


def read_cameras(path: Path) -> dict[int, Camera]:
    cameras = {}
    if path.suffix == ".bin":
        b = _Bytes(path)
        (count,) = b.unpack("Q")
        for _ in range(count):
            cam_id, model_id, width, height = b.unpack("iiQQ")
            if model_id not in CAMERA_MODELS:
                raise CaptureError(f"{path}: camera {cam_id} has unknown model id {model_id}")
            name, n = CAMERA_MODELS[model_id]
            cameras[cam_id] = Camera(cam_id, name, width, height, b.unpack("d" * n))
        return cameras
    for number, line in _text_lines(path):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        e = line.split()
        try:
            cam_id, model, width, height = int(e[0]), e[1], int(e[2]), int(e[3])
            params = tuple(float(v) for v in e[4:])
        except (IndexError, ValueError):
            raise _bad_line(path, number, "camera") from None
        if model in MODEL_PARAMS and len(params) != MODEL_PARAMS[model]:
            raise CaptureError(f"{path}, line {number}: {model} takes {MODEL_PARAMS[model]} "
                               f"parameters, got {len(params)}")
        cameras[cam_id] = Camera(cam_id, model, width, height, params)
    return cameras


def read_images(path: Path) -> dict[int, Image]:
    images = {}
    if path.suffix == ".bin":
        b = _Bytes(path)
        (count,) = b.unpack("Q")
        for _ in range(count):
            values = b.unpack("idddddddi")
            name = b.cstring()
            (num_points2d,) = b.unpack("Q")
            b.skip(24 * num_points2d)  # (x, y, point3D_id) per observation: not needed
            images[values[0]] = Image(values[0], values[1:5], values[5:8], values[8], name)
        return images
    lines = _text_lines(path)
    i = 0
    while i < len(lines):
        number, line = lines[i]
        line = line.strip()
        i += 1
        if not line or line.startswith("#"):
            continue
        e = line.split(maxsplit=9)  # the name may hold spaces
        try:
            values = [float(v) for v in e[1:8]]
            image = Image(int(e[0]), tuple(values[:4]), tuple(values[4:7]), int(e[8]), e[9])
        except (IndexError, ValueError):
            raise _bad_line(path, number, "image line") from None
        images[image.id] = image
        i += 1  # the POINTS2D line that follows, possibly empty
    return images


def read_points_summary(path: Path | None) -> PointsSummary | None:
    """Number of 3-D points and their robust bounds; the tracks are skipped unread."""
    if path is None:
        return None
    if path.suffix == ".bin":
        b = _Bytes(path)
        (count,) = b.unpack("Q")
        xyz = np.empty((count, 3))
        # Records have variable length (the track), so finding each one is a loop over points.
        for k in range(count):
            values = b.unpack("QdddBBBdQ")
            xyz[k] = values[1:4]
            b.skip(8 * values[8])
    else:
        rows = []
        for number, line in _text_lines(path):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            e = line.split(maxsplit=4)
            try:
                rows.append((float(e[1]), float(e[2]), float(e[3])))
            except (IndexError, ValueError):
                raise _bad_line(path, number, "3-D point") from None
        xyz = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    if len(xyz) == 0:
        return PointsSummary(0, None)
    lo, hi = np.percentile(xyz, [1, 99], axis=0)
    return PointsSummary(len(xyz), (lo.tolist(), hi.tolist()))


def read_depth_map(path: Path) -> np.ndarray:
    """A COLMAP dense depth map (``stereo/depth_maps/*.bin``) as a float32 (h, w) array.

    The format (src/colmap/mvs/mat.h, ``Mat<float>::Write``): the text header ``width&height&
    channels&``, then width*height*channels little-endian float32, each channel a row-major image.
    """
    data = path.read_bytes()
    parts = data.split(b"&", 3)
    try:
        if len(parts) < 4:
            raise ValueError
        width, height, channels = (int(p) for p in parts[:3])
    except ValueError:
        raise CaptureError(
            f"{path}: not a COLMAP array (no 'width&height&channels&' header)") from None
    payload = parts[3]
    need = 4 * width * height * channels
    if len(payload) < need:
        raise CaptureError(f"{path}: truncated depth map ({len(payload)} of {need} bytes)")
    if channels != 1:
        raise CaptureError(f"{path}: a depth map has 1 channel, this array has {channels}")
    return np.frombuffer(payload[:need], dtype="<f4").reshape(height, width).astype(np.float32)
