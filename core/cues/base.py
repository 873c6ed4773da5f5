"""The one interface of the 2-D plane cue providers (docs/METHOD.md, Cues).

A provider maps one keyframe at the cue (working) resolution -- colour ``(H, W, 3)`` float in
[0, 1], depth ``(H, W)`` metres (0 = invalid) and its 3x3 intrinsics ``K`` -- to :class:`PlaneCues`:

- ``planar_prob`` (H, W) float32 in [0, 1]: how likely each pixel lies on a plane;
- ``embedding`` (H, W, D) float32: per-pixel plane embedding; pixels of one plane instance in this
  image get (nearly) the same embedding, pixels of different instances embeddings at least
  ``t_e`` = 0.9 apart (the MLP's pull threshold);
- ``normals`` (H, W, 3) float32: camera-frame unit normals from the depth (smoothed), facing the
  camera; zero where there is none;
- ``valid`` (H, W) bool: pixels with depth and a normal (the only ones the MLP may sample);
- ``segments`` (H, W) int32 or None: the 2-D plane segments behind the embedding (-1 = none),
  for inspection and tests.

The cue resolution is 256x192 by default (the paper's output resolution); :func:`resize_inputs`
brings a keyframe to it. Providers are called as ``provider(color, depth, K, index=i)``; ``index``
is the keyframe's position in the sequence (the oracle uses it to find its mask; others ignore it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from ..capture import scale_intrinsics

CUE_SIZE = (256, 192)  # (w, h), the paper's output resolution
EMBEDDING_SEPARATION = 0.9  # t_e: different instances' pixel embeddings are at least this far apart


@dataclass
class PlaneCues:
    planar_prob: np.ndarray  # (H, W) float32 0..1
    embedding: np.ndarray  # (H, W, D) float32
    normals: np.ndarray  # (H, W, 3) float32 camera-frame unit normals (0 where invalid)
    valid: np.ndarray  # (H, W) bool
    segments: np.ndarray | None = None  # (H, W) int32, -1 = no segment

    @property
    def shape(self) -> tuple[int, int]:
        return self.planar_prob.shape

    @property
    def dim(self) -> int:
        return int(self.embedding.shape[-1])

    def check(self) -> PlaneCues:
        h, w = self.planar_prob.shape
        if self.embedding.ndim != 3 or self.embedding.shape[:2] != (h, w):
            raise ValueError(f"embedding must be ({h}, {w}, D), got {self.embedding.shape}")
        if self.normals.shape != (h, w, 3):
            raise ValueError(f"normals must be ({h}, {w}, 3), got {self.normals.shape}")
        if self.valid.shape != (h, w):
            raise ValueError(f"valid must be ({h}, {w}), got {self.valid.shape}")
        return self


@runtime_checkable
class CueProvider(Protocol):
    """``provider(color, depth, K, index=None) -> PlaneCues`` at the resolution it is given."""

    name: str
    embedding_dim: int

    def __call__(self, color: np.ndarray, depth: np.ndarray, K: np.ndarray,
                 index: int | None = None) -> PlaneCues: ...


def check_inputs(color: np.ndarray, depth: np.ndarray, K: np.ndarray):
    """Validate and convert one keyframe's inputs: (color float32, depth float32, K float64)."""
    color = np.asarray(color)
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    if color.shape != depth.shape + (3,):
        raise ValueError(
            f"colour must be {depth.shape + (3,)} to match the depth, got {color.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be 3x3, got {K.shape}")
    if color.dtype == np.uint8:
        color = color.astype(np.float32) / 255.0
    depth = depth.astype(np.float32)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    return color.astype(np.float32), depth, K


def resize_inputs(color: np.ndarray, depth: np.ndarray, K: np.ndarray,
                  size: tuple[int, int] | None = CUE_SIZE):
    """One keyframe at the cue resolution ``size`` (w, h): colour (area), depth (nearest), K.

    ``size=None`` keeps the input resolution. The aspect ratio is the caller's business: pass
    :func:`core.imageio.fit_width` of the input to keep it.
    """
    color, depth, K = check_inputs(color, depth, K)
    h, w = depth.shape
    if size is None or tuple(size) == (w, h):
        return color, depth, K
    size = (int(size[0]), int(size[1]))
    color = cv2.resize(color, size, interpolation=cv2.INTER_AREA)
    depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
    return np.clip(color, 0, 1), depth, scale_intrinsics(K, (w, h), size)


def lattice_codes(n: int, dim: int = 3, spacing: float = 1.0) -> np.ndarray:
    """``n`` deterministic, well-separated codes: points of the integer lattice scaled by
    ``spacing`` (pairwise distance >= ``spacing`` >= t_e), centred on the origin, filled in
    order of distance from the centre so that few codes stay compact. (n, dim) float32."""
    if n <= 0:
        return np.zeros((0, dim), np.float32)
    m = 1
    while m ** dim < n:
        m += 1
    axes = np.meshgrid(*([np.arange(m, dtype=np.float64) - (m - 1) / 2] * dim), indexing="ij")
    grid = np.stack([a.ravel() for a in axes], axis=1)
    order = np.lexsort((*grid.T[::-1], (grid ** 2).sum(1)))
    return (grid[order[:n]] * spacing).astype(np.float32)
