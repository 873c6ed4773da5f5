"""The per-scene MLP that distils per-pixel plane cues into 3-D embeddings.

Parameters and why they differ from the paper's: docs/METHOD.md, Embeddings.

Model (the paper's): ``phi(p) = MLP(gamma(p))`` with ``gamma`` the harmonic encoding of the world
point ``p``: ``sin`` and ``cos`` of ``p * omega_0 * 2^k`` for ``k < n_frequencies``,
``omega_0 = 0.1`` (24 frequencies: 3 x 24 x 2 = 144 dims), then
Linear(144,128)-ReLU-Linear(128,128)-ReLU-Linear(128,3). Adam, lr 0.01. ``MLPParams`` keeps the
paper's 24 frequencies; the product's default (core/config.py) is 12. (With 24, the top
frequencies, ``0.1 * 2^23`` rad/m, are far above anything float32 world coordinates resolve;
they act as fixed pseudo-random features.)

Loss (:func:`push_pull_loss`): for pixel pairs ``(i, j)`` of the *same* keyframe, ``i != j``, a pair
is *pull* if ``||x_i - x_j|| < t_e = 0.9`` (per-pixel cue embeddings) and ``n_i . n_j > t_n = 0.8``
(camera-frame normals), else *push*; loss = mean over pull pairs of ``||e_i - e_j||`` + mean over
push pairs of ``relu(t_p - ||e_i - e_j||)``, ``t_p = 1.0``, the means over all pairs of all frames
of the iteration. Pixels: 400 drawn uniformly at random per frame per iteration among the frame's
pixels with depth in (0, 3 m] and a normal.

Pairs (``pairs_per_pixel`` A, default 32): each pixel is paired with the frame's first A pixels
(the pixels are drawn at random, so these are a random subset), so each pair is a uniform draw
among the frame's pairs and the two means estimate the all-pairs means, over (F, 400, 32) instead
of (F, 400, 400) tensors (:func:`anchor_push_pull_loss`); ``pairs_per_pixel=0`` is the paper's
all pairs (:func:`push_pull_loss`). Why: docs/METHOD.md, Embeddings.

Batching: the pixels of all frames of one iteration go through the MLP in one forward pass
``(F*400, 144)``; with all pairs, pair masks and distances are ``(F, 400, 400)`` tensors
(``torch.cdist`` on the cue embeddings, ``bmm`` on the normals, a Gram-matrix distance on the
predictions), with anchors ``(F, 400, A)``. There is no Python loop over frames or pairs inside an
iteration.

Schedules
---------
**Online** (:class:`EmbeddingTrainer` ``add_keyframe`` / ``step``; :func:`fit_online`), the paper's:
one keyframe added to the buffer every 10 iterations (10 iterations per keyframe); the frames of an
iteration are all buffered frames while the buffer has fewer than 50, else the 10 most recent plus
40 drawn at random (without replacement) from the older ones. A 60-keyframe scene is 600
iterations over ~17,600 frame draws (7.1 M pixel evaluations).

**Offline** (:func:`fit_offline`, what the offline pipeline uses): every keyframe is in the buffer
from the start; each of ``offline_iterations`` iterations draws ``offline_frames`` keyframes at
random without replacement (all of them when there are fewer), 400 pixels each, same loss, same
optimiser. Defaults: 100 iterations x 16 frames = 1,600 frame draws (0.64 M pixel evaluations),
~11x fewer than online for 60 keyframes. Why: the literal schedule costs about a minute per
60-keyframe scene on 2 CPU cores, and its late iterations spend most draws on frames fitted long
before; with every frame available from the start a few frames per step cover the scene.

With the paper's loss (``push_mean="all"``) a *coplanar* region that few pixel pairs cover (a
poster on its wall) is pushed off its wall only slowly: the push term is averaged over all push
pairs, most of them satisfied early, so its weight shrinks. ``push_mean="violating"`` (average
over the push pairs still closer than ``t_p``) separates it sooner but inflates the embedding
scale and destroys within-plane compactness, so it is not the default. The measurements behind
the schedule and the loss: docs/METHOD.md, Tuning history.

Threads: the ops are small (~2.5 M elements), so torch's intra-op threads synchronise every few
milliseconds, and when other jobs share the cores two threads wait on each other. The default is
one thread (``num_threads=1``): a bounded cost on a shared machine, and one thread count, so the
same weights wherever it runs.

Memory: each keyframe keeps at most ``pool_per_frame`` (default 16,384) of its valid pixels, drawn
at random once (seeded), in one flat buffer with per-frame offsets.

Determinism: the model is initialised from ``torch.manual_seed(seed)`` inside
``torch.random.fork_rng`` (the global RNG is left alone); all sampling uses one CPU
``torch.Generator`` seeded with ``seed``. Same inputs + same seed + same thread count -> same
weights.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..depth import MAX_DEPTH_M
from ..runtime import torch_threads


@dataclass
class MLPParams:
    # Model (paper).
    n_frequencies: int = 24
    omega0: float = 0.1
    hidden: int = 128
    out_dim: int = 3
    lr: float = 0.01
    # Loss and sampling (paper).
    t_e: float = 0.9
    t_n: float = 0.8
    t_p: float = 1.0
    # "all": the paper's mean over push pairs; "violating": see push_pull_loss
    push_mean: str = "all"
    pixels_per_frame: int = 400
    # Partners per pixel within its frame: the frame's first A pixels (0: all pairs, the
    # paper's); see anchor_push_pull_loss and docs/METHOD.md, Embeddings.
    pairs_per_pixel: int = 32
    max_depth: float = MAX_DEPTH_M
    # Online schedule (paper).
    iterations_per_keyframe: int = 10
    all_frames_below: int = 50
    recent_frames: int = 10
    older_frames: int = 40
    # Offline schedule (ours, see the module docstring).
    offline_iterations: int = 100
    offline_frames: int = 16
    # Engineering.
    pool_per_frame: int | None = 16384
    embed_chunk: int = 65536
    num_threads: int | None = 1  # torch intra-op threads while fitting (None: torch's setting)
    seed: int = 0
    device: str = "cpu"


class HarmonicEncoding(nn.Module):
    """``[sin(p * f_k), cos(p * f_k)]`` with ``f_k = omega0 * 2^k``, ``k < n``:
    (..., 3) -> (..., 6n)."""

    def __init__(self, n_frequencies: int = 24, omega0: float = 0.1):
        super().__init__()
        self.register_buffer("frequencies",
                             omega0 * 2.0 ** torch.arange(n_frequencies, dtype=torch.float32),
                             persistent=False)

    @property
    def out_dim(self) -> int:
        return 6 * int(self.frequencies.numel())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = (x[..., None] * self.frequencies).flatten(-2)
        return torch.cat([z.sin(), z.cos()], dim=-1)


class EmbeddingMLP(nn.Module):
    """``phi(p)``: harmonic encoding -> Linear-ReLU-Linear-ReLU-Linear (144 -> 128 -> 128 -> 3)."""

    def __init__(self, params: MLPParams | None = None):
        super().__init__()
        p = params or MLPParams()
        self.encoding = HarmonicEncoding(p.n_frequencies, p.omega0)
        # In-place ReLUs: no (points, hidden) output buffers to allocate; the same values and
        # gradients (the backward pass tests the output's sign, which is the input's).
        self.net = nn.Sequential(
            nn.Linear(self.encoding.out_dim, p.hidden), nn.ReLU(inplace=True),
            nn.Linear(p.hidden, p.hidden), nn.ReLU(inplace=True),
            nn.Linear(p.hidden, p.out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.net(self.encoding(points))


def pair_masks(x: torch.Tensor, n: torch.Tensor, t_e: float = 0.9, t_n: float = 0.8):
    """(F, P, P) float32 0/1 pull and push masks of the pixel pairs of each frame.

    ``x`` (F, P, D) cue embeddings, ``n`` (F, P, 3) camera-frame normals. Pull: ``||x_i - x_j|| <
    t_e`` and ``n_i . n_j > t_n``; push: every other pair; the diagonal (``i == j``) is neither.
    """
    pull = (torch.cdist(x, x) < t_e).logical_and_(
        torch.bmm(n, n.transpose(1, 2)) > t_n).to(torch.float32)
    pull.diagonal(dim1=1, dim2=2).zero_()
    push = torch.sub(1.0, pull)
    push.diagonal(dim1=1, dim2=2).zero_()
    return pull, push


class _PushPull(torch.autograd.Function):
    """The push/pull loss with its gradient computed analytically in the forward pass.

    With ``d_ij = ||e_i - e_j||`` and ``g_ij = dL/dd_ij = a pull_ij - b push_ij [d_ij < t_p]``
    (``a``, ``b`` one over the pull and push pair counts), the gradient is
    ``dL/de_i = sum_j 2 (g_ij / d_ij) (e_i - e_j)`` (masks and distances are symmetric, so each
    unordered pair appears twice; diagonal terms vanish). Distances come from one ``bmm`` of
    ``[e, |e|^2, 1]`` with ``[-2e, 1, |e|^2]``; the rest is a dozen in-place element-wise passes
    over the (F, P, P) tensor and one more ``bmm`` -- several times faster on a CPU than autograd
    over the same expression (:func:`push_pull_loss_reference`), which dominated an iteration's
    time.
    Coincident embeddings get a bounded gradient (``d`` clamped at 1e-6).
    """

    @staticmethod
    def forward(ctx, e, pull, push, t_p, violating_only=False):
        a = 1.0 / max(float(pull.sum()), 1.0)
        sq = (e * e).sum(-1, keepdim=True)
        one = torch.ones_like(sq)
        lhs = torch.cat([e, sq, one], -1)
        rhs = torch.cat([-2.0 * e, one, sq], -1)
        d = torch.bmm(lhs, rhs.transpose(1, 2)).clamp_(min=0).sqrt_()
        loss = torch.dot(d.view(-1), pull.reshape(-1)) * a
        h = torch.sub(t_p, d).clamp_(min=0)
        if violating_only:  # mean over the push pairs closer than t_p only
            b = 1.0 / max(float(torch.count_nonzero((h > 0).logical_and_(push > 0))), 1.0)
        else:
            b = 1.0 / max(float(push.sum()), 1.0)
        loss = loss + torch.dot(h.view(-1), push.reshape(-1)) * b
        # h <- g / d, in place: sign(hinge) * push * (-b) + a * pull, over max(d, 1e-6)
        h.sign_().mul_(push).mul_(-b).add_(pull, alpha=a).div_(d.clamp_(min=1e-6))
        grad = 2.0 * (h.sum(-1, keepdim=True) * e - torch.bmm(h, e))
        ctx.save_for_backward(grad)
        return loss

    @staticmethod
    def backward(ctx, grad_out):
        (grad,) = ctx.saved_tensors
        return grad_out * grad, None, None, None, None


def push_pull_loss(e: torch.Tensor, pull: torch.Tensor, push: torch.Tensor, t_p: float = 1.0,
                   push_mean: str = "all") -> torch.Tensor:
    """Mean over pull pairs of ``||e_i - e_j||`` + mean over push pairs of
    ``relu(t_p - ||e_i - e_j||)``.

    ``e`` (F, P, C) predictions; ``pull``/``push`` (F, P, P) symmetric masks (bool or 0/1 float,
    as from :func:`pair_masks`). An empty set of pairs contributes 0. Differentiable in ``e``
    (:class:`_PushPull`; :func:`push_pull_loss_reference` is the plain autograd version).
    ``push_mean="all"`` is the paper's mean over all push pairs; ``"violating"`` divides the
    push sum by the number of push pairs still closer than ``t_p`` instead (same sum, same
    gradient direction, a larger weight once most push pairs are satisfied; see MLPParams).
    """
    if push_mean not in ("all", "violating"):
        raise ValueError(f"push_mean must be 'all' or 'violating', got {push_mean!r}")
    return _PushPull.apply(e, pull.to(torch.float32), push.to(torch.float32), float(t_p),
                           push_mean == "violating")


def push_pull_loss_reference(e: torch.Tensor, pull: torch.Tensor, push: torch.Tensor,
                             t_p: float = 1.0) -> torch.Tensor:
    """The same loss written directly with autograd (slower; for tests)."""
    pull, push = pull.bool(), push.bool()
    diff = e[:, :, None, :] - e[:, None, :, :]
    d = (diff.square().sum(-1) + 1e-12).sqrt()
    zero = e.sum() * 0
    n_pull, n_push = pull.sum(), push.sum()
    a = (d * pull).sum() / n_pull if n_pull > 0 else zero
    b = (torch.relu(t_p - d) * push).sum() / n_push if n_push > 0 else zero
    return a + b


def anchor_pair_masks(x: torch.Tensor, n: torch.Tensor, anchors: int, t_e: float = 0.9,
                      t_n: float = 0.8) -> tuple[torch.Tensor, torch.Tensor]:
    """(F, P, A) float32 0/1 pull and push masks of the pairs ``(i, j)``, ``j < A``: every pixel
    of a frame against its first ``A`` pixels (the same test as :func:`pair_masks`; the pixels
    are drawn at random, so the first ``A`` are a random subset). ``i == j`` is neither."""
    xa, na = x[:, :anchors], n[:, :anchors]
    pull = (torch.cdist(x, xa) < t_e).logical_and_(
        torch.bmm(n, na.transpose(1, 2)) > t_n).to(torch.float32)
    push = torch.sub(1.0, pull)
    for m in (pull, push):
        m.diagonal(dim1=1, dim2=2).zero_()
    return pull, push


def anchor_push_pull_loss(e: torch.Tensor, pull: torch.Tensor, push: torch.Tensor,
                          t_p: float = 1.0, push_mean: str = "all") -> torch.Tensor:
    """:func:`push_pull_loss` over the pairs of :func:`anchor_pair_masks`: ``e`` (F, P, C),
    ``pull``/``push`` (F, P, A).

    A pair ``(i, j)`` with ``j < A`` is a uniform draw among a frame's pairs, so the means over
    these pairs estimate the means over all pairs, at ``A / P`` of the cost; distances are one
    ``bmm`` (no gathers), autograd over (F, P, A) tensors."""
    if push_mean not in ("all", "violating"):
        raise ValueError(f"push_mean must be 'all' or 'violating', got {push_mean!r}")
    ea = e[:, :pull.shape[2]]
    sq = (e * e).sum(-1)
    d2 = sq[:, :, None] + sq[:, None, :pull.shape[2]] - 2.0 * torch.bmm(e, ea.transpose(1, 2))
    d = d2.clamp(min=1e-12).sqrt()
    h = torch.relu(t_p - d)
    n_pull = float(pull.sum())
    n_push = float(((h.detach() > 0) * push).sum() if push_mean == "violating" else push.sum())
    return (d * pull).sum() / max(n_pull, 1.0) + (h * push).sum() / max(n_push, 1.0)


class Adam:
    """Adam with PyTorch's defaults (betas 0.9, 0.999, eps 1e-8, no weight decay): the same
    float operations, in the same order, as ``torch.optim.Adam``'s single-tensor CPU path, so the
    same weights bit for bit (tests/core/test_embedding_mlp.py compares them).

    Why not ``torch.optim.Adam``: its first ``step`` imports ``torch._dynamo`` (and with it sympy
    and the inductor), 1-3 s of a process's time on these CPUs, paid by every offline run in its
    embeddings stage, for an update that is five element-wise calls per parameter."""

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        self.params = [q for q in params if q.requires_grad]
        self.lr, (self.beta1, self.beta2), self.eps = float(lr), betas, float(eps)
        self.exp_avg = [torch.zeros_like(q, memory_format=torch.preserve_format)
                        for q in self.params]
        self.exp_avg_sq = [torch.zeros_like(q, memory_format=torch.preserve_format)
                           for q in self.params]
        # per parameter, as torch keeps one float32 step tensor each
        self.steps = [0.0] * len(self.params)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for q in self.params:
            if set_to_none:
                q.grad = None
            elif q.grad is not None:
                q.grad.zero_()

    @torch.no_grad()
    def step(self) -> None:
        """One update of every parameter that has a gradient."""
        b1, b2, lr, eps = self.beta1, self.beta2, self.lr, self.eps
        have = [i for i, q in enumerate(self.params) if q.grad is not None]
        if have and len({self.steps[i] for i in have}) == 1:
            # All at the same step (the trainer's case): the same per-tensor operations, each
            # one call over the list (``torch._foreach_*``: a loop in C++ on the CPU, the same
            # kernels, the same bits).
            qs, gs = [self.params[i] for i in have], [self.params[i].grad for i in have]
            ms, vs = [self.exp_avg[i] for i in have], [self.exp_avg_sq[i] for i in have]
            step = self.steps[have[0]] + 1.0
            for i in have:
                self.steps[i] = step
            torch._foreach_lerp_(ms, gs, 1 - b1)
            torch._foreach_mul_(vs, b2)
            torch._foreach_addcmul_(vs, gs, gs, value=1 - b2)
            denom = torch._foreach_sqrt(vs)
            torch._foreach_div_(denom, (1 - b2 ** step) ** 0.5)
            torch._foreach_add_(denom, eps)
            torch._foreach_addcdiv_(qs, ms, denom, value=-(lr / (1 - b1 ** step)))
            return
        for i, q in enumerate(self.params):
            g = q.grad
            if g is None:
                continue
            self.steps[i] += 1.0
            step = self.steps[i]
            m, v = self.exp_avg[i], self.exp_avg_sq[i]
            m.lerp_(g, 1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            bias_correction1 = 1 - b1 ** step
            bias_correction2 = 1 - b2 ** step
            step_size = lr / bias_correction1
            denom = (v.sqrt() / bias_correction2 ** 0.5).add_(eps)
            q.addcdiv_(m, denom, value=-step_size)


@dataclass
class KeyframeSamples:
    """One keyframe's training pixels: world points (N,3), cue embeddings (N,D), camera normals
    (N,3)."""

    points: np.ndarray
    embeddings: np.ndarray
    normals: np.ndarray


def _usable_pixels(pts: np.ndarray, emb: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """(N,) bool: finite point and cue embedding, non-zero normal (``sum |n| > 0``). Column by
    column: numpy's reductions along a short last axis are several times slower."""
    fin_p, fin_e, mag = np.isfinite(pts), np.isfinite(emb), np.abs(nrm)
    keep = fin_p[:, 0] & fin_p[:, 1] & fin_p[:, 2]
    for j in range(emb.shape[1]):
        keep &= fin_e[:, j]
    keep &= (mag[:, 0] + mag[:, 1] + mag[:, 2]) > 0
    return keep


class EmbeddingTrainer:
    """The per-scene MLP, its optimiser and its keyframe buffer.

    ``add_keyframe(points, embeddings, normals)`` buffers one keyframe's pixels (already filtered:
    depth in (0, max_depth], a normal); ``step()`` runs one iteration of the paper's online rule;
    ``step_on(frame_ids)`` one iteration on given frames; ``embed(points)`` evaluates the MLP.
    """

    def __init__(self, params: MLPParams | None = None):
        self.params = p = params or MLPParams()
        self.device = torch.device(p.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(p.seed)
            self.model = EmbeddingMLP(p).to(self.device)
        self.optimizer = Adam(self.model.parameters(), lr=p.lr)
        self.generator = torch.Generator().manual_seed(p.seed)
        self._pool_rng = np.random.default_rng(p.seed)
        self.offsets: list[int] = []
        self.counts: list[int] = []
        # the same as int64 tensors, for the per-iteration sampling (not rebuilt from the lists)
        self._offsets_t = torch.zeros(0, dtype=torch.int64)
        self._counts_t = torch.zeros(0, dtype=torch.int64)
        self._size = 0
        self._dim = None
        self._buf = None  # (cap, 3 + D + 3) float32
        self.iterations = 0
        self.last_loss = float("nan")

    # -- buffer ---------------------------------------------------------------------------
    @property
    def num_keyframes(self) -> int:
        return len(self.counts)

    def add_keyframe(self, points, embeddings, normals) -> int:
        """Buffer one keyframe's pixels; returns its index. Empty keyframes are kept (never
        drawn)."""
        pts = np.asarray(points, np.float32).reshape(-1, 3)
        emb = np.asarray(embeddings, np.float32)
        emb = emb.reshape(-1, emb.shape[-1] if emb.ndim > 1 else 1)
        nrm = np.asarray(normals, np.float32).reshape(-1, 3)
        if len(emb) != len(pts) or len(nrm) != len(pts):
            raise ValueError("points, embeddings and normals must have the same number of pixels")
        if self._dim is None:
            self._dim = emb.shape[1]
        elif emb.shape[1] != self._dim:
            raise ValueError(f"cue embeddings must have {self._dim} channels, got {emb.shape[1]}")
        keep = _usable_pixels(pts, emb, nrm)
        # training_samples passes usable pixels only: usually nothing to drop
        sel = None if keep.all() else np.flatnonzero(keep)
        n = len(pts) if sel is None else len(sel)
        cap = self.params.pool_per_frame
        if cap is not None and n > cap:
            chosen = np.zeros(n, bool)  # the draw in increasing order, in O(pixels)
            chosen[self._pool_rng.choice(n, cap, replace=False)] = True
            drawn = np.flatnonzero(chosen)
            sel = drawn if sel is None else sel[drawn]
        if sel is not None:
            pts, emb, nrm = pts.take(sel, 0), emb.take(sel, 0), nrm.take(sel, 0)
        rows = np.concatenate([pts, emb, nrm], axis=1)
        need = self._size + len(rows)
        self.reserve(need, rows.shape[1])
        if self._buf.device.type == "cpu":  # numpy's copy: no torch thread pool for a memcpy
            self._buf.numpy()[self._size:need] = rows
        else:
            self._buf[self._size:need] = torch.from_numpy(rows).to(self.device)
        self.offsets.append(self._size)
        self.counts.append(len(rows))
        self._offsets_t = torch.as_tensor(self.offsets, dtype=torch.int64)
        self._counts_t = torch.as_tensor(self.counts, dtype=torch.int64)
        self._size = need
        return len(self.counts) - 1

    def reserve(self, rows: int, width: int) -> None:
        """Room for ``rows`` buffered pixel rows of ``width`` floats (3 + D + 3): grown to at
        least twice its size when full, so that adding keyframes one by one copies O(rows)."""
        if self._buf is not None and rows <= self._buf.shape[0]:
            return
        new_cap = max(rows, 2 * (0 if self._buf is None else self._buf.shape[0]), 4096)
        buf = torch.empty((new_cap, width), dtype=torch.float32, device=self.device)
        if self._buf is not None:
            if buf.device.type == "cpu":
                buf.numpy()[:self._size] = self._buf.numpy()[:self._size]
            else:
                buf[:self._size] = self._buf[:self._size]
        self._buf = buf

    def sample(self, frame_ids: torch.Tensor):
        """``pixels_per_frame`` random pixels of each frame: points (F,P,3), cues (F,P,D),
        normals (F,P,3), valid (F,P) (False only for empty frames)."""
        P = self.params.pixels_per_frame
        offs = self._offsets_t[frame_ids]
        cnts = self._counts_t[frame_ids]
        r = torch.rand((len(frame_ids), P), generator=self.generator)
        idx = offs[:, None] + (r * cnts[:, None]).long().clamp_max((cnts - 1).clamp_min(0)[:, None])
        rows = self._buf[idx.to(self.device)]
        valid = (cnts > 0)[:, None].expand(-1, P).to(self.device)
        D = self._dim
        return rows[..., :3], rows[..., 3:3 + D], rows[..., 3 + D:], valid

    # -- training -------------------------------------------------------------------------
    def online_frames(self) -> torch.Tensor:
        """The paper's frame choice: all while fewer than 50 are buffered, else the 10 most
        recent plus 40 random older ones."""
        p = self.params
        n = self.num_keyframes
        if n < p.all_frames_below:
            return torch.arange(n)
        recent = torch.arange(n - p.recent_frames, n)
        older = torch.randperm(n - p.recent_frames, generator=self.generator)[:p.older_frames]
        return torch.cat([torch.sort(older).values, recent])

    def step_on(self, frame_ids) -> float:
        """One Adam iteration on the given keyframes (one forward pass for all of them)."""
        p = self.params
        frame_ids = torch.as_tensor(frame_ids, dtype=torch.int64).reshape(-1)
        frame_ids = frame_ids[self._counts_t[frame_ids] > 0]
        if frame_ids.numel() == 0:
            return float("nan")
        pts, x, nrm, _valid = self.sample(frame_ids)
        F, P, _ = pts.shape
        k = int(p.pairs_per_pixel or 0)
        with torch.no_grad():
            if 0 < k < P:
                pull, push = anchor_pair_masks(x, nrm, k, p.t_e, p.t_n)
            else:
                pull, push = pair_masks(x, nrm, p.t_e, p.t_n)
        e = self.model(pts.reshape(-1, 3)).reshape(F, P, -1)
        if 0 < k < P:
            loss = anchor_push_pull_loss(e, pull, push, p.t_p, p.push_mean)
        else:
            loss = push_pull_loss(e, pull, push, p.t_p, p.push_mean)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        self.iterations += 1
        self.last_loss = float(loss.detach())
        return self.last_loss

    def step(self, iterations: int = 1) -> float:
        """``iterations`` iterations of the paper's online rule; returns the last loss."""
        loss = float("nan")
        for _ in range(iterations):
            if self.num_keyframes == 0:
                break
            loss = self.step_on(self.online_frames())
        return loss

    # -- evaluation -----------------------------------------------------------------------
    def snapshot(self) -> EmbeddingMLP:
        """A copy of the MLP as it is now, for :meth:`embed` in another thread while training
        goes on (the online planes update)."""
        return copy.deepcopy(self.model)

    def embed(self, points, model: EmbeddingMLP | None = None) -> np.ndarray:
        """(V, C) float32 embeddings of world points, evaluated in chunks of ``embed_chunk``,
        by the trained MLP or by ``model`` (a :meth:`snapshot`)."""
        model = self.model if model is None else model
        pts = torch.as_tensor(np.asarray(points, np.float32).reshape(-1, 3))
        out = np.empty((len(pts), self.params.out_dim), np.float32)
        step = max(1, int(self.params.embed_chunk))
        model.eval()
        with torch.inference_mode():
            for s in range(0, len(pts), step):
                out[s:s + step] = model(pts[s:s + step].to(self.device)).cpu().numpy()
        model.train()
        return out


ProgressFn = Callable[[float, str], None]


def _load(trainer: EmbeddingTrainer, frames: Sequence[KeyframeSamples]) -> None:
    if frames:  # one buffer of the final size (an upper bound) instead of log2(rows) copies
        cap = trainer.params.pool_per_frame
        rows = sum(len(f.points) if cap is None else min(len(f.points), cap) for f in frames)
        emb = np.asarray(frames[0].embeddings)
        trainer.reserve(rows, 6 + (emb.shape[-1] if emb.ndim > 1 else 1))
    for f in frames:
        trainer.add_keyframe(f.points, f.embeddings, f.normals)


def fit_offline(frames: Sequence[KeyframeSamples], params: MLPParams | None = None,
                progress: ProgressFn | None = None) -> EmbeddingTrainer:
    """The offline schedule (module docstring): all keyframes buffered, ``offline_iterations``
    iterations on ``offline_frames`` random keyframes each."""
    p = params or MLPParams()
    trainer = EmbeddingTrainer(p)
    _load(trainer, frames)
    n = trainer.num_keyframes
    if n == 0:
        return trainer
    k = min(n, p.offline_frames)
    with torch_threads(p.num_threads):
        for it in range(p.offline_iterations):
            ids = torch.arange(n) if k == n else torch.sort(
                torch.randperm(n, generator=trainer.generator)[:k]).values
            trainer.step_on(ids)
            if progress is not None and it % 10 == 0:
                progress(it / p.offline_iterations, f"embedding MLP {it}/{p.offline_iterations}")
    return trainer


def fit_online(frames: Sequence[KeyframeSamples], params: MLPParams | None = None,
               progress: ProgressFn | None = None) -> EmbeddingTrainer:
    """The paper's online schedule run to the end of the sequence: for each keyframe in order,
    ``add_keyframe`` then ``iterations_per_keyframe`` iterations of
    :meth:`EmbeddingTrainer.step`."""
    p = params or MLPParams()
    trainer = EmbeddingTrainer(p)
    with torch_threads(p.num_threads):
        for i, f in enumerate(frames):
            trainer.add_keyframe(f.points, f.embeddings, f.normals)
            trainer.step(p.iterations_per_keyframe)
            if progress is not None:
                progress((i + 1) / len(frames), f"embedding MLP keyframe {i + 1}/{len(frames)}")
    return trainer


def online_iterations(num_keyframes: int, params: MLPParams | None = None) -> tuple[int, int]:
    """(iterations, frame draws) of the online schedule for ``num_keyframes`` keyframes."""
    p = params or MLPParams()
    draws = 0
    for n in range(1, num_keyframes + 1):
        per = n if n < p.all_frames_below else (
            p.recent_frames + min(p.older_frames, n - p.recent_frames))
        draws += per * p.iterations_per_keyframe
    return num_keyframes * p.iterations_per_keyframe, draws


__all__ = [
    "Adam",
    "EmbeddingMLP",
    "EmbeddingTrainer",
    "HarmonicEncoding",
    "KeyframeSamples",
    "MLPParams",
    "fit_offline",
    "fit_online",
    "online_iterations",
    "pair_masks",
    "push_pull_loss",
    "push_pull_loss_reference",
    "anchor_pair_masks",
    "anchor_push_pull_loss",
]
