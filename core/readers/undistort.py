"""Lens distortion: readers undistort images once, into the cache, so a Capture is always pinhole.

A distorted frame gets colour (bilinear) and depth (nearest) images remapped to an ideal pinhole
camera of the same size; pixels that fall outside the source are black (colour) or 0 = no depth.
For Brown-Conrady lenses that camera has the *same* K (``newCameraMatrix=K``): the capture's
intrinsics stay the ones in the file. A fisheye lens sees much wider than a pinhole with its K,
so keeping K would crop the field of view: its pinhole gets a new K (:func:`fisheye_pinhole_K`)
whose image edges, through the principal point, see what the fisheye's edges see; the corners
beyond the fisheye's circle are black. Two lens models are supported, as OpenCV defines them:

- ``"opencv"``: Brown-Conrady, coefficients ``[k1, k2, p1, p2(, k3(, k4, k5, k6))]`` as in
  ``cv2.undistort`` (k4..k6 being the rational model's denominator);
- ``"fisheye"``: ``cv2.fisheye``'s equidistant model, ``[k1, k2, k3, k4]``;
- ``"metashape"``: Metashape's frame model ``[b2, k1, k2, k3, k4, p1, p2]`` (r^8 term, skew,
  its own P1/P2 order), remapped by :mod:`core.readers.metashape_lens`.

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
    model: str  # "opencv", "fisheye" or "metashape"
    coefficients: tuple[float, ...]

    @property
    def is_identity(self) -> bool:
        """True for a lens that is already pinhole; a fisheye never is (zero coefficients are
        still the equidistant projection)."""
        return self.model != "fisheye" and not any(self.coefficients)

    def describe(self) -> str:
        return f"{self.model} {list(self.coefficients)}"


def fisheye_pinhole_K(K: np.ndarray, D, size: tuple[int, int], where: str = "") -> np.ndarray:
    """The pinhole K (same image size) that keeps a fisheye's horizontal and vertical field of
    view: the rays of the outer edges of the fisheye image through its principal point land on
    the outer edges of the pinhole image (OpenCV pixel centres: edges at -0.5 and w - 0.5)."""
    w, h = size
    cx, cy = K[0, 2], K[1, 2]
    edges = np.array([[[-0.5, cy], [w - 0.5, cy], [cx, -0.5], [cx, h - 0.5]]], np.float64)
    D = np.asarray(D, np.float64).reshape(4, 1)
    rays = cv2.fisheye.undistortPoints(edges, K, D).reshape(4, 2)
    back = cv2.fisheye.distortPoints(rays[None], K, D).reshape(4, 2)
    (xl, _), (xr, _), (_, yt), (_, yb) = rays
    if (not np.isfinite(rays).all() or np.abs(back - edges[0]).max() > 0.05
            or not (xl < 0 < xr and yt < 0 < yb)):
        raise CaptureError(f"{where}: this fisheye sees 180 degrees or more across the image "
                           "(or its coefficients do not invert), which no pinhole image can "
                           "hold; crop or undistort the images first")
    fx, fy = w / (xr - xl), h / (yb - yt)
    return np.array([[fx, 0.0, -0.5 - fx * xl], [0.0, fy, -0.5 - fy * yt], [0.0, 0.0, 1.0]])


def pinhole_K(K: np.ndarray, size: tuple[int, int], dist: Distortion, where: str = ""
              ) -> np.ndarray:
    """The intrinsics of the undistorted image: K itself, or for a fisheye the wider K that
    keeps its field of view."""
    if dist.model == "fisheye":
        return fisheye_pinhole_K(K, dist.coefficients, size, where)
    return K


def _maps(K: np.ndarray, size: tuple[int, int], dist: Distortion, new_K: np.ndarray):
    D = np.asarray(dist.coefficients, dtype=np.float64)
    if dist.model == "opencv":
        return cv2.initUndistortRectifyMap(K, D, None, new_K, size, cv2.CV_32FC1)
    if dist.model == "fisheye":
        return cv2.fisheye.initUndistortRectifyMap(K, D.reshape(4, 1), np.eye(3), new_K, size,
                                                   cv2.CV_32FC1)
    if dist.model == "metashape":  # skew is in the coefficients, so new_K is K itself
        from .metashape_lens import metashape_maps

        return metashape_maps(K, size, dist.coefficients)
    raise CaptureError(f"unsupported lens model {dist.model!r}")


class Undistorter:
    """Undistorts frames into ``cache``, computing each remap once per (K, size, distortion)."""

    def __init__(self, cache: Path):
        self.cache = cache
        self._map_cache: dict = {}

    def _remap(self, source: Path, K: np.ndarray, size: tuple[int, int], dist: Distortion,
               kind: str, interpolation: int, new_K: np.ndarray) -> Path:
        params = (f"{dist.model}|{dist.coefficients}|{K.round(9).tolist()}|{size}|{interpolation}"
                  f"|{new_K.round(9).tolist()}")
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
            self._map_cache[key] = _maps(K, size, dist, new_K)
        mx, my = self._map_cache[key]
        undistorted = cv2.remap(image, mx, my, interpolation, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0)
        write_image(out, undistorted, [cv2.IMWRITE_JPEG_QUALITY, 95] if suffix == ".jpg" else None)
        return out

    def frame(self, frame: Frame, dist: Distortion | None) -> Frame:
        """``frame`` with its colour (and depth) images replaced by undistorted copies, and its
        intrinsics by theirs (:func:`pinhole_K`)."""
        if dist is None or dist.is_identity:
            return frame
        K = pinhole_K(frame.K, frame.color_size, dist, f"frame {frame.name}")
        color = self._remap(frame.color_path, frame.K, frame.color_size, dist, "color",
                            cv2.INTER_LINEAR, K)
        depth, depth_K = frame.depth_path, frame.depth_K
        if depth is not None:
            depth_K = pinhole_K(frame.depth_K, frame.depth_size, dist, f"frame {frame.name}")
            depth = self._remap(depth, frame.depth_K, frame.depth_size, dist, "depth",
                                cv2.INTER_NEAREST, depth_K)
        return replace(frame, color_path=color, depth_path=depth, K=K, depth_K=depth_K)
