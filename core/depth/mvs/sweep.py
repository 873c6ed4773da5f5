"""The plane-sweep cost volume: windowed NCC between a keyframe and its warped source views."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ...errors import MemoryBudgetError
from .filters import box_filter, normalize_local
from .params import MVSParams

# Grey variance floor (std 0.001, a quarter of an 8-bit level): flat windows get NCC ~ 0.
NCC_EPS = 1e-6


def inverse_depth_bins(params: MVSParams) -> np.ndarray:
    """(D,) inverse depths from near to far, evenly spaced."""
    return np.linspace(1.0 / params.min_depth, 1.0 / params.max_depth, params.n_bins,
                       dtype=np.float32)


def sweep_bytes(h: int, w: int, n_bins: int, n_sources: int, chunk: int) -> int:
    """Peak bytes of one keyframe's sweep: the images, the cost volume and its aggregated copy,
    and per chunk of depth bins ~10 float32 maps per source and bin (sampling grid, warped image,
    its box filters, the sort) plus ~6 per bin for the guided filter."""
    px = 4 * h * w
    return px * (n_sources + 2 + 2 * n_bins) + px * chunk * (10 * n_sources + 6) + 16 * 2**20


def choose_chunk(h: int, w: int, params: MVSParams, budget: int) -> int:
    """The most depth bins per chunk, up to ``params.max_chunk_bins``, that fit ``budget`` bytes;
    MemoryBudgetError when none does."""
    S, D = params.n_sources, params.n_bins
    for chunk in (D, 32, 16, 8, 4, 2, 1):
        if chunk <= min(D, params.max_chunk_bins) and sweep_bytes(h, w, D, S, chunk) <= budget:
            return chunk
    need = sweep_bytes(h, w, D, S, 1)
    raise MemoryBudgetError(
        f"multi-view stereo at {w}x{h} with {D} depth bins and {S} source views needs "
        f"{need / 2**30:.2f} GiB, over the {budget / 2**30:.2f} GiB budget; lower --mvs-width "
        "or raise --memory-budget-gib")


def pixel_rays(K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(3, H*W) rays K^-1 [u, v, 1] of the pixel centres (integer coordinates), K's dtype."""
    v, u = torch.meshgrid(torch.arange(h, dtype=K.dtype, device=K.device),
                          torch.arange(w, dtype=K.dtype, device=K.device), indexing="ij")
    pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])
    return torch.linalg.inv(K) @ pix


def cost_volume(ref: torch.Tensor, srcs: torch.Tensor, K_ref: torch.Tensor, K_srcs: torch.Tensor,
                ref_to_src: torch.Tensor, inv_depths: torch.Tensor, radius: int, chunk: int,
                aggregate=None) -> torch.Tensor:
    """(D, H, W) matching cost 1 - NCC of grey ``ref`` (H, W) against ``srcs`` (S, H, W) warped
    to the hypotheses ``inv_depths``: (D, 1) inverse depths of fronto-parallel planes (the
    sweep), or (D, H*W) per-pixel inverse depths (the refinement around a first estimate); over
    (2r+1)^2 windows.

    Each image is normalised once (:func:`normalize_local`), so a window's NCC is one box filter
    of a product; a source that does not see the point samples 0 (NCC 0, cost 1). Per source the
    cost is truncated at 1 before the mean over sources, so an occluded source costs no more than
    one that sees nothing. ``ref_to_src`` (S, 4, 4) maps reference camera coordinates to each
    source's; ``aggregate`` (a function of a (Dc, H, W) cost chunk) runs on each chunk.
    """
    S, h, w = srcs.shape
    ref_n = normalize_local(ref, radius, NCC_EPS)
    src_n = normalize_local(srcs, radius, NCC_EPS)[:, None]  # (S, 1, H, W)
    rays = pixel_rays(K_ref, h, w)  # (3, HW)
    # Source pixel of a reference pixel at depth d: (A + b / d) up to scale, with the grid's
    # [-1, 1] normalisation folded into the x and y rows.
    norm = torch.tensor([2.0 / (w - 1), 2.0 / (h - 1), 1.0], dtype=K_ref.dtype, device=ref.device)
    A = (norm[:, None] * (K_srcs @ ref_to_src[:, :3, :3] @ rays)).float()[:, :, None]  # (S,3,1,HW)
    b = (norm[:, None] * (K_srcs @ ref_to_src[:, :3, 3:])).float()[:, :, None]  # (S, 3, 1, 1)
    out = torch.empty((len(inv_depths), h, w), dtype=torch.float32, device=ref.device)
    for lo in range(0, len(inv_depths), chunk):  # chunks of depth bins bound the memory
        inv = inv_depths[lo:lo + chunk]  # (Dc, 1) or (Dc, HW)
        n = len(inv)
        # Behind the source camera (z <= 0): a tiny z throws the sample far outside (samples 0).
        rz = torch.addcmul(A[:, 2], b[:, 2], inv).clamp_min_(1e-6).reciprocal_()  # (S, Dc, HW)
        uv = torch.empty((2,) + rz.shape, dtype=rz.dtype, device=rz.device)
        torch.addcmul(A[:, 0], b[:, 0], inv, out=uv[0]).mul_(rz).sub_(1.0)
        torch.addcmul(A[:, 1], b[:, 1], inv, out=uv[1]).mul_(rz).sub_(1.0)
        del rz
        grid = uv.permute(1, 2, 3, 0).reshape(S, n * h, w, 2)  # a view: no interleaving copy
        warped = F.grid_sample(src_n, grid, mode="bilinear", padding_mode="zeros",
                               align_corners=True)
        del grid, uv
        ncc = box_filter(warped.reshape(S, n, h, w).mul_(ref_n), radius).clamp_(0.0, 1.0)
        del warped
        cost = 1.0 - ncc.mean(0)
        del ncc
        out[lo:lo + n] = cost if aggregate is None else aggregate(cost)
    return out
