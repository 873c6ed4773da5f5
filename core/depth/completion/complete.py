"""Planar completion of a capture's stereo keyframe depth (docs/METHOD.md, Depth).

Per keyframe: colour-only segments (:mod:`.segments`), planes of each segment's confident stereo
pixels (:mod:`.planes`), the unconfident pixels filled from them (:mod:`.fill`); then across
keyframes every fill is checked against the neighbouring keyframes (:mod:`.views`), and a plane
whose fill mostly fails there is dropped whole. A surface with no confident pixel in any
keyframe stays empty.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ...errors import MemoryBudgetError
from ...runtime import torch_threads
from .fill import fill_keyframe
from .params import COMPLETED, NONE, SOURCE_NAMES, STEREO, CompletionParams
from .planes import fit_segment_planes
from .segments import colour_segments
from .views import check_fills


@dataclass
class CompletionResult:
    depths: np.ndarray  # (R, H, W) float32: stereo where confident, plane fills, 0 elsewhere
    source: np.ndarray  # (R, H, W) uint8: NONE, STEREO or COMPLETED
    seconds: dict = field(default_factory=dict)


def source_counts(source: np.ndarray) -> dict:
    """{"none": n, "stereo": n, "completed": n} pixel counts of a source map."""
    return {name: int((source == code).sum()) for code, name in SOURCE_NAMES.items()}


def plane_fills(color: np.ndarray, depth: np.ndarray, K: np.ndarray,
                depth_range: tuple[float, float], params: CompletionParams,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One keyframe's (fill depth, fill plane id) before the multi-view checks."""
    seg = colour_segments(color, K, params)
    n_seg = int(seg.max()) + 1
    todo = np.bincount(seg[depth <= 0], minlength=n_seg) >= params.min_unconfident
    conf = np.flatnonzero((depth > 0) & todo[seg])
    w = depth.shape[1]
    planes = fit_segment_planes(seg.ravel()[conf], (conf % w).astype(float),
                                (conf // w).astype(float), depth.ravel()[conf].astype(float),
                                n_seg, params, rng)
    return fill_keyframe(depth, seg, planes, conf, K, depth_range, params)


BYTES_PER_PIXEL = 18  # fills, plane ids, completed and output depth, source


def complete_depths(depths: np.ndarray, color: Callable[[int], np.ndarray], Ks: np.ndarray,
                    poses: np.ndarray, neighbours: list[np.ndarray],
                    depth_range: tuple[float, float], params: CompletionParams | None = None,
                    device: str = "cpu", progress: Callable[[float, str], None] | None = None,
                    memory_budget_bytes: int | None = None) -> CompletionResult:
    """Complete the confident stereo ``depths`` (R, H, W; 0 = none) of R keyframes; ``color(i)``
    loads keyframe i's (H, W, 3) colour; ``neighbours[i]`` are the keyframes that check i."""
    p = params or CompletionParams()
    rng = np.random.default_rng(p.seed)
    R = len(depths)
    need = BYTES_PER_PIXEL * depths.size
    if memory_budget_bytes is not None and need > memory_budget_bytes:
        raise MemoryBudgetError(
            f"planar completion of {R} keyframes of {depths.shape[2]}x{depths.shape[1]} needs "
            f"{need / 2**30:.2f} GiB, over the {memory_budget_bytes / 2**30:.2f} GiB budget; "
            "lower --max-keyframes or --mvs-width, or use --depth-completion off")
    t0, c0 = time.perf_counter(), time.process_time()
    fills = np.zeros_like(depths, dtype=np.float32)
    owner = np.full(depths.shape, -1, np.int32)
    for i in range(R):  # one keyframe per step
        fills[i], owner[i] = plane_fills(color(i), depths[i], Ks[i], depth_range, p, rng)
        if progress is not None:
            progress((i + 1) / (2 * R), f"planar completion {i + 1}/{R}")
    t1 = time.perf_counter()
    completed = np.where(depths > 0, depths, fills).astype(np.float32)
    dev = torch.device(device)
    with torch_threads(1, dev):  # small ops: one thread is faster on a shared machine
        for i, nb in enumerate(neighbours):
            has = fills[i] > 0
            if not has.any():
                continue
            ok = check_fills(i, nb, completed, depths, Ks, poses, p, dev) if len(nb) else \
                np.zeros(has.shape, bool)
            fills[i] = np.where(ok & has, fills[i], 0)
            fills[i] = drop_weak_planes(fills[i], owner[i], has, p.min_kept_share)
    t2, c2 = time.perf_counter(), time.process_time()
    out = np.where(depths > 0, depths, fills).astype(np.float32)
    source = np.full(depths.shape, NONE, np.uint8)
    source[fills > 0] = COMPLETED
    source[depths > 0] = STEREO
    return CompletionResult(out, source, {"fill": t1 - t0, "checks": t2 - t1,
                                          "per_keyframe": (t2 - t0) / max(R, 1),
                                          # CPU seconds: less disturbed by other jobs than wall
                                          "cpu_per_keyframe": (c2 - c0) / max(R, 1)})


def drop_weak_planes(fill: np.ndarray, owner: np.ndarray, filled: np.ndarray,
                     min_share: float) -> np.ndarray:
    """``fill`` without the planes of which fewer than ``min_share`` of the ``filled`` pixels
    survived the checks."""
    if not filled.any():
        return fill
    n = int(owner.max()) + 1
    before = np.bincount(owner[filled], minlength=n)
    after = np.bincount(owner[filled & (fill > 0)], minlength=n)
    weak = after < min_share * np.maximum(before, 1)
    return np.where((owner >= 0) & weak[np.maximum(owner, 0)], 0, fill).astype(np.float32)
