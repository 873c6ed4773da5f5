"""From a cost volume to depth: winner-take-all, sub-bin parabola fit, photometric confidence."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .filters import local_std
from .params import MVSParams

MARGIN_BINS = 2  # the runner-up minimum is searched outside +-2 bins of the winner


@dataclass
class DepthEstimate:
    depth: torch.Tensor  # (H, W) metres
    cost: torch.Tensor  # (H, W) aggregated 1 - NCC at the minimum
    margin: torch.Tensor  # (H, W) runner-up cost minus the minimum
    confident: torch.Tensor  # (H, W) bool, photometric confidence


def subbin_minimum(cost: torch.Tensor, inv0, step: float):
    """Per pixel, the bin of least cost and the inverse depth of the parabola's vertex through it
    and its two neighbours (hypothesis k has inverse depth ``inv0 + k * step``; ``inv0`` a scalar
    or (H, W)): ((1, H, W) bin, (1, H, W) cost, (H, W) inverse depth, (1, H, W) interior)."""
    D = cost.shape[0]
    c1, idx = cost.min(0, keepdim=True)  # (1, H, W) each; the first minimum, as argmin
    c0 = cost.gather(0, (idx - 1).clamp_min(0))
    c2 = cost.gather(0, (idx + 1).clamp_max(D - 1))
    curv = c0 - 2 * c1 + c2
    interior = (idx > 0) & (idx < D - 1)
    off = torch.where(interior & (curv > 1e-6), 0.5 * (c0 - c2) / curv.clamp_min(1e-6),
                      torch.zeros_like(c1)).clamp(-0.5, 0.5)
    return idx, c1, (inv0 + (idx + off)[0] * step), interior


def winner_take_all(cost: torch.Tensor, inv_bins: torch.Tensor, ref: torch.Tensor,
                    params: MVSParams) -> DepthEstimate:
    """Depth at each pixel's cost minimum over the sweep's ``inv_bins`` (D,) (evenly spaced),
    refined by a parabola in inverse depth, with the photometric confidence."""
    D = cost.shape[0]
    step = float(inv_bins[1] - inv_bins[0])
    idx, c1, inv, interior = subbin_minimum(cost, float(inv_bins[0]), step)
    bins = torch.arange(D, device=cost.device)[:, None, None]
    near = (bins - idx).abs() <= MARGIN_BINS
    runner_up = cost.masked_fill(near, float("inf")).amin(0, keepdim=True)
    margin = runner_up - c1
    texture = local_std(ref, params.ncc_radius)
    confident = (interior[0] & (c1[0] < params.max_cost) & (margin[0] > params.min_margin)
                 & (texture > params.min_texture))
    return DepthEstimate(1.0 / inv, c1[0], margin[0], confident)


def fine_hypotheses(depth: torch.Tensor, coarse_step: float, n: int,
                    span: float = 1.0) -> tuple[torch.Tensor, float]:
    """(n, H*W) per-pixel inverse depths spanning +-``span`` coarse bins around ``depth``
    (H, W), and their step: the refinement sweep's hypotheses."""
    step = 2.0 * span * coarse_step / (n - 1)
    inv0 = (1.0 / depth).reshape(1, -1) - span * coarse_step
    return inv0 + step * torch.arange(n, device=depth.device, dtype=depth.dtype)[:, None], step
