"""Mean-shift clustering of per-vertex embeddings (docs/METHOD.md, Online), in torch.

Flat kernel (the mean of the points within ``bandwidth``), as in scikit-learn's MeanShift, made
cheap enough to run every few keyframes:

1. **Support**: the points are binned on a grid of ``bandwidth * support_cell`` cells; each
   occupied cell becomes one weighted point at the mean of its members (embeddings of one plane
   are compact, so 50k vertices become a few thousand cells). Shifts are weighted means over
   these cells: at most ``support_cell * sqrt(3) / 2`` bandwidths from the exact flat kernel.
2. **Seeds**: the means of the occupied ``bandwidth``-cells (scikit-learn's ``bin_seeding``) with
   at least ``min_bin`` points; the ``max_seeds`` most populated when there are more.
3. **Shift**: all seeds at once until no seed moves more than ``tol * bandwidth`` or after
   ``iterations`` (a converged seed stops). A seed's window is summed over the support in the
   ``3^C`` ``bandwidth``-cells around it only (support sorted by cell key, ``searchsorted`` ranges,
   ``np.bincount`` sums in float64): the same flat kernel as a dense ``(S, B)`` distance matrix
   at a few percent of its cost (docs/METHOD.md, Speed (#21)).
4. **Modes**: converged seeds in order of how many points their window holds; a seed within
   ``bandwidth`` of a stronger kept mode is dropped (the only Python loop, over seeds: hundreds).
5. **Assign**: every point to its nearest mode (chunked ``torch.cdist``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class MeanShiftParams:
    bandwidth: float = 0.25  # the paper's (docs/METHOD.md, Online)
    support_cell: float = 0.25  # support cell edge, in bandwidths
    min_bin: int = 5  # seed bins with fewer points are not seeds
    max_seeds: int = 512
    iterations: int = 30
    tol: float = 1e-3  # in bandwidths


def _bin_means(x: torch.Tensor, cell: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean (B, C) and count (B,) of the points in each occupied grid cell of edge ``cell``."""
    q = torch.floor(x / cell).to(torch.int64)
    q -= q.min(0).values
    span = q.max(0).values + 1
    key = torch.zeros(len(x), dtype=torch.int64)
    for c in range(x.shape[1]):  # over embedding channels (3), not points
        key = key * span[c] + q[:, c]
    _, inv, counts = torch.unique(key, return_inverse=True, return_counts=True)
    sums = torch.zeros((len(counts), x.shape[1]), dtype=x.dtype).index_add_(0, inv, x)
    return sums / counts[:, None].to(x.dtype), counts


def _sq_dist(a: torch.Tensor, b: torch.Tensor, b_sq: torch.Tensor) -> torch.Tensor:
    """(A, B) squared distances: one addmm (faster than ``torch.cdist`` at these sizes)."""
    return torch.addmm(b_sq[None, :], a, b.T, alpha=-2.0).add_((a * a).sum(1, keepdim=True))


def _cell_keys(cells: np.ndarray, lo: np.ndarray, span: np.ndarray) -> np.ndarray:
    """Row-major linear keys (N,) of integer grid cells (N, C) in a box from ``lo`` of ``span``."""
    key = np.zeros(len(cells), np.int64)
    for c in range(cells.shape[1]):  # over embedding channels (3), not points
        key = key * span[c] + (cells[:, c] - lo[c])
    return key


class _Windows:
    """Flat-kernel window sums over the support, from the support cells near each query only.

    The support is sorted by the key of its ``bandwidth`` grid cell (the edge widened by 1e-4 so
    that a point within ``bandwidth`` is never two cells away); a query's candidates are the
    support in the 3^C cells around its own (along the last channel three cells are one key range,
    so 3^(C-1) ``searchsorted`` ranges), and the window test is exact on them. A query costs its
    neighbourhood (a few percent of the support), not a row of the whole (S, B) matrix. Sums are
    accumulated in float64 (``np.bincount``)."""

    def __init__(self, support: np.ndarray, weight: np.ndarray, bandwidth: float):
        self.bandwidth = bandwidth
        self.cell = bandwidth * (1.0 + 1e-4)
        q = np.floor(support / self.cell).astype(np.int64)
        self.lo, self.hi = q.min(0) - 1, q.max(0) + 1
        self.span = self.hi - self.lo + 1
        key = _cell_keys(q, self.lo, self.span)
        order = np.argsort(key, kind="stable")
        self.keys = key[order]
        self.support = np.ascontiguousarray(support[order].T)  # (C, B), in key order
        self.weight = np.asarray(weight, np.float64)[order]
        self.weighted = self.support * self.weight  # (C, B) float64: weight x position
        dims = support.shape[1]
        stride = np.cumprod(np.concatenate([[1], self.span[1:][::-1]]))[::-1]
        offsets = np.array(list(itertools.product((-1, 0, 1), repeat=dims - 1)), np.int64)
        self.delta = (offsets.reshape(3 ** (dims - 1), dims - 1) * stride[: dims - 1]).sum(1)

    def __call__(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mass (Q,), weighted sum (C, Q)), float64, of the support inside each query's window."""
        q = np.clip(np.floor(queries / self.cell).astype(np.int64), self.lo, self.hi)
        base = (_cell_keys(q, self.lo, self.span)[:, None] + self.delta).ravel()
        start = np.searchsorted(self.keys, base - 1, "left")
        n = np.searchsorted(self.keys, base + 1, "right") - start
        per_query = n.reshape(len(queries), -1).sum(1)
        query = np.repeat(np.arange(len(queries)), per_query)
        pos = np.arange(len(query)) - np.repeat(np.cumsum(n) - n - start, n)
        d2 = np.zeros(len(query), queries.dtype)
        for c in range(queries.shape[1]):  # over embedding channels (3)
            d2 += np.square(np.repeat(queries[:, c], per_query) - self.support[c][pos])
        inside = np.flatnonzero(d2 < self.bandwidth * self.bandwidth)
        query, pos = query[inside], pos[inside]
        mass = np.bincount(query, self.weight[pos], len(queries))
        total = np.stack([np.bincount(query, wc[pos], len(queries)) for wc in self.weighted])
        return mass, total


def _shift(seeds: torch.Tensor, support: torch.Tensor, weight: torch.Tensor, bandwidth: float,
           iterations: int, tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat-kernel mean-shift of ``seeds``; returns the modes and their window weights. Seeds
    that have converged (moved less than ``tol`` bandwidths) stop being shifted."""
    seeds = seeds.numpy().copy()
    windows = _Windows(support.numpy(), weight.numpy(), bandwidth)
    active = np.arange(len(seeds))
    for _ in range(iterations):
        s = seeds[active]
        mass, total = windows(s)
        new = np.where(mass[:, None] > 0, (total / np.maximum(mass, 1e-12)).T, s).astype(s.dtype)
        seeds[active] = new
        active = active[np.linalg.norm(new - s, axis=1) >= tol * bandwidth]
        if len(active) == 0:
            break
    mass = windows(seeds)[0].astype(np.float32)
    return torch.from_numpy(seeds), torch.from_numpy(mass)


def _suppress(modes: torch.Tensor, mass: torch.Tensor, bandwidth: float) -> torch.Tensor:
    """Modes kept after dropping those within ``bandwidth`` of a stronger kept one."""
    order = torch.argsort(-mass, stable=True)
    modes = modes[order]
    near = (torch.cdist(modes, modes) < bandwidth).numpy()
    keep = np.ones(len(modes), dtype=bool)
    for i in range(len(modes)):  # over seeds (<= max_seeds), in order of strength
        if keep[i]:
            near_i = near[i].copy()
            near_i[: i + 1] = False
            keep &= ~near_i
    return modes[torch.from_numpy(keep)]


def nearest(points: torch.Tensor, centres: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    """Index (N,) of the nearest of ``centres`` (M, C) for each of ``points`` (N, C)."""
    out = torch.empty(len(points), dtype=torch.int64)
    centres_sq = (centres * centres).sum(1)
    for s in range(0, len(points), chunk):
        out[s:s + chunk] = _sq_dist(points[s:s + chunk], centres, centres_sq).argmin(1)
    return out


def mean_shift(embeddings, params: MeanShiftParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Cluster ``embeddings`` (N, C): ``(labels (N,) int64 0..M-1, modes (M, C) float32)``.

    Modes are numbered by window weight (0 = the densest). Empty input gives no modes.
    """
    p = params or MeanShiftParams()
    e = np.asarray(embeddings, np.float32)
    cols = e.shape[-1] if e.ndim > 1 else 1
    x = torch.as_tensor(e.reshape(len(e), -1) if e.size else e.reshape(0, cols))
    if len(x) == 0:
        return np.zeros(0, np.int64), np.zeros((0, x.shape[1]), np.float32)
    with torch.inference_mode():
        support, weight = _bin_means(x, p.bandwidth * p.support_cell)
        seeds, counts = _bin_means(x, p.bandwidth)
        strong = counts >= min(p.min_bin, int(counts.max()))
        seeds, counts = seeds[strong], counts[strong]
        if len(seeds) > p.max_seeds:
            seeds = seeds[torch.argsort(-counts, stable=True)[: p.max_seeds]]
        modes, mass = _shift(seeds, support, weight.to(x.dtype), p.bandwidth, p.iterations, p.tol)
        modes = _suppress(modes, mass, p.bandwidth)
        labels = nearest(x, modes)
    return labels.numpy(), modes.numpy()
