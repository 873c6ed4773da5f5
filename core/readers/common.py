"""Small helpers the format readers share: files, matrices, axis conventions, image sizes.

Every reader converts to the one convention of :mod:`core.capture` (camera-to-world, OpenCV
camera axes, OpenCV pixel centres) with these helpers, once, when it reads.
"""

from __future__ import annotations

import contextvars
import json
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import CaptureError
from ..imageio import read_image

# OpenGL / ARKit / nerfstudio camera axes (x right, y up, z backward) -> OpenCV (x right, y down,
# z forward): flip the camera's y and z axes, i.e. right-multiply camera-to-world by this.
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])

# Formats whose pixel coordinates put the centre of the top-left pixel at (0.5, 0.5) (COLMAP,
# nerfstudio, instant-ngp) give a principal point half a pixel right of and below OpenCV's.
HALF_PIXEL = 0.5


def read_json(path: Path) -> dict:
    """A JSON object from ``path``; a missing or malformed file is a CaptureError naming it."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CaptureError(f"missing file: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: cannot read ({exc})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CaptureError(f"{path}: malformed JSON ({exc})") from None
    except RecursionError:
        raise CaptureError(f"{path}: malformed JSON (nested too deeply)") from None
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: expected a JSON object at the top level")
    return data


def read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A whitespace-separated matrix of ``shape`` from a text file."""
    if not path.is_file():
        raise CaptureError(f"missing file: {path}")
    try:
        m = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise CaptureError(f"{path}: cannot read a {shape[0]}x{shape[1]} matrix ({exc})") from None
    if m.shape != shape:
        raise CaptureError(f"{path}: expected a {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    return m


def as_matrix(value, shape: tuple[int, int], where: str, column_major: bool = False) -> np.ndarray:
    """A JSON list (nested or flat) as a float matrix of ``shape``."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: expected {shape[0]}x{shape[1]} numbers") from None
    if m.size != shape[0] * shape[1]:
        raise CaptureError(f"{where}: expected {shape[0] * shape[1]} numbers, got {m.size}")
    return m.reshape(shape, order="F" if column_major else "C")


def number(d: dict, key: str, where: str, default=None) -> float:
    """``d[key]`` as a finite float, or ``default`` when absent (None: the key is required)."""
    if key not in d:
        if default is None:
            raise CaptureError(f"{where}: missing '{key}'")
        return default
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: '{key}' must be a number, got {d[key]!r}") from None
    if not np.isfinite(v):
        raise CaptureError(f"{where}: '{key}' must be finite, got {v}")
    return v


def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def rigid(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), normalised first (Hamilton convention)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def natural_key(text: str) -> list:
    """Sort key that orders 'frame2' before 'frame10'."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", text)]


def image_size(path: Path) -> tuple[int, int]:
    """(w, h) of an image, from its header where Pillow can read it, else by decoding it."""
    if not path.is_file():
        raise CaptureError(f"missing image: {path}")
    try:
        from PIL import Image  # ships with scikit-image; reads the header only

        with Image.open(path) as im:
            return im.size
    except Exception:  # noqa: BLE001 - any failure falls back to a full decode
        pass
    image = read_image(path)
    return image.shape[1], image.shape[0]


def check_size(path: Path, expected: tuple[int, int], what: str = "image") -> None:
    """Raise naming ``path`` when its image size is not ``expected`` (w, h)."""
    size = image_size(path)
    if tuple(size) != tuple(expected):
        raise CaptureError(
            f"{path}: {what} is {size[0]}x{size[1]} but the capture says "
            f"{expected[0]}x{expected[1]} (mixed resolutions are not supported within one camera)")


def listing(names: list[str], most: int = 10) -> str:
    """'a, b, c ...': the first ``most`` names, for a warning."""
    return ", ".join(names[:most]) + (" ..." if len(names) > most else "")


_OUTSIDE_ALLOWED: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "airplanes_outside_paths_allowed", default=False)


@contextmanager
def outside_paths_allowed(allowed: bool) -> Iterator[None]:
    """Within this block, files a capture names may lie outside its folder
    (``--allow-outside-paths``)."""
    token = _OUTSIDE_ALLOWED.set(bool(allowed))
    try:
        yield
    finally:
        _OUTSIDE_ALLOWED.reset(token)


def contained(root: Path, path: Path, where: str) -> Path:
    """``path`` when it lies inside ``root`` (by name: ``..`` and absolute paths that leave it
    are refused, links the user made inside are followed), unless outside paths are allowed."""
    if _OUTSIDE_ALLOWED.get():
        return path
    inside = os.path.normpath(os.path.abspath(path))
    top = os.path.normpath(os.path.abspath(root))
    if os.path.commonpath([inside, top]) != top:
        raise CaptureError(f"{where}: {path} is outside the capture folder {root}; move it into "
                           "the capture or pass --allow-outside-paths")
    return path


def resolve_file(base: Path, name: str, where: str, suffixes: tuple[str, ...] = ()) -> Path:
    """``base / name`` (absolute names kept, both kept inside ``base``: :func:`contained`),
    trying ``suffixes`` when it has no extension."""
    path = Path(name)
    path = contained(base, path if path.is_absolute() else base / path, where)
    if path.is_file():
        return path
    for suffix in suffixes if not path.suffix else ():
        if path.with_suffix(suffix).is_file():
            return path.with_suffix(suffix)
    raise CaptureError(f"{where}: missing file {path}")
