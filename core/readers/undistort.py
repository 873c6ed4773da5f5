"""Lens distortion: readers undistort images once, into the cache, so a Capture is always pinhole.

A distorted frame gets colour (bilinear) and depth (nearest) images remapped to the ideal pinhole
camera with the *same* K and size (``cv2.initUndistortRectifyMap`` with ``newCameraMatrix=K``):
the capture's intrinsics stay the ones in the file, pixels that fall outside the source are black
(colour) or 0 = no depth. Two lens models are supported, as OpenCV defines them:

- ``"opencv"``: Brown-Conrady, coefficients ``[k1, k2, p1, p2(, k3(, k4, k5, k6))]`` as in
  ``cv2.undistort`` (k4..k6 being the rational model's denominator);
- ``"fisheye"``: ``cv2.fisheye``'s equidistant model, ``[k1, k2, k3, k4]``.

Anything else is refused by the reader with the parameter named. Where the files live:
:mod:`core.readers.cache`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..capture import Frame
from ..errors import CaptureError
from ..imageio import read_image
from .cache import derived_path, write_image


@dataclass(frozen=True)
class Distortion:
    model: str  # "opencv" or "fisheye"
    coefficients: tuple[float, ...]

    @property
    def is_identity(self) -> bool:
        return not any(self.coefficients)

    def describe(self) -> str:
        return f"{self.model} {list(self.coefficients)}"


def _maps(K: np.ndarray, size: tuple[int, int], dist: Distortion):
    D = np.asarray(dist.coefficients, dtype=np.float64)
    if dist.model == "opencv":
        return cv2.initUndistortRectifyMap(K, D, None, K, size, cv2.CV_32FC1)
    if dist.model == "fisheye":
        return cv2.fisheye.initUndistortRectifyMap(K, D.reshape(4, 1), np.eye(3), K, size,
                                                   cv2.CV_32FC1)
    raise CaptureError(f"unsupported lens model {dist.model!r}")


class Undistorter:
    """Undistorts frames into ``cache``, computing each remap once per (K, size, distortion)."""

    def __init__(self, cache: Path):
        self.cache = cache
        self._map_cache: dict = {}

    def _remap(self, source: Path, K: np.ndarray, size: tuple[int, int], dist: Distortion,
               kind: str, interpolation: int) -> Path:
        params = f"{dist.model}|{dist.coefficients}|{K.round(9).tolist()}|{size}|{interpolation}"
        if kind == "depth":
            suffix = source.suffix.lower() if source.suffix.lower() in (".png", ".tif", ".tiff") \
                else ".tiff"
        else:
            suffix = ".jpg" if source.suffix.lower() in (".jpg", ".jpeg") else ".png"
        out = derived_path(self.cache, f"undistorted-{kind}", source, suffix, params)
        if out.is_file():
            return out
        image = read_image(source)
        if image.shape[1::-1] != tuple(size):
            raise CaptureError(
                f"{source}: image is {image.shape[1]}x{image.shape[0]} but the capture says "
                f"{size[0]}x{size[1]}")
        key = (K.round(9).tobytes(), tuple(size), dist)
        if key not in self._map_cache:
            self._map_cache[key] = _maps(K, size, dist)
        mx, my = self._map_cache[key]
        undistorted = cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0)
        write_image(out, undistorted, [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix == ".jpg" else None)
        return out

    def frame(self, frame: Frame, dist: Distortion | None) -> Frame:
        """``frame`` with its colour (and depth) images replaced by undistorted copies."""
        if dist is None or dist.is_identity:
            return frame
        color = self._remap(frame.color_path, frame.K, frame.color_size, dist, "color",
                            cv2.INTER_LINEAR)
        depth = frame.depth_path
        if depth is not None:
            depth = self._remap(depth, frame.depth_K, frame.depth_size, dist, "depth",
                                cv2.INTER_NEAREST)
        return replace(frame, color_path=color, depth_path=depth)
