"""Oracle cues from ground-truth plane instance masks (the benchmark's upper bound).

The synthetic generator writes ``gt/instances/frame-NNNNNN.png`` (uint16, plane id + 1 per pixel,
0 = non-planar or nothing). Each plane id gets one :func:`core.cues.base.lattice_codes` code (the
same in every frame, so these embeddings are also consistent across views), non-planar pixels one
more code of their own; planar probability is 1 on planes and 0 elsewhere; normals come from the
depth as for every provider. Only the 2-D cues are oracle: depth, fusion, the MLP and the
grouping stay the method's own (the paper's ground-truth-label rows put the labels into RANSAC
instead; docs/METHOD.md, Cues).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np

from ..errors import CaptureError
from ..imageio import read_image
from .base import PlaneCues, check_inputs, lattice_codes
from .normals import normals_from_depth

MaskSource = Callable[[int], np.ndarray]


def read_instance_mask(path: Path) -> np.ndarray:
    """(H, W) int64 plane ids (-1 = none) from a uint16 ``plane id + 1`` PNG."""
    raw = read_image(path, cv2.IMREAD_UNCHANGED, "ground-truth instance mask")
    if raw.ndim != 2:
        raise CaptureError(f"{path}: not a single-channel instance mask")
    return raw.astype(np.int64) - 1


class OracleCues:
    """``OracleCues(masks)``: ``masks[index]`` (a sequence) or ``masks(index)`` (a callable) gives
    keyframe ``index``'s (H, W) plane ids (-1 = none), at any resolution (resized, nearest)."""

    name = "oracle"
    embedding_dim = 3

    def __init__(self, masks: Sequence[np.ndarray] | MaskSource, max_planes: int = 4096,
                 normal_window: int = 7, normal_step: int = 3):
        self._masks = masks
        self.normal_window = normal_window
        self.normal_step = normal_step
        self.codes = lattice_codes(max_planes + 1, self.embedding_dim)  # last one: non-planar

    @classmethod
    def from_folder(cls, folder: str | Path, frame_names: Sequence[str], **kw) -> OracleCues:
        """Masks ``folder/<name>.png`` in keyframe order; ``frame_names`` is read when a mask is
        needed, so a list that grows as keyframes arrive (the online mode) works."""
        folder = Path(folder)
        return cls(lambda i: read_instance_mask(folder / f"{frame_names[i]}.png"), **kw)

    @classmethod
    def from_scene(cls, root: str | Path, frame_names: Sequence[str], **kw) -> OracleCues:
        """Masks ``root/gt/instances/<name>.png`` of a synthetic scene folder."""
        return cls.from_folder(Path(root) / "gt" / "instances", frame_names, **kw)

    def mask(self, index: int, shape: tuple[int, int]) -> np.ndarray:
        m = self._masks(index) if callable(self._masks) else self._masks[index]
        m = np.asarray(m)
        if m.ndim != 2:
            raise ValueError(f"instance mask {index} must be (H, W), got {m.shape}")
        if m.shape != shape:
            m = cv2.resize(m.astype(np.int32), shape[::-1], interpolation=cv2.INTER_NEAREST)
        return m.astype(np.int64)

    def __call__(self, color, depth, K, index: int | None = None) -> PlaneCues:
        if index is None:
            raise ValueError(
                "the oracle provider needs the keyframe index (provider(..., index=i))")
        color, depth, K = check_inputs(color, depth, K)
        ids = self.mask(index, depth.shape)
        if ids.max(initial=-1) >= len(self.codes) - 1:
            raise ValueError(f"plane id {int(ids.max())} exceeds the oracle's "
                             f"max_planes={len(self.codes) - 1}")
        normals, nvalid = normals_from_depth(depth, K, self.normal_window, self.normal_step)
        planar = ids >= 0
        emb = self.codes[np.where(planar, ids, len(self.codes) - 1)]
        has_depth = depth > 0
        return PlaneCues(planar_prob=(planar & has_depth).astype(np.float32),
                         embedding=emb.astype(np.float32), normals=normals,
                         valid=nvalid & has_depth,
                         segments=np.where(planar & has_depth, ids, -1).astype(np.int32))
