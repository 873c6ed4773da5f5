"""The capture's own depth images, and colour brought into the depth camera's pixels."""

from __future__ import annotations

import cv2
import numpy as np

from ..capture import Capture, Frame, scale_intrinsics
from ..errors import CaptureError
from ..imageio import read_image


def load_depth(capture: Capture, frame: Frame, size: tuple[int, int] | None = None,
               min_confidence: int = 0) -> np.ndarray:
    """Depth in metres as float32 (h, w), 0 where invalid or less confident than
    ``min_confidence`` (see :func:`drop_low_confidence`), resized (nearest) to ``size`` (w, h)."""
    if frame.depth_path is None:
        raise CaptureError(f"frame {frame.name} has no depth image")
    raw = read_image(frame.depth_path, cv2.IMREAD_UNCHANGED, "depth image")
    if raw.ndim != 2:
        raise CaptureError(
            f"{frame.depth_path}: depth must be a single-channel image, got {raw.shape}")
    check_depth_image(frame, raw)
    valid = np.ones(raw.shape, dtype=bool)
    for bad in capture.depth_invalid:
        valid &= raw != bad
    depth = np.where(valid, raw.astype(np.float32) * np.float32(capture.depth_scale), np.float32(0))
    depth[~np.isfinite(depth)] = 0
    check_depth_range(frame, depth, capture.depth_scale)
    drop_low_confidence(capture, frame, depth, min_confidence)
    if size is not None and tuple(size) != depth.shape[::-1]:
        depth = cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)
    return depth


def drop_low_confidence(capture: Capture, frame: Frame, depth: np.ndarray,
                        min_confidence: int) -> None:
    """Zero, in place, the depth whose confidence level (0 low, 1 medium, 2 high: ARKit's) is
    below ``min_confidence``; frames without a confidence map keep all their depth."""
    if min_confidence <= 0 or frame.confidence_path is None:
        return
    raw = read_image(frame.confidence_path, cv2.IMREAD_UNCHANGED, "confidence map")
    raw = raw[..., 0] if raw.ndim == 3 else raw
    if raw.shape != depth.shape:
        raw = cv2.resize(raw, depth.shape[::-1], interpolation=cv2.INTER_NEAREST)
    level = np.searchsorted(np.asarray(capture.confidence_levels), raw, side="right") - 1
    depth[level < min_confidence] = 0


PLAUSIBLE_DEPTH_M = (0.02, 100.0)  # a room's median depth lies well inside this


def check_aspect(path, size: tuple[int, int], expected: tuple[int, int] | None, what: str) -> None:
    """Refuse an image whose aspect ratio differs from the one its intrinsics are for: stretched
    to fit, it would be fused with the wrong K."""
    if expected is None or not expected[0] or not expected[1]:
        return
    ratio, want = size[0] / size[1], expected[0] / expected[1]
    if abs(ratio / want - 1) > 0.01:
        raise CaptureError(
            f"{path}: {what} is {size[0]}x{size[1]} (aspect {ratio:.3f}) but the capture's "
            f"intrinsics are for {expected[0]}x{expected[1]} (aspect {want:.3f}); export it at "
            "the camera's resolution")


def check_depth_image(frame: Frame, raw: np.ndarray) -> None:
    """Depth must be 16-bit or float, with the aspect its intrinsics are for."""
    if raw.dtype in (np.uint8, np.int8):
        raise CaptureError(
            f"{frame.depth_path}: 8-bit depth image (frame {frame.name}); depth must be 16-bit "
            "(millimetres) or float: an 8-bit image is a picture of depth, not depth")
    expected = frame.depth_size if frame.depth_size is not None else frame.color_size
    check_aspect(frame.depth_path, raw.shape[::-1], expected, "depth image")


def check_depth_range(frame: Frame, depth: np.ndarray, scale: float) -> None:
    """Refuse depth whose median is far outside a room's (a wrong depth scale or unit)."""
    valid = depth[depth > 0]
    if valid.size < 16:
        return
    median = float(np.median(valid))
    low, high = PLAUSIBLE_DEPTH_M
    if not low <= median <= high:
        raise CaptureError(
            f"{frame.depth_path}: median depth {median:.4g} m (frame {frame.name}, depth scale "
            f"{scale:g} m per unit) is implausible for a room ({low:g} to {high:g} m); check the "
            "depth unit")


def depth_intrinsics(frame: Frame, size: tuple[int, int]) -> np.ndarray:
    """Intrinsics of the depth image of ``frame`` resized to ``size`` (w, h)."""
    K = frame.depth_K if frame.depth_K is not None else frame.K
    src = frame.depth_size if frame.depth_size is not None else frame.color_size
    return scale_intrinsics(K, src, size)


def load_color_for_depth(frame: Frame, size: tuple[int, int]) -> np.ndarray:
    """Colour as uint8 RGB (h, w, 3) warped into the depth camera's pixels at ``size`` (w, h).

    Colour and depth cameras share a centre in the formats read here (ScanNet exports and
    7-Scenes register them that way), so the warp is the homography K_depth K_color^-1; where
    the two intrinsics are equal it is a plain resize.
    """
    bgr = read_image(frame.color_path, cv2.IMREAD_COLOR)
    check_aspect(frame.color_path, bgr.shape[1::-1], frame.color_size, "colour image")
    if tuple(size) != bgr.shape[1::-1]:
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    K_color = scale_intrinsics(frame.K, frame.color_size, size)
    H = depth_intrinsics(frame, size) @ np.linalg.inv(K_color)
    if not np.allclose(H, np.eye(3), atol=1e-4):
        bgr = cv2.warpPerspective(bgr, H, tuple(size), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def load_depth_in_color(capture: Capture, frame: Frame, size: tuple[int, int]) -> np.ndarray:
    """Sensor depth (metres, 0 invalid) brought into the colour camera's pixels at ``size``
    (w, h): the homography K_color K_depth^-1 (shared centre, as :func:`load_color_for_depth`
    assumes), nearest neighbour, so scores of colour-based depth compare the same rays when the
    two intrinsics differ (``--color-intrinsics``); a plain resize where they are equal."""
    depth = load_depth(capture, frame, size)
    K_color = scale_intrinsics(frame.K, frame.color_size, size)
    H = K_color @ np.linalg.inv(depth_intrinsics(frame, size))
    if np.allclose(H, np.eye(3), atol=1e-4):
        return depth
    return cv2.warpPerspective(depth, H, tuple(size), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
