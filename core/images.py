"""Reading colour and depth images of a capture, at a chosen working resolution."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .capture import Capture, Frame, scale_intrinsics
from .errors import CaptureError


def _imread(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise CaptureError(f"missing image: {path}")
    # np.fromfile + imdecode also handles non-ASCII paths, which cv2.imread does not on all systems.
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise CaptureError(f"unreadable or corrupt image: {path}")
    return image


def load_color(frame: Frame, size: tuple[int, int] | None = None) -> np.ndarray:
    """Colour image as float32 RGB in [0, 1], shape (h, w, 3), resized to ``size`` (w, h)."""
    bgr = _imread(frame.color_path, cv2.IMREAD_COLOR)
    if bgr.shape[1::-1] != tuple(frame.color_size):
        raise CaptureError(
            f"{frame.color_path}: image is {bgr.shape[1]}x{bgr.shape[0]} but the capture says "
            f"{frame.color_size[0]}x{frame.color_size[1]}"
        )
    if size is not None and tuple(size) != bgr.shape[1::-1]:
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def load_depth(capture: Capture, frame: Frame, size: tuple[int, int] | None = None) -> np.ndarray:
    """Depth in metres as float32 (h, w), 0 where invalid, resized (nearest) to ``size`` (w, h)."""
    if frame.depth_path is None:
        raise CaptureError(f"frame {frame.name} has no depth image")
    raw = _imread(frame.depth_path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2:
        raise CaptureError(f"{frame.depth_path}: depth must be a single-channel image, got {raw.shape}")
    valid = np.ones(raw.shape, dtype=bool)
    for bad in capture.depth_invalid:
        valid &= raw != bad
    depth = np.where(valid, raw.astype(np.float32) * np.float32(capture.depth_scale), np.float32(0))
    depth[~np.isfinite(depth)] = 0
    if size is not None and tuple(size) != depth.shape[::-1]:
        depth = cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)
    return depth


def depth_intrinsics(frame: Frame, size: tuple[int, int]) -> np.ndarray:
    """Intrinsics of the depth image of ``frame`` resized to ``size`` (w, h)."""
    K = frame.depth_K if frame.depth_K is not None else frame.K
    src = frame.depth_size if frame.depth_size is not None else frame.color_size
    return scale_intrinsics(K, src, size)


def working_size(frame: Frame, max_width: int) -> tuple[int, int]:
    """Largest size no wider than ``max_width`` with the aspect ratio of the depth (or colour) image."""
    w, h = frame.depth_size or frame.color_size
    if w <= max_width:
        return (w, h)
    return (max_width, max(1, round(h * max_width / w)))


def load_color_for_depth(frame: Frame, size: tuple[int, int]) -> np.ndarray:
    """Colour as uint8 RGB (h, w, 3) warped into the depth camera's pixels at ``size`` (w, h).

    Colour and depth cameras share a centre in the formats read here (ScanNet exports and
    7-Scenes register them that way), so the warp is the homography K_depth K_color^-1; where
    the two intrinsics are equal it is a plain resize.
    """
    bgr = _imread(frame.color_path, cv2.IMREAD_COLOR)
    if tuple(size) != bgr.shape[1::-1]:
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    K_color = scale_intrinsics(frame.K, frame.color_size, size)
    H = depth_intrinsics(frame, size) @ np.linalg.inv(K_color)
    if not np.allclose(H, np.eye(3), atol=1e-4):
        bgr = cv2.warpPerspective(bgr, H, tuple(size), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
