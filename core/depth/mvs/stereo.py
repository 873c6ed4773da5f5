"""Multi-view stereo over a capture's keyframes: sweep, aggregate, refine, check consistency."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import torch
import torch.nn.functional as F

from ...errors import MemoryBudgetError
from ...runtime import torch_threads
from .consistency import consistent_views
from .filters import guided_filter, local_std
from .neighbours import select_sources
from .params import MVSParams
from .refine import fine_hypotheses, subbin_minimum, winner_take_all
from .sweep import choose_chunk, cost_volume, inverse_depth_bins

ProgressFn = Callable[[float, str], None]


@dataclass
class StereoResult:
    depths: np.ndarray  # (R, H, W) float32 metres, 0 where masked: what fusion gets
    raw: np.ndarray  # (R, H, W) float32 winner-take-all depth before any mask
    confident: np.ndarray  # (R, H, W) bool, photometric confidence alone
    mask: np.ndarray  # (R, H, W) bool, photometric and geometric: depths > 0 exactly here
    sources: list[np.ndarray]  # per keyframe, the frame indices it was matched against
    seconds: dict = field(default_factory=dict)


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 luma in [0, 1] of an RGB image (float [0, 1] or uint8)."""
    rgb = np.asarray(rgb, np.float32)
    if rgb.max(initial=0) > 1.0:
        rgb = rgb / 255.0
    return (rgb @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.float32)


def check_memory(n_images: int, n_refs: int, size: tuple[int, int], params: MVSParams,
                 budget: int) -> int:
    """Depth bins per chunk that keep the images, the results and one sweep under ``budget``."""
    w, h = size
    held = 4 * h * w * n_images + 10 * h * w * n_refs  # grey images; depth, raw, two masks
    if held >= budget:
        raise MemoryBudgetError(
            f"multi-view stereo holds {n_images} images and {n_refs} depth maps of {w}x{h} "
            f"({held / 2**30:.2f} GiB), over the {budget / 2**30:.2f} GiB budget; lower "
            "--mvs-width or --max-keyframes")
    return choose_chunk(h, w, params, budget - held)


def _pool(x: torch.Tensor, k: int) -> torch.Tensor:
    """(..., H // k, W // k) block means of ``x`` (..., H, W)."""
    shape = x.shape
    y = F.avg_pool2d(x.reshape(-1, 1, shape[-2], shape[-1]), k)
    return y.reshape(shape[:-2] + y.shape[-2:])


def _pooled_K(K: torch.Tensor, k: int) -> torch.Tensor:
    """Intrinsics (..., 3, 3) of images pooled in k x k blocks (block j's centre is full-size
    pixel k j + (k - 1) / 2)."""
    S = torch.tensor([1.0 / k, 1.0 / k, 1.0], dtype=K.dtype, device=K.device)
    out = K * S[:, None]
    out[..., :2, 2] -= (k - 1) / (2.0 * k)
    return out


def sweep_keyframe(ref: int, srcs: np.ndarray, images: Mapping[int, np.ndarray], Ks: np.ndarray,
                   poses: np.ndarray, params: MVSParams, chunk: int, dev: torch.device):
    """:class:`~core.depth.mvs.refine.DepthEstimate` of frame ``ref`` against frames ``srcs``: the
    sweep over all bins, then (``params.fine_bins`` > 0) a second sweep of per-pixel hypotheses
    around the first estimate, whose parabola gives the depth. With ``coarse_scale`` k > 1 the
    first sweep runs on k x k pooled images (k^2 fewer pixels, and k times wider windows: more
    texture for a plain wall) and only the second at full size, over +-``fine_span`` coarse bins.
    ``fine2_rounds`` narrower full-size sweeps (``fine2_bins`` > 0) each re-centre on the previous
    depth: per-pixel hypotheses, so the windows follow the surface found so far; their windows
    (``fine2_ncc_radius``, ``fine2_guide_radius``) are small, so that a crease's depth does not
    smear, while the photometric confidence stays the first full-size sweep's."""
    t = lambda a, dt=torch.float64: torch.as_tensor(np.asarray(a), dtype=dt, device=dev)
    grey = t(images[ref], torch.float32)
    src = t(np.stack([images[s] for s in srcs]), torch.float32)
    rel = t(np.linalg.inv(poses[srcs]) @ poses[ref])
    K_ref, K_src = t(Ks[ref]), t(Ks[srcs])
    inv_bins = t(inverse_depth_bins(params), torch.float32)
    k = params.coarse_scale if params.fine_bins >= 3 else 1
    c_grey, c_src, c_Kr, c_Ks = grey, src, K_ref, K_src
    if k > 1:
        c_grey, c_src, c_Kr, c_Ks = _pool(grey, k), _pool(src, k), _pooled_K(K_ref, k), \
            _pooled_K(K_src, k)
    radius = max(1, round(params.guide_radius / k))  # the same window on the scene
    c_ncc = params.coarse_ncc_radius if k > 1 and params.coarse_ncc_radius else params.ncc_radius
    cost = cost_volume(c_grey, c_src, c_Kr, c_Ks, rel, inv_bins[:, None], c_ncc, chunk,
                       lambda c: guided_filter(c, c_grey, radius, params.guide_eps))
    est = winner_take_all(cost, inv_bins, c_grey, params)
    del cost
    if params.fine_bins < 3:
        return est
    coarse_step = float(inv_bins[1] - inv_bins[0])
    depth0 = est.depth
    if k > 1:
        depth0 = 1.0 / F.interpolate((1.0 / est.depth)[None, None], size=grey.shape,
                                     mode="bilinear", align_corners=False)[0, 0]
    span = params.fine_span if k > 1 else 1.0
    hyp, step = fine_hypotheses(depth0, coarse_step, params.fine_bins, span)
    f_ncc = params.fine_ncc_radius or params.ncc_radius
    f_guide = params.fine_guide_radius or params.guide_radius
    cost = cost_volume(grey, src, K_ref, K_src, rel, hyp, f_ncc, chunk,
                       lambda c: guided_filter(c, grey, f_guide, params.guide_eps))
    _, c1, inv, interior = subbin_minimum(cost, hyp[0].reshape(depth0.shape), step)
    f2_ncc = params.fine2_ncc_radius or f_ncc
    f2_guide = params.fine2_guide_radius or f_guide
    for _ in range(params.fine2_rounds if params.fine2_bins >= 3 else 0):
        inv = inv.clamp_min(1.0 / params.max_depth)
        hyp, step = fine_hypotheses(1.0 / inv, coarse_step, params.fine2_bins, params.fine2_span)
        cost = cost_volume(grey, src, K_ref, K_src, rel, hyp, f2_ncc, chunk,
                           lambda c: guided_filter(c, grey, f2_guide, params.guide_eps))
        _, _, inv2, inner = subbin_minimum(cost, hyp[0].reshape(depth0.shape), step)
        inv = torch.where(inner[0], inv2, inv)  # the cost bound below stays the first sweep's
    est.depth = 1.0 / inv.clamp_min(1.0 / params.max_depth)
    if k > 1:  # the coarse confidence, and the full-size match must agree with it
        up = F.interpolate(est.confident[None, None].float(), size=grey.shape,
                           mode="nearest")[0, 0] > 0.5
        texture = local_std(grey, params.ncc_radius)
        est.confident = (up & interior[0] & (c1[0] < params.max_cost)
                         & (texture > params.min_texture))
        est.cost = c1[0]
        est.margin = F.interpolate(est.margin[None, None], size=grey.shape, mode="nearest")[0, 0]
    return est


def stereo_depths(grey: Callable[[int], np.ndarray], Ks: np.ndarray, poses: np.ndarray,
                  size: tuple[int, int], refs, params: MVSParams | None = None,
                  device: str | None = None, progress: ProgressFn | None = None,
                  names: list[str] | None = None) -> StereoResult:
    """Depth of frames ``refs`` (indices into the F frames) at ``size`` (w, h).

    ``grey(i)`` loads frame i as (h, w) float32 in [0, 1]; ``Ks`` (F, 3, 3) are the intrinsics
    at ``size``, ``poses`` (F, 4, 4) camera-to-world. Sources are chosen among all F frames; only
    the keyframes and their sources are loaded, after the memory estimate. A keyframe with no
    usable source gets no depth; one with no neighbouring keyframe keeps its photometric mask.
    """
    p = (params or MVSParams()).check()
    dev = torch.device(device or "cpu")
    refs = np.asarray(refs, int)
    names = names or [str(r) for r in refs]
    w, h = size
    sources = select_sources(refs, Ks, poses, size, p)
    needed = sorted(set(refs.tolist()).union(*[s.tolist() for s in sources]))
    budget = p.memory_budget_bytes
    if budget is None:
        from ...runtime import default_memory_budget

        budget = default_memory_budget()
    chunk = check_memory(len(needed), len(refs), size, p, budget)
    t_load = time.perf_counter()
    images = {i: grey(i) for i in needed}
    t_load = time.perf_counter() - t_load
    with torch_threads(p.cpu_threads, dev):
        result = _stereo(images, Ks, poses, size, refs, sources, p, chunk, dev, progress, names)
    result.seconds.update(load_images=t_load, images=len(images))
    return result


def _stereo(images, Ks, poses, size, refs, sources, p: MVSParams, chunk: int, dev, progress,
            names) -> StereoResult:
    w, h = size
    R = len(refs)
    raw = np.zeros((R, h, w), np.float32)
    confident = np.zeros((R, h, w), bool)
    t0, c0 = time.perf_counter(), time.process_time()
    for i, (ref, srcs) in enumerate(zip(refs, sources)):  # one keyframe's sweep per step
        if len(srcs):
            est = sweep_keyframe(ref, srcs, images, Ks, poses, p, chunk, dev)
            raw[i], confident[i] = est.depth.cpu().numpy(), est.confident.cpu().numpy()
        if progress is not None:
            progress(0.9 * (i + 1) / R, f"multi-view stereo {i + 1}/{R} ({names[i]})")
    t1 = time.perf_counter()
    mask = geometric_mask(np.where(confident, raw, 0), Ks[refs], poses[refs], size, p, dev)
    mask &= confident
    t2, c2 = time.perf_counter(), time.process_time()
    if progress is not None:
        progress(1.0, "multi-view stereo done")
    return StereoResult(np.where(mask, raw, 0).astype(np.float32), raw, confident, mask, sources,
                        {"sweep": t1 - t0, "consistency": t2 - t1,
                         "sweep_per_keyframe": (t1 - t0) / max(R, 1),
                         # CPU seconds of this process: less disturbed by other jobs than wall time
                         "cpu_per_keyframe": (c2 - c0) / max(R, 1),
                         "per_keyframe": (t2 - t0) / max(R, 1), "size": [w, h],
                         "kept_fraction": float(mask.mean()) if mask.size else 0.0})


def geometric_mask(depths: np.ndarray, Ks: np.ndarray, poses: np.ndarray, size: tuple[int, int],
                   params: MVSParams, dev: torch.device) -> np.ndarray:
    """(R, H, W) bool: depth confirmed by at least ``consistency_min`` neighbouring keyframes."""
    R = len(depths)
    near = select_sources(np.arange(R), Ks, poses, size,
                          replace(params, n_sources=params.consistency_views, min_baseline=0.0))
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64, device=dev)
    out = depths > 0
    for i, nb in enumerate(near):  # one keyframe per step, vectorised over its neighbours
        if len(nb) == 0:
            continue
        count = consistent_views(t(depths[i]), t(Ks[i]), t(poses[i]), t(depths[nb]), t(Ks[nb]),
                                 t(poses[nb]), params.consistency_pixels,
                                 params.consistency_rel_depth)
        out[i] &= count.cpu().numpy() >= min(params.consistency_min, len(nb))
    return out
