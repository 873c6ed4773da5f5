"""Reading image files safely, and the working resolution a frame is processed at."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .capture import Frame
from .errors import CaptureError


def read_image(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED, what: str = "image"
               ) -> np.ndarray:
    """Decode the image file ``path``; a missing, empty or undecodable file raises a
    :class:`CaptureError` that names it. ``np.fromfile`` + ``imdecode`` also reads non-ASCII
    paths, which ``cv2.imread`` does not on every system."""
    path = Path(path)
    if not path.is_file():
        raise CaptureError(f"missing {what}: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    try:
        image = cv2.imdecode(data, flags) if data.size else None
    except cv2.error:
        image = None
    if image is None:
        raise CaptureError(f"unreadable or corrupt {what}: {path}")
    return image


def fit_width(size: tuple[int, int], max_width: int) -> tuple[int, int]:
    """The largest (w, h) no wider than ``max_width`` with the aspect ratio of ``size``."""
    w, h = size
    if w <= max_width:
        return (int(w), int(h))
    return (int(max_width), max(1, round(h * max_width / w)))


def working_size(frame: Frame, max_width: int) -> tuple[int, int]:
    """The working size of ``frame``: its depth (or colour) image fitted to ``max_width``."""
    return fit_width(frame.depth_size or frame.color_size, max_width)


def load_color(frame: Frame, size: tuple[int, int] | None = None) -> np.ndarray:
    """Colour image as float32 RGB in [0, 1], shape (h, w, 3), resized to ``size`` (w, h)."""
    bgr = read_image(frame.color_path, cv2.IMREAD_COLOR)
    if bgr.shape[1::-1] != tuple(frame.color_size):
        raise CaptureError(
            f"{frame.color_path}: image is {bgr.shape[1]}x{bgr.shape[0]} but the capture says "
            f"{frame.color_size[0]}x{frame.color_size[1]}"
        )
    if size is not None and tuple(size) != bgr.shape[1::-1]:
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
