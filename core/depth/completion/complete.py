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
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch

from ...errors import MemoryBudgetError
from ...runtime import torch_threads
from .fill import fill_keyframe
from .params import COMPLETED, NONE, SOURCE_NAMES, STEREO, CompletionParams
from .planes import SegmentPlanes, fit_segment_planes
from .segments import colour_segments
from .views import check_fills, splat_depth


@dataclass
class CompletionResult:
    depths: np.ndarray  # (R, H, W) float32: stereo where confident, plane fills, 0 elsewhere
    source: np.ndarray  # (R, H, W) uint8: NONE, STEREO or COMPLETED
    seconds: dict = field(default_factory=dict)


def source_counts(source: np.ndarray) -> dict:
    """{"none": n, "stereo": n, "completed": n} pixel counts of a source map."""
    return {name: int((source == code).sum()) for code, name in SOURCE_NAMES.items()}


def plane_fills(seg: np.ndarray, depth: np.ndarray, K: np.ndarray,
                depth_range: tuple[float, float], params: CompletionParams,
                rng: np.random.Generator, snap: bool = False) -> tuple:
    """One keyframe's (fill depth, fill plane id) before the multi-view checks, from its colour
    segments ``seg`` and the depth ``depth`` supporting the planes (0 where none); with
    ``snap`` also the supporting depth moved onto its planes (:func:`snapped`) and the (H, W)
    mask of the supporting pixels dropped as off-plane (:func:`off_plane`), which the fill
    covers as if they had no depth."""
    n_seg = int(seg.max()) + 1
    todo = np.bincount(seg[depth <= 0], minlength=n_seg) >= params.min_unconfident
    if params.planes_in_every_segment:
        todo[:] = True
    conf = np.flatnonzero((depth > 0) & todo[seg])
    w = depth.shape[1]
    planes = fit_segment_planes(seg.ravel()[conf], (conf % w).astype(float),
                                (conf // w).astype(float), depth.ravel()[conf].astype(float),
                                n_seg, params, rng)
    dropped = np.zeros(depth.shape, bool)
    if params.drop_off_plane_share > 0:
        out = off_plane(seg.ravel()[conf], planes.point_plane, n_seg,
                        params.drop_off_plane_share)
        dropped.ravel()[conf[out]] = True
        conf, planes = conf[~out], replace(planes, point_plane=planes.point_plane[~out])
        depth = np.where(dropped, 0, depth)
    fill, owner = fill_keyframe(depth, seg, planes, conf, K, depth_range, params)
    if not snap:
        return fill, owner
    return fill, owner, snapped(planes, conf, depth.shape), dropped


def off_plane(seg: np.ndarray, point_plane: np.ndarray, n_seg: int, share: float) -> np.ndarray:
    """(N,) True for the supporting pixels (segment ``seg``, plane ``point_plane``, -1 none)
    that are inliers of no plane of a segment whose planes hold at least ``share`` of its
    supporting pixels: in a segment its planes explain, such depth is stereo error (mostly the
    matching window's smear across a depth edge or crease), not another surface."""
    inliers = np.bincount(seg, weights=point_plane >= 0, minlength=n_seg)
    explained = inliers >= share * np.maximum(np.bincount(seg, minlength=n_seg), 1)
    return (point_plane < 0) & explained[seg]


def snapped(planes: SegmentPlanes, conf: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) each supporting pixel's depth on the plane it is an inlier of (0 elsewhere)."""
    out = np.zeros(shape[0] * shape[1], np.float32)
    on = planes.point_plane >= 0
    pix, q = conf[on], planes.coeffs[planes.point_plane[on]]
    inv = q[:, 0] * (pix % shape[1]) + q[:, 1] * (pix // shape[1]) + q[:, 2]
    out[pix] = np.where(inv > 0, 1.0 / np.maximum(inv, 1e-9), 0)
    return out.reshape(shape)


def checked(fills: np.ndarray, owner: np.ndarray, completed: np.ndarray, stereo: np.ndarray,
            Ks: np.ndarray, poses: np.ndarray, neighbours: list[np.ndarray],
            p: CompletionParams, dev: torch.device) -> np.ndarray:
    """``fills`` (R, H, W) with every pixel that fails the multi-view checks against the
    neighbours' ``completed`` depth (and their ``stereo``, for free space) set to 0, and the
    planes that keep under ``min_kept_share`` of their fill dropped."""
    out = fills.copy()
    for i, nb in enumerate(neighbours):
        has = fills[i] > 0
        if not has.any():
            continue
        depth = np.where(completed[i] > 0, completed[i], fills[i])
        ok = check_fills(i, nb, depth, completed, stereo, Ks, poses, p, dev, has) if len(nb) \
            else np.zeros(has.shape, bool)
        out[i] = np.where(ok & has, fills[i], 0)
        out[i] = drop_weak_planes(out[i], owner[i], has, p.min_kept_share)
    return out


BYTES_PER_PIXEL = 30  # segments, fills, plane ids, completed, splat and output depth, source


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
    depths = depths.copy() if p.snap_stereo or p.drop_off_plane_share > 0 else depths
    segs = np.zeros(depths.shape, np.int32)
    fills = np.zeros_like(depths, dtype=np.float32)
    owner = np.full(depths.shape, -1, np.int32)
    def segment(i: int) -> np.ndarray:
        return colour_segments(color(i), Ks[i], p)

    # The next keyframe's colour segments (no random numbers: the same in any order) in a second
    # thread while this one's planes are fitted; OpenCV, SLIC and numpy release the GIL.
    pool = ThreadPoolExecutor(1) if p.segments_in_thread and R > 1 else None
    ahead = pool.submit(segment, 0) if pool is not None else None
    try:
        for i in range(R):  # one keyframe per step
            segs[i] = ahead.result() if ahead is not None else segment(i)
            if pool is not None and i + 1 < R:
                ahead = pool.submit(segment, i + 1)
            fills[i], owner[i], on_plane, dropped = plane_fills(segs[i], depths[i], Ks[i],
                                                                depth_range, p, rng, True)
            if p.snap_stereo:  # stereo pixels that are plane inliers take the plane's depth
                depths[i] = np.where(on_plane > 0, on_plane, depths[i])
            depths[i][dropped] = 0  # off-plane stereo: filled (and checked) like a hole
            if progress is not None:
                progress((i + 1) / (2 * R), f"planar completion {i + 1}/{R}")
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    t1 = time.perf_counter()
    dev = torch.device(device)
    with torch_threads(1, dev):  # small ops: one thread is faster on a shared machine
        completed = np.where(depths > 0, depths, fills).astype(np.float32)
        fills = checked(fills, owner, completed, depths, Ks, poses, neighbours, p, dev)
        for _ in range(p.propagate_rounds):
            fills = propagate(segs, depths, fills, Ks, poses, neighbours, depth_range, p, dev,
                              rng)
    t2, c2 = time.perf_counter(), time.process_time()
    out = np.where(depths > 0, depths, fills).astype(np.float32)
    source = np.full(depths.shape, NONE, np.uint8)
    source[fills > 0] = COMPLETED
    source[depths > 0] = STEREO
    return CompletionResult(out, source, {"fill": t1 - t0, "checks": t2 - t1,
                                          "per_keyframe": (t2 - t0) / max(R, 1),
                                          # CPU seconds: less disturbed by other jobs than wall
                                          "cpu_per_keyframe": (c2 - c0) / max(R, 1)})


def propagate(segs, stereo, fills, Ks, poses, neighbours, depth_range, p: CompletionParams,
              dev, rng) -> np.ndarray:
    """One fuse -> fill round: each keyframe's still-empty pixels get, as plane support, the
    checked depth (stereo and fills) of its neighbouring keyframes seen from it; its segments'
    planes are fitted again on that and its own stereo, and the new fills (and the neighbours'
    depth itself) pass the same checks. A surface no keyframe has depth on stays empty."""
    completed = np.where(stereo > 0, stereo, fills).astype(np.float32)
    new = np.zeros_like(fills)
    owner = np.full(fills.shape, -1, np.int32)
    for i, nb in enumerate(neighbours):  # one keyframe per step
        if not len(nb):
            continue
        empty = completed[i] <= 0
        seen = np.where(empty, splat_depth(completed[nb], Ks[nb], poses[nb], Ks[i], poses[i],
                                           empty.shape), 0)
        seen = behind_removed(seen, completed[i], p.free_space_rel)
        support = np.where(stereo[i] > 0, stereo[i], seen)
        fill, own, on_plane, _ = plane_fills(segs[i], support, Ks[i], depth_range, p, rng,
                                             True)
        # The neighbours' depth lands on rounded pixels: on a plane, the plane's depth there;
        # off every plane it is kept only with propagate_keep_seen.
        seen = np.where(on_plane > 0, on_plane, seen if p.propagate_keep_seen else 0)
        new[i] = np.where(empty, np.where(seen > 0, seen, fill), 0)
        owner[i] = np.where(new[i] > 0, own, -1)
    new = checked(new, owner, completed, stereo, Ks, poses, neighbours, p, dev)
    return np.where(fills > 0, fills, new).astype(np.float32)


def behind_removed(seen: np.ndarray, own: np.ndarray, rel: float, radius: int = 2) -> np.ndarray:
    """``seen`` (depth forward-projected from other views) without the pixels that lie more than
    ``rel`` behind the nearest depth (``seen`` or ``own``) within ``radius`` pixels: a forward
    projection leaves gaps in a near surface through which the surface behind it shows."""
    both = np.where(own > 0, own, seen)
    near = cv2.erode(np.where(both > 0, both, 1e30).astype(np.float32),
                     np.ones((2 * radius + 1, 2 * radius + 1), np.uint8))
    return np.where(seen <= near * (1.0 + rel), seen, 0).astype(np.float32)


def drop_weak_planes(fill: np.ndarray, owner: np.ndarray, filled: np.ndarray,
                     min_share: float) -> np.ndarray:
    """``fill`` without the planes of which fewer than ``min_share`` of the ``filled`` pixels
    survived the checks."""
    if not filled.any():
        return fill
    n = int(owner.max()) + 1
    if n <= 0:
        return fill
    owned = owner >= 0
    before = np.bincount(owner[filled & owned], minlength=n)
    after = np.bincount(owner[filled & owned & (fill > 0)], minlength=n)
    weak = after < min_share * np.maximum(before, 1)
    return np.where((owner >= 0) & weak[np.maximum(owner, 0)], 0, fill).astype(np.float32)
