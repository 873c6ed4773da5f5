"""Exact nearest-neighbour distances to points that lie on planes, fast also far from them.

scipy's cKDTree bounds its search by the split planes of its cells, not by the data's own boxes,
so a query far from a surface sampled on a 2-D sheet visits every cell within that distance: a
completion query 50 cm from the nearest predicted surface costs thousands of point visits (14 s
for 100k such queries here). The samples being evaluated lie on planes, so :class:`SurfaceIndex`
keeps one KD-tree per plane, built in that plane's own frame (PCA axes, normal last) where its
bounding box is flat: the box distance bounds every query tightly, far planes are skipped by a
vectorised box test, and the answer stays exact (a rotation keeps distances).

Queries closer than ``near`` to any point are answered first by one global tree (cheap at short
range); only the rest go plane by plane.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree


class _Group(NamedTuple):
    origin: np.ndarray  # (3,)
    axes: np.ndarray  # (3, 3) rows: local x, y, normal
    lo: np.ndarray  # (3,) local bounding box
    hi: np.ndarray
    tree: cKDTree  # over the points' local coordinates


def _split(members: np.ndarray, keys: np.ndarray) -> list[np.ndarray]:
    """``members`` split by the values of ``keys`` (same length), without a loop over members."""
    _, inverse = np.unique(keys, return_inverse=True)
    order = np.argsort(inverse.ravel(), kind="stable")
    bounds = np.searchsorted(inverse.ravel()[order], np.arange(inverse.max() + 2))
    return [members[order[bounds[i]:bounds[i + 1]]] for i in range(len(bounds) - 1)]


def _frame(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Origin, axes (rows; normal last) and thickness (std. dev. along the normal) of ``pts``."""
    origin = pts.mean(axis=0)
    if len(pts) < 3:
        return origin, np.eye(3), 0.0
    vals, vecs = np.linalg.eigh(np.cov((pts - origin).T))
    return origin, vecs[:, ::-1].T, float(np.sqrt(max(vals[0], 0.0)))


class SurfaceIndex:
    """Nearest-neighbour distances to ``points`` (N, 3), grouped by ``groups`` (N,) plane ids.

    Any grouping is exact; grouping by plane makes far queries cheap. A group that is not flat
    (thicker than ``flat`` along its normal: clutter, a wrongly merged "plane", or ``groups=None``)
    is split further into ``chunk``-metre grid cells, small enough to be nearly flat.
    """

    def __init__(self, points: np.ndarray, groups: np.ndarray | None = None, near: float = 0.05,
                 flat: float = 0.01, chunk: float = 0.5):
        self.points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        labels = np.zeros(len(self.points), np.int64) if groups is None else np.asarray(groups)
        self.near = near
        self._labels = np.unique(labels)
        self._subgroups: list[list[int]] = []  # per label: indices into self._groups
        self._groups: list[_Group] = []
        for members in (_split(np.arange(len(labels)), labels) if len(labels) else []):
            pts = self.points[members]
            origin, axes, thickness = _frame(pts)
            parts = [members]
            if thickness > flat:
                cells = np.floor(pts / chunk).astype(np.int64)
                parts = _split(members, cells @ np.array([1, 1 << 20, 1 << 40]))
            mine = []
            for part in parts:  # one step per plane (or cell of a non-flat group)
                if part is not members:
                    origin, axes, _ = _frame(self.points[part])
                local = (self.points[part] - origin) @ axes.T
                mine.append(len(self._groups))
                self._groups.append(
                    _Group(origin, axes, local.min(0), local.max(0), cKDTree(local)))
            self._subgroups.append(mine)
        self._tree: cKDTree | None = None  # over all points, built on first use

    def __len__(self) -> int:
        return len(self.points)

    def labels(self) -> np.ndarray:
        return self._labels

    def _refine(self, query: np.ndarray, best: np.ndarray, groups: list[int]) -> np.ndarray:
        """``best`` lowered to the distance to the nearest point of ``groups`` where closer."""
        for i in groups:  # one step per plane; the work inside is vectorised over queries
            g = self._groups[i]
            local = (query - g.origin) @ g.axes.T
            gap = np.maximum(np.maximum(g.lo - local, local - g.hi), 0.0)
            cand = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) < best**2)
            if len(cand):
                d, _ = g.tree.query(local[cand], k=1, distance_upper_bound=float(best[cand].max()),
                                    workers=-1)
                best[cand] = np.minimum(best[cand], d)
        return best

    def distances(self, query: np.ndarray, clip: float) -> np.ndarray:
        """(M,) distance from each query point to its nearest indexed point, clipped at ``clip``."""
        query = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        if len(query) == 0:
            return np.zeros(0)
        if len(self.points) == 0:
            return np.full(len(query), float(clip))
        if self._tree is None:
            self._tree = cKDTree(self.points)
        near = min(self.near, clip)
        d, _ = self._tree.query(query, k=1, distance_upper_bound=near, workers=-1)
        far = np.flatnonzero(~(d < near))
        if len(far):
            d[far] = self._refine(query[far], np.full(len(far), float(clip)),
                                  list(range(len(self._groups))))
        return np.minimum(d, clip)

    def group_distances(self, query: np.ndarray, label: int, clip: float) -> np.ndarray:
        """(M,) distance from each query point to the nearest point of group ``label`` only."""
        query = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        i = int(np.searchsorted(self._labels, label))
        if i >= len(self._labels) or self._labels[i] != label:
            return np.full(len(query), float(clip))
        best = self._refine(query, np.full(len(query), float(clip)), self._subgroups[i])
        return np.minimum(best, clip)
