"""Plane grouping on mesh vertices: sequential RANSAC and its post-processing (docs/METHOD.md,
Grouping).

One module serves both methods; they differ only in the RANSAC inlier test and the merge rule:

- ``method="geometry"`` (the SR + RANSAC baseline): inlier if ``|n_s . p + d_s| < r_d`` and
  ``|n_s . n| > 0.8``; planes merge if ``n_i . n_j > 0.8`` and ``|d_i - d_j| < 0.3 m``.
- ``method="embedding"`` (AirPlanes): inlier if ``|n_s . p + d_s| < r_d`` and ``||e - e_s|| < r_e``
  (the paper has no normal test; ``embedding_normal_threshold`` > 0 adds ``|n_s . n| >`` it); planes
  merge if ``||e_i - e_j|| < 0.2`` and ``n_i . n_j > 0.6``.

A hypothesis is one random remaining vertex ``s`` with its normal: the plane through ``p_s`` with
normal ``n_s`` (``d_s = -n_s . p_s``). :func:`group_planes` runs, in the paper's order:
sequential RANSAC -> merge -> connected components over mesh edges -> [occlusion join, global refit:
not in the paper] -> label propagation (embedding method) -> planes under ``min_plane_vertices``
dropped -> ids compacted (0 = largest plane).

Implementation notes
--------------------
- RANSAC runs in torch (``torch.inference_mode``, float32, on ``device``; CPU by default). All
  hypotheses of one plane are scored at once with batched matmuls, in hypothesis chunks of at most
  ``params.chunk_elems`` (hypothesis x vertex) entries so memory stays bounded (and the blocks stay
  in cache). Points are centred on their mean first, which keeps float32 offsets accurate.
- Scoring (successive, see :func:`select_hypothesis`): with the default
  ``params.score_stages = ((64, 100), (512, 10), (4096, 1))`` all 1000 hypotheses are scored on
  64 vertices drawn from the remaining ones, the best 100 on 512 others, the best 10 on 4096 and
  the winner's inliers are then found exactly over all remaining vertices. A stage whose sample
  would cover the remaining vertices scores exactly instead. If the winner has fewer than
  ``min_inliers`` inliers, all hypotheses are scored exactly before stopping, so the stop test is
  the paper's. ``score_stages=()`` scores every hypothesis exactly on every remaining vertex (the
  paper's procedure, much slower on CPU); on the test rooms and benchmark scenes both agree as well
  as two exact runs with different seeds agree with each other.
- Scoring speed (the same counts, bit for bit): the built-in tests' seed terms are packed once
  per plane (``_Scorer``), every block is computed in reused buffers (``_Workspace``: a fresh
  block per call is a fresh memory mapping), and the exact scoring of all hypotheses counts each
  distinct seed once and, for the embedding test, scores bands of hypotheses along one embedding
  coordinate only on the vertices within ``r_e`` of the band (the others cannot be inliers).
- Inlier tests compare squares (``dist^2 < r_d^2``...) and the built-in ones count through a float
  margin (``min`` of the two conditions, > 0 = inlier), which vectorises better than booleans.
- Randomness comes only from a CPU ``torch.Generator`` seeded with ``params.seed``, and ties are
  broken by index (stable sorts, first argmax), so results are identical from run to run.
- Merge sign convention: mesh normals are consistently oriented (towards the free space the cameras
  saw), so the merge rules use the *signed* dot product of the plane normals: the two faces of a
  thin wall, or a floor and a ceiling, never merge. (The RANSAC normal test uses ``|n_s . n|``, as
  the paper's reference code does.)
- Propagation for the geometry method: skipped by default (``params.propagate_geometry=False``).
  The baseline's mesh keeps its non-planar regions (there is no planar probability to remove
  them), and growing planes into them along edges would swallow clutter. With
  ``propagate_geometry=True`` the vertex normals are used as the feature (nearest normal).
- Post-processing (merge, components, propagation, drop, relabel) is vectorised numpy/scipy; the
  only Python loops run over found planes (<= ``max_planes``) and propagation rounds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..progress import ProgressCallback
from ..runtime import torch_threads
from .planarize import fit_planes, group_median

METHODS = ("geometry", "embedding")


@dataclass
class GroupingParams:
    """Grouping parameters; defaults are the paper's values (docs/METHOD.md, Grouping; the
    product's defaults are core/config.py's)."""

    # Sequential RANSAC.
    hypotheses: int = 1000            # hypotheses per plane
    max_planes: int = 100             # at most this many RANSAC planes
    min_inliers: int = 100            # stop when the best plane has fewer inliers
    distance_threshold: float = 0.10  # r_d (m): |n_s . p + d_s| < r_d
    normal_threshold: float = 0.8     # geometry test: |n_s . n| > 0.8
    embedding_radius: float = 0.5  # r_e: ||e - e_s|| < r_e (embedding test)
    # embedding test: also |n_s . n| > this; 0 (the paper's test) checks no normal
    embedding_normal_threshold: float = 0.0
    # Merge rules (signed normal dot products, see module notes).
    merge_normal_dot_geometry: float = 0.8
    merge_offset_geometry: float = 0.3        # m
    merge_embedding_distance: float = 0.2
    merge_normal_dot_embedding: float = 0.6
    # Post-processing.
    propagation_rounds: int = 10
    propagate_geometry: bool = False  # geometry method: propagate by nearest normal if True
    min_plane_vertices: int = 100     # planes with fewer vertices become unlabelled
    # Global refit after the components split and the occlusion join (core/planes/refit.py; not
    # in the paper): ICM rounds over all vertices (0 = off) and the cost per mesh edge whose
    # ends get different planes.
    refit_rounds: int = 0
    refit_smoothness: float = 2.0
    seed: int = 0
    # Speed / memory (not in the paper).
    # successive scoring stages (vertices sampled, hypotheses kept); () = exact, as in the paper
    score_stages: tuple[tuple[int, int], ...] = ((64, 100), (512, 10), (4096, 1))
    chunk_elems: int = 1 << 18        # max hypothesis x vertex entries evaluated per block
    cpu_threads: int | None = 1       # torch intra-op threads for RANSAC on CPU (None: as is)


class VertexSet:
    """Per-vertex data an inlier test may read, packed in one (D,N) float tensor ``data_t``.

    Views: ``points`` (N,3), ``normals`` (N,3), ``embeddings`` (N,C) or None, their transposes
    ``points_t`` (3,N), ``normals_t``, ``embeddings_t`` (contiguous rows: matmuls against them are
    several times faster than against ``.T`` views of (N,3) arrays) and ``embeddings_sq`` (N,).
    One packed tensor also makes :meth:`take` a single gather.
    """

    __slots__ = ("data_t", "dim")

    def __init__(self, points: torch.Tensor, normals: torch.Tensor,
                 embeddings: torch.Tensor | None = None):
        rows = [points.T, normals.T]
        self.dim = 0
        if embeddings is not None:
            embeddings = embeddings.reshape(points.shape[0], -1)
            self.dim = embeddings.shape[1]
            rows += [embeddings.T, (embeddings * embeddings).sum(dim=1)[None, :]]
        self.data_t = torch.cat(rows, dim=0).contiguous()

    @classmethod
    def from_packed(cls, data_t: torch.Tensor, dim: int) -> "VertexSet":
        """Wrap a packed (6 + C + 1, N) tensor (rows: points, normals, embeddings, |e|^2)."""
        obj = cls.__new__(cls)
        obj.data_t, obj.dim = data_t, dim
        return obj

    def __len__(self) -> int:
        return int(self.data_t.shape[1])

    @property
    def points_t(self) -> torch.Tensor:
        return self.data_t[0:3]

    @property
    def normals_t(self) -> torch.Tensor:
        return self.data_t[3:6]

    @property
    def embeddings_t(self) -> torch.Tensor | None:
        return self.data_t[6:6 + self.dim] if self.dim else None

    @property
    def embeddings_sq(self) -> torch.Tensor | None:
        return self.data_t[6 + self.dim] if self.dim else None

    @property
    def points(self) -> torch.Tensor:
        return self.points_t.T

    @property
    def normals(self) -> torch.Tensor:
        return self.normals_t.T

    @property
    def embeddings(self) -> torch.Tensor | None:
        return self.embeddings_t.T if self.dim else None

    def take(self, index) -> "VertexSet":
        """The vertices at ``index``: a slice (a view), an index tensor or a boolean mask.

        Gathers go through ``index_select`` (several times faster than advanced indexing along
        dim 1, and faster still than boolean-mask indexing, on CPU)."""
        if isinstance(index, slice):
            return VertexSet.from_packed(self.data_t[:, index], self.dim)
        index = torch.as_tensor(index, device=self.data_t.device)
        if index.dtype == torch.bool:
            index = index.nonzero().squeeze(1)
        return VertexSet.from_packed(self.data_t.index_select(1, index), self.dim)


class InlierTest(Protocol):
    """``test(seeds, verts, params, chunk_elems=None) -> (H,V) bool``: is ``verts[v]`` an inlier
    of the hypothesis defined by seed vertex ``seeds[h]`` (its point and normal)?"""

    def __call__(self, seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                 chunk_elems: int | None = None) -> torch.Tensor: ...


def _hypothesis_chunk(num_verts: int, chunk_elems: int | None, num_hyp: int) -> int:
    if chunk_elems is None:
        return max(1, num_hyp)
    return max(1, min(num_hyp, int(chunk_elems) // max(1, num_verts)))


def _chunked(block: Callable[[VertexSet, VertexSet, GroupingParams], torch.Tensor],
             seeds: VertexSet, verts: VertexSet, params: GroupingParams,
             chunk_elems: int | None) -> torch.Tensor:
    h = len(seeds)
    step = _hypothesis_chunk(len(verts), chunk_elems, h)
    if step >= h:
        return block(seeds, verts, params)
    out = torch.empty((h, len(verts)), dtype=torch.bool, device=verts.points.device)
    for s in range(0, h, step):
        out[s:s + step] = block(seeds.take(slice(s, s + step)), verts, params)
    return out


class _Workspace:
    """Reused float buffers for the (H,V) margin blocks of one RANSAC run.

    A fresh (H,V) block per matmul is a large allocation that the C library maps afresh from the
    system each time (page faults on every call); one buffer, grown when a larger block is asked
    for, avoids that. Not shared between threads: each :func:`sequential_ransac` call owns one."""

    __slots__ = ("flat", "views", "consts")

    def __init__(self) -> None:
        self.flat: torch.Tensor | None = None
        self.views: dict[tuple[int, int, int], list[torch.Tensor]] = {}
        self.consts: dict[float, torch.Tensor] = {}

    def blocks(self, count: int, h: int, v: int, device) -> list[torch.Tensor]:
        """``count`` disjoint contiguous (h,v) float32 views (kept for the next call of the same
        shape: the staged scoring asks for the same few shapes on every plane)."""
        need = count * h * v
        if self.flat is None or self.flat.numel() < need or self.flat.device != device:
            self.flat = torch.empty(max(need, 1), dtype=torch.float32, device=device)
            self.views = {}
        key = (count, h, v)
        views = self.views.get(key)
        if views is None:
            views = [self.flat[k * h * v:(k + 1) * h * v].view(h, v) for k in range(count)]
            if len(self.views) < 64:
                self.views[key] = views
        return views

    def const(self, value: float) -> torch.Tensor:
        """A 0-dim float32 tensor of ``value`` (for the one-pass ``c - x``), made once."""
        c = self.consts.get(value)
        if c is None:
            c = self.consts[value] = torch.tensor(value, dtype=torch.float32)
        return c


def _out(work: list[torch.Tensor] | None, k: int) -> torch.Tensor | None:
    return None if work is None else work[k]


def _rsub_(x: torch.Tensor, c: float) -> torch.Tensor:
    """``c - x`` in place, one pass (the same float as ``x.neg_().add_(c)``)."""
    return torch.sub(torch.tensor(c, dtype=x.dtype), x, out=x)


def _plane_distance(seeds: VertexSet, verts: VertexSet, out: torch.Tensor | None = None
                    ) -> torch.Tensor:
    """(H,V) signed distance of each vertex to each seed plane (one addmm, into ``out``)."""
    n = seeds.normals
    d = -(n * seeds.points).sum(dim=1, keepdim=True)
    return torch.addmm(d, n, verts.points_t, out=out)


def _normal_margin(seeds: VertexSet, verts: VertexSet, t: float,
                   out: torch.Tensor | None = None) -> torch.Tensor:
    """(H,V) float ``(n_s . n)^2 - t^2``, > 0 exactly where ``|n_s . n| > t``."""
    b = torch.mm(seeds.normals, verts.normals_t, out=out)
    return b.mul_(b).sub_(t * t)


def _distance_margin(seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                     out: torch.Tensor | None = None) -> torch.Tensor:
    """(H,V) float ``r_d^2 - dist^2``, > 0 exactly where ``|n_s . p + d_s| < r_d``."""
    a = _plane_distance(seeds, verts, out)
    return _rsub_(a.mul_(a), params.distance_threshold ** 2)


def _geometry_margin(seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                     work: list[torch.Tensor] | None = None) -> torch.Tensor:
    """(H,V) float, > 0 exactly for inliers: ``min(r_d^2 - dist^2, (n_s . n)^2 - t_n^2)``.

    Squares instead of ``abs`` and one float ``minimum`` instead of two boolean comparisons and an
    ``and``: in-place float ops that vectorise well (about twice as fast on CPU). ``work``: two
    (H,V) float buffers to compute in (see :class:`_Workspace`), or None."""
    a = _distance_margin(seeds, verts, params, _out(work, 0))
    if params.normal_threshold <= 0:  # |n_s . n| > t always holds
        return a
    b = _normal_margin(seeds, verts, params.normal_threshold, _out(work, 1))
    return torch.minimum(a, b, out=a)


def _embedding_margin(seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                      work: list[torch.Tensor] | None = None) -> torch.Tensor:
    """(H,V) float, > 0 exactly for inliers: ``min(r_e^2 - ||e - e_s||^2, r_d^2 - dist^2)``, and
    ``(n_s . n)^2 - t^2`` as a third term when ``embedding_normal_threshold`` t > 0. ``work``:
    three (H,V) float buffers to compute in, or None."""
    if seeds.dim == 0 or verts.dim == 0:
        raise ValueError("the embedding inlier test needs per-vertex embeddings")
    # r_e^2 - ||e - e_s||^2 = 2 e_s . e - |e_s|^2 - |e|^2 + r_e^2
    e = torch.addmm(seeds.embeddings_sq[:, None], seeds.embeddings, verts.embeddings_t,
                    alpha=-2.0, out=_out(work, 0))
    _rsub_(e.add_(verts.embeddings_sq[None, :]), params.embedding_radius ** 2)
    a = torch.minimum(_distance_margin(seeds, verts, params, _out(work, 1)), e, out=e)
    if params.embedding_normal_threshold <= 0:
        return a
    b = _normal_margin(seeds, verts, params.embedding_normal_threshold, _out(work, 2))
    return torch.minimum(a, b, out=a)


def _geometry_block(seeds: VertexSet, verts: VertexSet, params: GroupingParams) -> torch.Tensor:
    return _geometry_margin(seeds, verts, params) > 0


def _embedding_block(seeds: VertexSet, verts: VertexSet, params: GroupingParams) -> torch.Tensor:
    return _embedding_margin(seeds, verts, params) > 0


def geometry_inliers(seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                     chunk_elems: int | None = None) -> torch.Tensor:
    """Geometry-only test, (H,V) bool: ``|n_s . p + d_s| < r_d`` and ``|n_s . n| > t_n``
    (evaluated on squares, see :func:`_geometry_margin`).

    Evaluated in blocks of at most ``chunk_elems`` hypothesis x vertex entries (all at once when
    None); only the boolean result is (H,V)."""
    return _chunked(_geometry_block, seeds, verts, params, chunk_elems)


def embedding_inliers(seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                      chunk_elems: int | None = None) -> torch.Tensor:
    """Embedding test, (H,V) bool: ``|n_s . p + d_s| < r_d`` and ``||e - e_s|| < r_e`` (and
    ``|n_s . n| > embedding_normal_threshold`` when that is > 0; the paper has no normal test).
    Chunked like :func:`geometry_inliers`."""
    return _chunked(_embedding_block, seeds, verts, params, chunk_elems)


# The built-in tests also expose their float margin (> 0 = inlier), which counts faster.
geometry_inliers.margin = _geometry_margin
embedding_inliers.margin = _embedding_margin
TESTS: dict[str, InlierTest] = {"geometry": geometry_inliers, "embedding": embedding_inliers}


def count_inliers(test: InlierTest, seeds: VertexSet, verts: VertexSet, params: GroupingParams,
                  chunk_elems: int | None = None, workspace: _Workspace | None = None
                  ) -> torch.Tensor:
    """(H,) int64 inlier count of every hypothesis; the (H,V) mask never exists beyond one
    block of ``chunk_elems`` entries (default ``params.chunk_elems``). The built-in tests compute
    their float margins in ``workspace``'s buffers (a new one per call when None)."""
    chunk_elems = params.chunk_elems if chunk_elems is None else chunk_elems
    h = len(seeds)
    step = _hypothesis_chunk(len(verts), chunk_elems, h)
    out = torch.empty(h, dtype=torch.int64, device=verts.points.device)
    margin = getattr(test, "margin", None)
    if margin is not None:
        work = (workspace or _Workspace()).blocks(3, min(step, h), len(verts), verts.data_t.device)
    for s in range(0, h, step):
        block = seeds.take(slice(s, s + step))
        if margin is not None:
            w = work if len(block) == len(work[0]) else [b[:len(block)] for b in work]
            # (m > 0) as floats: a float sum of ones, exact below 2^24 vertices
            out[s:s + step] = margin(block, verts, params, w).gt_(0).sum(dim=1)
        else:
            out[s:s + step] = test(block, verts, params).sum(dim=1)
    return out


def _resolve_test(test) -> InlierTest:
    if isinstance(test, str):
        if test not in TESTS:
            raise ValueError(f"unknown inlier test {test!r}; expected one of {sorted(TESTS)}")
        return TESTS[test]
    return test


def _tensor(a, device, dtype=torch.float32) -> torch.Tensor:
    if isinstance(a, torch.Tensor):
        return a.detach().to(device=device, dtype=dtype)
    return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)


def _numpy(a, dtype=None) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().numpy()
    a = np.asarray(a)
    return a if dtype is None else a.astype(dtype, copy=False)


def _builtin_kind(test: InlierTest) -> str | None:
    return ("embedding" if test is embedding_inliers
            else "geometry" if test is geometry_inliers else None)


def _seed_rows(kind: str, verts: VertexSet) -> torch.Tensor:
    """(N, K) contiguous seed-side terms of the built-in tests for each of ``verts``: normal,
    offset ``d_s = -n . p``, and for the embedding test the embedding and ``|e|^2``."""
    n = verts.normals
    cols = [n, -(n * verts.points).sum(dim=1, keepdim=True)]
    if kind == "embedding":
        cols += [verts.embeddings, verts.embeddings_sq[:, None]]
    return torch.cat(cols, dim=1).contiguous()


class _Scorer:
    """Inlier counts of one plane's hypotheses (``seeds``) on vertex sets, for
    :func:`select_hypothesis`.

    For the built-in tests the seed-side terms of the margins (normal, offset ``d_s``, embedding,
    ``|e_s|^2``) are packed once per plane into (H, K) rows, and a stage's survivors are one row
    gather; the per-block work is then the same float operations as the margin functions (so the
    same counts and masks) with far fewer tensor calls, which dominate on CPU at these sizes, in
    the workspace's buffers. Other tests go through :func:`count_inliers` and the test itself.

    ``rows``: the seeds' rows when the caller has them (:func:`_seed_rows` of the whole pool,
    gathered: the same floats); ``seed_index``: the seeds' pool indices, so that the exact scoring
    of all hypotheses finds repeated seeds from them instead of comparing rows."""

    def __init__(self, test: InlierTest, seeds: VertexSet, params: GroupingParams,
                 workspace: _Workspace, rows: torch.Tensor | None = None,
                 seed_index: torch.Tensor | None = None):
        self.test, self.seeds, self.params, self.workspace = test, seeds, params, workspace
        self.kind = _builtin_kind(test)
        self.seed_index = seed_index
        # 0-dim tensors for the one-pass ``c - x`` (see _rsub_)
        self.r_d = workspace.const(params.distance_threshold ** 2)
        self.r_e = workspace.const(params.embedding_radius ** 2)
        self.zero = workspace.const(0.0)
        if self.kind == "embedding" and rows is None and seeds.dim == 0:
            raise ValueError("the embedding inlier test needs per-vertex embeddings")
        self.rows = None
        if self.kind is not None:
            self.rows = _seed_rows(self.kind, seeds) if rows is None else rows

    def _margin(self, blk: torch.Tensor, verts: VertexSet, work: list[torch.Tensor]
                ) -> torch.Tensor:
        """(m,V) float margin (> 0 = inlier) of the hypotheses ``blk`` (rows), in ``work[0]``:
        the float operations of _distance_margin, _embedding_margin and _normal_margin."""
        p, dim = self.params, verts.dim
        a, e, b = work
        n = blk[:, 0:3]
        torch.addmm(blk[:, 3:4], n, verts.points_t, out=a)
        torch.sub(self.r_d, a.mul_(a), out=a)
        if self.kind == "embedding":
            if dim == 0 or dim + 5 != blk.shape[1]:
                raise ValueError("the embedding inlier test needs per-vertex embeddings")
            torch.addmm(blk[:, 4 + dim:5 + dim], blk[:, 4:4 + dim], verts.embeddings_t,
                        alpha=-2.0, out=e)
            torch.sub(self.r_e, e.add_(verts.embeddings_sq[None, :]), out=e)
            torch.minimum(a, e, out=a)
            t = p.embedding_normal_threshold
        else:
            t = p.normal_threshold
        if t > 0:
            torch.mm(n, verts.normals_t, out=b)
            # 0-dim tensors, not Python floats: the same float32 operand without a conversion
            torch.minimum(a, b.mul_(b).sub_(self.workspace.const(t * t)), out=a)
        return a

    def _row_counts(self, rows: torch.Tensor, verts: VertexSet) -> torch.Tensor:
        h, v = rows.shape[0], len(verts)
        if h == 0 or v == 0:
            return torch.zeros(h, dtype=torch.int64, device=rows.device)
        step = _hypothesis_chunk(v, self.params.chunk_elems, h)
        work = self.workspace.blocks(3, min(step, h), v, verts.data_t.device)
        if step >= h:  # one block (the staged scoring)
            return self._margin(rows, verts, work).gt_(self.zero).sum(dim=1).long()
        out = torch.empty(h, dtype=torch.int64, device=rows.device)
        for s in range(0, h, step):
            blk = rows[s:s + step]
            w = work if len(blk) == len(work[0]) else [x[:len(blk)] for x in work]
            # (m > 0) as floats: a float sum of ones, exact below 2^24 vertices
            out[s:s + step] = self._margin(blk, verts, w).gt_(self.zero).sum(dim=1)
        return out

    def counts(self, cand: torch.Tensor | None, verts: VertexSet) -> torch.Tensor:
        """(h,) int64 inlier counts on ``verts`` of the hypotheses ``cand`` (None: all)."""
        if self.rows is None:
            seeds = self.seeds if cand is None else self.seeds.take(cand)
            return count_inliers(self.test, seeds, verts, self.params, workspace=self.workspace)
        return self._row_counts(self.rows if cand is None else self.rows.index_select(0, cand),
                                verts)

    def inliers(self, i: int, pool: VertexSet) -> torch.Tensor:
        """(V,) bool inlier mask of hypothesis ``i`` over ``pool``."""
        if self.rows is None:
            return self.test(self.seeds.take(slice(i, i + 1)), pool, self.params)[0]
        work = self.workspace.blocks(3, 1, len(pool), pool.data_t.device)
        return torch.gt(self._margin(self.rows[i:i + 1], pool, work)[0], self.zero)

    def _banded_counts(self, rows: torch.Tensor, pool: VertexSet) -> torch.Tensor:
        """Exact counts of the embedding test's ``rows`` on ``pool``, each hypothesis scored only
        on the vertices that can be its inliers along one embedding coordinate.

        The pool is sorted by its widest embedding coordinate ``c`` and the hypotheses are cut
        into bands of ``r_e`` along it; a band is scored on the slice of the pool within
        ``r_e + eps`` of it. A vertex outside has ``||e - e_s|| > r_e + eps``, so its float margin
        (rounding errors far below ``eps``) is negative: it is no inlier, and the counts equal
        the full ones."""
        e_t = pool.embeddings_t
        c = int(torch.argmax(e_t.amax(dim=1) - e_t.amin(dim=1)))
        radius = self.params.embedding_radius
        eps = 1e-2 * max(radius, 1.0) + 1e-4 * float(e_t.abs().max()) ** 2
        order = torch.argsort(e_t[c], stable=True)
        ordered = pool.take(order)
        keys = ordered.embeddings_t[c].contiguous()
        hkey = rows[:, 4 + c]
        horder = torch.argsort(hkey, stable=True)
        hs = hkey.index_select(0, horder).contiguous()
        out = torch.empty(len(rows), dtype=torch.int64, device=rows.device)
        start, h = 0, len(rows)
        while start < h:
            lo = float(hs[start])
            end = int(torch.searchsorted(hs, torch.tensor(lo + radius), right=True))
            end = max(end, start + 1)
            hi = float(hs[end - 1])
            v0 = int(torch.searchsorted(keys, torch.tensor(lo - radius - eps)))
            v1 = int(torch.searchsorted(keys, torch.tensor(hi + radius + eps), right=True))
            band = horder[start:end]
            out[band] = self._row_counts(rows.index_select(0, band), ordered.take(slice(v0, v1)))
            start = end
        return out

    def best(self, cand: torch.Tensor | None, pool: VertexSet) -> int:
        """The hypothesis (index into seeds) of ``cand`` (None: all) with the most inliers in
        ``pool``; the first of equal counts. All hypotheses: seeds drawn twice (with
        replacement, about a tenth of them late in the loop) are counted once, and the embedding
        test counts in bands (:meth:`_banded_counts`)."""
        if cand is None and self.rows is not None:
            if self.seed_index is not None and self.seed_index.device.type == "cpu":
                # repeated indices are repeated rows (a row's count does not depend on the rows
                # beside it); np.unique is ~40x faster than torch.unique(dim=0) on 1000 rows
                _, first, inverse = np.unique(self.seed_index.numpy(), return_index=True,
                                              return_inverse=True)
                uniq = self.rows.index_select(0, torch.from_numpy(first))
                inverse = torch.from_numpy(inverse.reshape(-1))
            else:
                uniq, inverse = torch.unique(self.rows, dim=0, return_inverse=True)
            counts = (self._banded_counts(uniq, pool) if self.kind == "embedding"
                      else self._row_counts(uniq, pool))
            return int(torch.argmax(counts[inverse]))
        i = int(torch.argmax(self.counts(cand, pool)))
        return i if cand is None else int(cand[i])


def select_hypothesis(test: InlierTest, seeds: VertexSet | None, pool: VertexSet,
                      params: GroupingParams,
                      generator: torch.Generator, workspace: _Workspace | None = None,
                      seed_rows: torch.Tensor | None = None,
                      seed_index: torch.Tensor | None = None) -> tuple[int, torch.Tensor]:
    """Pick the hypothesis with the most inliers: ``(index into seeds, inlier mask over pool)``.

    Successive scoring (``params.score_stages``): each stage ``(samples, keep)`` scores the
    surviving hypotheses on ``samples`` vertices drawn from ``pool`` and keeps the ``keep`` best
    (stable order: ties go to the earlier hypothesis). A stage whose ``samples`` reaches
    ``len(pool)`` scores exactly on the whole pool and decides. Several survivors after the last
    stage are scored exactly. If the chosen one has fewer than ``min_inliers`` inliers, every
    hypothesis is scored exactly before giving up, so the stop test is the paper's. ``workspace``:
    buffers reused between calls (:class:`_Workspace`; one per call when None); ``seed_rows``,
    ``seed_index``: the seeds' packed rows and pool indices when the caller has them
    (:class:`_Scorer`; with ``seed_rows`` of a built-in test, ``seeds`` may be None).
    """
    scorer = _Scorer(test, seeds, params, workspace or _Workspace(), seed_rows, seed_index)
    num_seeds = len(seeds) if seeds is not None else int(seed_rows.shape[0])
    r = len(pool)
    device = pool.points.device
    cand = None  # None: all hypotheses, in order
    exact_all = False
    best = None
    for samples, keep in params.score_stages:
        if samples >= r:
            best = scorer.best(cand, pool)
            exact_all = cand is None or len(cand) == num_seeds
            break
        if cand is not None and len(cand) <= 1:
            break
        idx = torch.randint(r, (int(samples),), generator=generator).to(device)
        counts = scorer.counts(cand, pool.take(idx))
        order = torch.sort(counts, descending=True, stable=True).indices[:max(1, int(keep))]
        cand = order if cand is None else cand[order]
    if best is None:
        if cand is None:
            best, exact_all = scorer.best(None, pool), True
        else:
            best = int(cand[0]) if len(cand) == 1 else scorer.best(cand, pool)
            exact_all = len(cand) == num_seeds
    inl = scorer.inliers(best, pool)
    if not exact_all and int(inl.sum()) < params.min_inliers:
        best = scorer.best(None, pool)
        inl = scorer.inliers(best, pool)
    return best, inl


@torch.inference_mode()
def sequential_ransac(points, normals, test: InlierTest | str = "geometry",
                      params: GroupingParams | None = None, embeddings=None,
                      generator: torch.Generator | None = None, device=None,
                      progress: ProgressCallback | None = None) -> np.ndarray:
    """Sequential RANSAC over vertices: returns labels (V,) int64, plane k = k-th plane found,
    -1 = left over.

    Per plane: ``params.hypotheses`` seed vertices are drawn from the remaining ones; every
    hypothesis is scored with ``test`` (successively, see :func:`select_hypothesis`); the best
    one's inliers become the plane and leave the pool. Stops after ``max_planes`` planes, or when
    the best plane has fewer than ``min_inliers`` inliers. ``generator`` (CPU) defaults to one
    seeded with ``params.seed``; ``device`` (default CPU) is where the scoring runs. Normals are
    renormalised; vertices with non-finite data or a zero normal stay unlabelled.
    """
    params = params or GroupingParams()
    test = _resolve_test(test)
    device = torch.device(device or "cpu")
    if generator is None:
        generator = torch.Generator().manual_seed(int(params.seed))
    with torch_threads(params.cpu_threads, device):
        pts = _tensor(points, device).reshape(-1, 3)
        num = pts.shape[0]
        labels = torch.full((num,), -1, dtype=torch.int64, device=device)
        nrm = _tensor(normals, device).reshape(num, 3)
        emb = None if embeddings is None else _tensor(embeddings, device).reshape(num, -1)
        # vertices with a non-finite value or a degenerate normal never join or seed a plane
        # (a zero normal would put every vertex at distance 0 of its hypothesis)
        length = nrm.norm(dim=1)
        valid = _finite_rows(pts) & torch.isfinite(length) & (length > 1e-6)
        if emb is not None:
            valid &= _finite_rows(emb)
        index = valid.nonzero().squeeze(1)
        if len(index):
            if len(index) < num:  # (all valid: the gathers would copy the same floats)
                pts, nrm, length = (x.index_select(0, index) for x in (pts, nrm, length))
                emb = None if emb is None else emb.index_select(0, index)
            pts = pts - pts.mean(dim=0, keepdim=True)
            nrm = nrm / length[:, None]
            pool = VertexSet(pts, nrm, emb)
            _ransac_loop(test, pool, index, labels, params, generator, progress)
    return _numpy(labels)


def _ransac_loop(test: InlierTest, pool: VertexSet, remaining: torch.Tensor, labels: torch.Tensor,
                 params: GroupingParams, generator: torch.Generator,
                 progress: ProgressCallback | None) -> None:
    """The sequential loop: writes plane numbers into ``labels`` in place; ``remaining`` is the
    vertex index of each pool entry (the pool and it shrink together)."""
    num = len(labels)
    n_hyp = int(params.hypotheses)
    device = pool.points_t.device
    workspace = _Workspace()
    kind = _builtin_kind(test)
    table = None
    if kind == "embedding" and pool.dim == 0:
        raise ValueError("the embedding inlier test needs per-vertex embeddings")
    if kind is not None:  # every vertex's seed row, once, indexed by vertex (as ``labels``)
        table = _seed_rows(kind, pool)
        if len(pool) < num:
            full = table.new_zeros((num, table.shape[1]))
            table = full.index_copy_(0, remaining, table)
    for k in range(int(params.max_planes)):
        r = remaining.shape[0]
        if r < params.min_inliers or r == 0:
            break
        seed_idx = torch.randint(r, (n_hyp,), generator=generator).to(device)
        seeds = rows = None
        if table is None:
            seeds = pool.take(seed_idx)
        else:
            rows = table.index_select(0, remaining.index_select(0, seed_idx))
        best, inl = select_hypothesis(test, seeds, pool, params, generator, workspace, rows,
                                      seed_idx)
        best_count = int(inl.sum())
        if best_count < params.min_inliers:
            break
        inside, keep = _split(inl)
        labels.index_fill_(0, remaining.index_select(0, inside), k)
        remaining = remaining.index_select(0, keep)
        pool = pool.take(keep)
        if progress is not None:
            progress(1.0 - remaining.shape[0] / num, f"plane {k + 1}: {best_count} vertices")


def _finite_rows(x: torch.Tensor) -> torch.Tensor:
    """(N,) bool: every entry of row ``n`` of the (N, C) ``x`` is finite. ``x * 0`` is 0 for a
    finite entry and NaN otherwise, so the row sum is finite exactly then (a third of the time
    of ``isfinite(x).all(dim=1)``, whose reduction over 3 columns is slow on CPU)."""
    return torch.isfinite((x * 0).sum(dim=1))


def _split(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The indices where ``mask`` (1-D bool) is True and where it is False (numpy's flatnonzero on
    the CPU: several times faster than torch's nonzero at these sizes)."""
    if mask.device.type == "cpu":
        m = mask.numpy()
        return torch.from_numpy(np.flatnonzero(m)), torch.from_numpy(np.flatnonzero(~m))
    return mask.nonzero().squeeze(1), (~mask).nonzero().squeeze(1)


def _plane_count(labels: np.ndarray) -> int:
    return int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0


def plane_statistics(labels, points, normals, embeddings=None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per plane: median normal (sign-consistent, unit), median offset, median embedding
    (``None`` without embeddings); arrays indexed by label 0..P-1."""
    labels = _numpy(labels, np.int64)
    num_planes = _plane_count(labels)
    plane_n, offsets = fit_planes(_numpy(points), _numpy(normals), labels, num_planes)
    plane_e = None
    if embeddings is not None:
        sel = labels >= 0
        plane_e = group_median(_numpy(embeddings, np.float64)[sel], labels[sel], num_planes)
    return plane_n, offsets, plane_e


def merge_planes(labels, points, normals, embeddings=None, method: str = "geometry",
                 params: GroupingParams | None = None) -> np.ndarray:
    """Merge planes whose median parameters meet the method's rule, transitively.

    geometry: ``n_i . n_j > merge_normal_dot_geometry`` and ``|d_i - d_j| < merge_offset_geometry``;
    embedding: ``||e_i - e_j|| < merge_embedding_distance`` and
    ``n_i . n_j > merge_normal_dot_embedding``. All pairs are tested at once; merged groups are the
    connected components of the pair graph, numbered in order of their smallest old id.
    """
    params = params or GroupingParams()
    labels = _numpy(labels, np.int64).copy()
    num_planes = _plane_count(labels)
    if num_planes < 2:
        return labels
    plane_n, offsets, plane_e = plane_statistics(
        labels, points, normals, embeddings if method == "embedding" else None)
    dots = plane_n @ plane_n.T
    if method == "geometry":
        adj = (dots > params.merge_normal_dot_geometry) & (
            np.abs(offsets[:, None] - offsets[None, :]) < params.merge_offset_geometry)
    elif method == "embedding":
        if plane_e is None:
            raise ValueError("merging by embedding needs per-vertex embeddings")
        dist = np.linalg.norm(plane_e[:, None, :] - plane_e[None, :, :], axis=2)
        adj = (dist < params.merge_embedding_distance) & (dots > params.merge_normal_dot_embedding)
    else:
        raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
    present = np.bincount(labels[labels >= 0], minlength=num_planes) > 0
    adj &= present[:, None] & present[None, :]
    _, comp = connected_components(coo_matrix(adj), directed=False)
    sel = labels >= 0
    labels[sel] = comp[labels[sel]]
    return labels


def _edges(edges) -> np.ndarray:
    return _numpy(edges, np.int64).reshape(-1, 2)


def split_connected_components(labels, edges) -> np.ndarray:
    """Split every plane into its connected components over mesh edges whose two ends carry that
    plane's label; each component gets its own id (numbered by its lowest vertex index)."""
    labels = _numpy(labels, np.int64).copy()
    num = len(labels)
    e = _numpy(edges).reshape(-1, 2)
    la, lb = labels[e[:, 0]], labels[e[:, 1]]
    e = e[(la >= 0) & (la == lb)]
    graph = coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(num, num))
    ncomp, comp = connected_components(graph, directed=True, connection="weak")
    sel = labels >= 0
    used = np.zeros(ncomp, dtype=bool)
    used[comp[sel]] = True
    new_id = np.cumsum(used) - 1  # components of labelled vertices, in order of lowest vertex
    labels[sel] = new_id[comp[sel]]
    return labels


def propagate_labels(labels, edges, features, rounds: int = 10) -> np.ndarray:
    """Grow labels along mesh edges into unlabelled vertices, ``rounds`` times.

    Each round, every unlabelled vertex with at least one labelled neighbour takes the label of
    the labelled neighbour whose feature (embedding; normal for the geometry method) is nearest
    to its own (ties: lower label). All vertices of a round are updated at once from the labels
    of the previous round. Stops early when nothing changes.
    """
    labels = _numpy(labels, np.int64).copy()
    feats = _numpy(features, np.float32).reshape(len(labels), -1)
    e = _edges(edges)
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    for _ in range(int(rounds)):
        cand = (labels[src] >= 0) & (labels[dst] < 0)
        if not cand.any():
            break
        s, d = src[cand], dst[cand]
        diff = feats[d] - feats[s]
        dist = np.einsum("ij,ij->i", diff, diff)
        lab = labels[s]
        order = np.lexsort((lab, dist, d))
        d_sorted = d[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = d_sorted[1:] != d_sorted[:-1]
        pick = order[first]
        labels[d[pick]] = lab[pick]
    return labels


def drop_small_planes(labels, min_vertices: int) -> np.ndarray:
    """Planes with fewer than ``min_vertices`` vertices become unlabelled (-1)."""
    labels = _numpy(labels, np.int64).copy()
    sel = labels >= 0
    if not sel.any():
        return labels
    counts = np.bincount(labels[sel])
    small = counts < min_vertices
    labels[sel & small[np.maximum(labels, 0)]] = -1
    return labels


def relabel_compact(labels) -> np.ndarray:
    """Renumber planes 0..P-1 by vertex count, largest first (ties: lower old id first); -1
    stays."""
    labels = _numpy(labels, np.int64).copy()
    sel = labels >= 0
    if not sel.any():
        return labels
    ids, inv, counts = np.unique(labels[sel], return_inverse=True, return_counts=True)
    order = np.lexsort((ids, -counts))
    rank = np.empty(len(ids), dtype=np.int64)
    rank[order] = np.arange(len(ids))
    labels[sel] = rank[inv]
    return labels


def group_planes(points, normals, edges, method: str = "geometry", embeddings=None,
                 params: GroupingParams | None = None,
                 progress: ProgressCallback | None = None, device=None,
                 views=None, join=None, colors=None, color_split=None) -> np.ndarray:
    """Group mesh vertices into planes: labels (V,) int64, 0..P-1 by size (largest first), -1 none.

    ``points`` (V,3), ``normals`` (V,3) unit vertex normals, ``edges`` (E,2) mesh edges, and for
    ``method="embedding"`` ``embeddings`` (V,C). Order (docs/METHOD.md, Grouping): sequential
    RANSAC -> merge -> connected components -> propagation (embedding method; geometry only if
    ``params.propagate_geometry``) -> planes under ``min_plane_vertices`` dropped -> compact ids.
    ``progress(fraction, message)`` is told how far it is; ``device`` runs RANSAC (default CPU).
    With keyframe ``views`` (depths, Ks, poses) and ``join`` (a
    :class:`~core.planes.occlusion.JoinParams`), coplanar parts whose gap no keyframe saw empty
    are joined right after the components split, and islands a hole in the mesh cut off a
    plane rejoin its nearest larger part (``join.fragment_gap``; core/planes/occlusion.py). With
    ``params.refit_rounds`` > 0 all vertices are then relabelled together, by ICM on a data cost
    plus a smoothness term over mesh edges (core/planes/refit.py). With per-vertex ``colors``
    (a ``(lab (V,3), views_count (V,))`` pair from :func:`~core.planes.appearance.vertex_colors`)
    and ``color_split`` (a :class:`~core.planes.appearance.ColorParams`), touching coplanar planes
    of one colour are joined (before the small planes are dropped) and regions of a plane whose
    colour sets them apart get planes of their own (after; core/planes/appearance.py). Last,
    with ``views`` and ``join.support_distance`` > 0, the floor's plane takes the unlabelled and
    rounded-corner vertices lying on it (core/planes/support.py).
    """
    params = params or GroupingParams()
    if method not in METHODS:
        raise ValueError(f"unknown grouping method {method!r}; expected one of {METHODS}")
    if method == "embedding" and embeddings is None:
        raise ValueError("method='embedding' needs per-vertex embeddings")
    pts = _numpy(points, np.float32).reshape(-1, 3)
    nrm = _numpy(normals, np.float32).reshape(-1, 3)
    if nrm.shape != pts.shape:
        raise ValueError(f"normals {nrm.shape} do not match points {pts.shape}")
    emb = None
    if method == "embedding":
        emb = _numpy(embeddings, np.float32).reshape(len(pts), -1)

    def report(fraction: float, message: str) -> None:
        if progress is not None:
            progress(fraction, message)

    report(0.0, "sequential RANSAC")
    labels = sequential_ransac(pts, nrm, method, params, embeddings=emb, device=device,
                               progress=lambda f, m: report(0.85 * f, m))
    report(0.86, "merging planes")
    labels = merge_planes(labels, pts, nrm, emb, method, params)
    report(0.9, "splitting connected components")
    planes = labels
    labels = split_connected_components(labels, edges)
    if views is not None and join is not None:
        from .occlusion import join_occluded_parts, rejoin_fragments

        report(0.92, "joining parts an occluder separates")
        labels = join_occluded_parts(labels, pts, nrm, views, emb, join, params.seed)
        if join.fragment_gap > 0:
            labels = rejoin_fragments(labels, planes, pts, views, params.min_plane_vertices,
                                      join.fragment_gap, join.seen_margin,
                                      join.fragment_min_vertices)
    if params.refit_rounds > 0:
        from .refit import RefitParams, refit_labels

        report(0.93, "refitting all planes together")
        labels = refit_labels(labels, pts, nrm, edges, emb, RefitParams(
            rounds=params.refit_rounds, smoothness=params.refit_smoothness))
    if method == "embedding":
        report(0.94, "propagating labels")
        labels = propagate_labels(labels, edges, emb, params.propagation_rounds)
    elif params.propagate_geometry:
        report(0.94, "propagating labels")
        labels = propagate_labels(labels, edges, nrm, params.propagation_rounds)
    if colors is not None and color_split is not None:
        from .appearance import apply_colors

        report(0.96, "joining planes by colour")
        labels = apply_colors(labels, pts, nrm, _edges(edges), colors[0], colors[1], color_split,
                              views, join, split=False)
    labels = drop_small_planes(labels, params.min_plane_vertices)
    if colors is not None and color_split is not None:
        report(0.97, "splitting planes by colour")
        labels = apply_colors(labels, pts, nrm, _edges(edges), colors[0], colors[1], color_split,
                              views, join, joins=False, embeddings=emb)
    if views is not None and join is not None and join.support_distance > 0:
        from .support import SupportParams, join_support_plane

        labels = join_support_plane(labels, pts, nrm, views.poses,
                                    SupportParams(distance=join.support_distance,
                                                  min_island=params.min_plane_vertices),
                                    edges=_edges(edges))
    labels = relabel_compact(labels)
    report(1.0, f"{_plane_count(labels)} planes")
    return labels
