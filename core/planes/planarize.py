"""Plane fitting and planarization of a labelled mesh (docs/METHOD.md, Planarize).

- :func:`fit_planes`: per plane, normal = normalised component-wise median of its vertices'
  normals (made sign-consistent first), offset ``d = -median(p . n)``; plane equation
  ``n . x + d = 0`` (docs/CONTRACTS.md).
- :func:`planarize`: every labelled vertex is projected onto its plane; unlabelled vertices, faces
  touching two labels or an unlabelled vertex, and vertices no kept face references are removed
  (hence the gaps between planes in the output).

Vectorised numpy: vertices are grouped by one sort by label; the only Python loop runs over planes
(one linear-time median per plane). Plane ids are kept as given, so the per-plane arrays of
:class:`PlanarResult` are indexed by the same ids as ``labels``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _as_labels(labels, n: int) -> np.ndarray:
    labels = np.asarray(labels).astype(np.int64, copy=False).reshape(-1)
    if labels.shape[0] != n:
        raise ValueError(f"labels has {labels.shape[0]} entries for {n} vertices")
    return labels


class _Groups:
    """Rows grouped by label: one stable sort, then contiguous segments per present group."""

    def __init__(self, labels: np.ndarray, num_groups: int):
        self.order = np.argsort(labels, kind="stable")
        self.counts = np.bincount(labels, minlength=num_groups)[:num_groups]
        self.bounds = np.concatenate([[0], np.cumsum(self.counts)])
        self.present = np.flatnonzero(self.counts)
        self.starts = self.bounds[self.present]

    def medians(self, grouped: np.ndarray) -> np.ndarray:
        """Column-wise median per present group of rows already in group order, (G, C): what
        ``np.median(grouped[s:e], axis=0)`` gives for each segment, from one sort per column
        (a loop over segments costs a NumPy call per plane, thousands per refit)."""
        grouped = np.asarray(grouped, dtype=np.float64).reshape(len(grouped), -1)
        seg = np.repeat(np.arange(len(self.present)), self.counts[self.present])
        count = self.counts[self.present]
        lo = self.starts + (count - 1) // 2
        hi = self.starts + count // 2
        out = np.empty((len(self.present), grouped.shape[1]), dtype=np.float64)
        for c in range(grouped.shape[1]):
            v = grouped[np.lexsort((grouped[:, c], seg)), c]
            out[:, c] = np.where(lo == hi, v[lo], (v[lo] + v[hi]) / 2.0)
        return out


def group_median(values: np.ndarray, labels: np.ndarray, num_groups: int) -> np.ndarray:
    """Component-wise median of ``values`` (N,C) or (N,) per group ``labels`` (N,) in
    0..num_groups-1, exactly ``np.median`` over each group's rows. Empty groups give 0.

    One sort by label, then one sort per column within the groups (:meth:`_Groups.medians`)."""
    values = np.asarray(values, dtype=np.float64)
    squeeze = values.ndim == 1
    values = values.reshape(len(values), -1)
    labels = np.asarray(labels, dtype=np.int64)
    out = np.zeros((num_groups, values.shape[1]), dtype=np.float64)
    if len(labels) and num_groups:
        groups = _Groups(labels, num_groups)
        out[groups.present] = groups.medians(values[groups.order])
    return out[:, 0] if squeeze else out


def fit_planes(points, normals, labels, num_planes: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Fit one plane per label: ``(plane_normals (P,3) float64 unit, offsets (P,) float64)``.

    ``labels`` (V,) int, -1 = no plane; ``P = labels.max() + 1`` unless ``num_planes`` is given.

    - Sign consistency: the plane's reference axis is the principal axis of ``sum n n^T`` over
      its vertices (blind to each normal's sign), oriented along the majority of its normals;
      vertex normals pointing against it are flipped.
    - Normal = normalised component-wise median of those normals (the reference axis if the
      median vanishes); offset ``d = -median(p . n)``.
    - Planes without vertices get a zero normal and offset.

    Vectorised over vertices and planes (one sort by label, segment sums, sorted medians).
    """
    points = np.asarray(points).reshape(-1, 3)
    labels = _as_labels(labels, len(points))
    normals = np.asarray(normals).reshape(-1, 3)
    if num_planes is None:
        num_planes = int(labels.max()) + 1 if len(labels) else 0
    plane_n = np.zeros((num_planes, 3), dtype=np.float64)
    offsets = np.zeros(num_planes, dtype=np.float64)
    sel = labels >= 0
    if num_planes == 0 or not sel.any():
        return plane_n, offsets
    lab = labels[sel]
    groups = _Groups(lab, num_planes)
    idx = np.flatnonzero(sel)[groups.order]
    n = normals[idx].astype(np.float64)
    p = points[idx].astype(np.float64)
    counts = groups.counts[groups.present]

    a, b = [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]
    c6 = np.add.reduceat(n[:, a] * n[:, b], groups.starts, axis=0)
    cov = c6[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
    ref = np.linalg.eigh(cov)[1][:, :, 2]  # eigenvector of the largest eigenvalue
    dots = np.einsum("ij,ij->i", n, np.repeat(ref, counts, axis=0))
    votes = np.add.reduceat(np.sign(dots), groups.starts)
    sign = np.where(votes < 0, -1.0, 1.0)
    ref *= sign[:, None]
    flip = dots * np.repeat(sign, counts) < 0
    n[flip] *= -1.0

    med = groups.medians(n)
    norm = np.linalg.norm(med, axis=1, keepdims=True)
    nn = np.where(norm > 1e-8, med / np.maximum(norm, 1e-300), ref)
    plane_n[groups.present] = nn
    dist = np.einsum("ij,ij->i", p, np.repeat(nn, counts, axis=0))
    offsets[groups.present] = -groups.medians(dist)[:, 0]
    return plane_n, offsets


@dataclass
class PlanarResult:
    """A planarized mesh and its planes; per-plane arrays are indexed by plane id.

    ``vertices`` (V',3) float32, all exactly on their plane; ``faces`` (F',3) int32 into
    ``vertices``; ``plane_id`` (V',) int64. Per plane (P = number of ids in the input labels):
    ``normals`` (P,3) and ``offsets`` (P,) with ``n . x + d = 0``; ``centroids`` (P,3)
    (area-weighted over the plane's kept triangles, or the mean of its projected vertices when
    none is kept); ``areas`` (P,) m^2 (sum of its kept triangles' areas); ``vertex_counts`` (P,)
    (its vertices in the output). A plane whose faces were all removed keeps its entry with area 0
    and count 0.
    """

    vertices: np.ndarray
    faces: np.ndarray
    plane_id: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    centroids: np.ndarray
    areas: np.ndarray
    vertex_counts: np.ndarray
    source_index: np.ndarray | None = None  # (V',) index of each output vertex in the input

    @property
    def num_planes(self) -> int:
        return len(self.normals)


def planarize(vertices, faces, normals, labels) -> PlanarResult:
    """Project each labelled vertex onto its plane and keep only single-plane faces.

    ``vertices`` (V,3), ``faces`` (F,3), ``normals`` (V,3) vertex normals, ``labels`` (V,) plane
    ids (-1 = none). Plane parameters come from :func:`fit_planes`. Faces touching two labels or an
    unlabelled vertex are removed, then vertices no kept face references; faces are re-indexed.
    """
    vertices = np.asarray(vertices).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    labels = _as_labels(labels, len(vertices))
    num_planes = int(labels.max()) + 1 if len(labels) else 0
    plane_n, offsets = fit_planes(vertices, normals, labels, num_planes)

    p = vertices.astype(np.float64)
    lab_v = labels >= 0
    proj = p.copy()
    if lab_v.any():
        n_v = plane_n[labels[lab_v]]
        dist = np.einsum("ij,ij->i", p[lab_v], n_v) + offsets[labels[lab_v]]
        proj[lab_v] = p[lab_v] - dist[:, None] * n_v

    if len(faces):
        fl = labels[faces]
        keep_f = (fl[:, 0] >= 0) & (fl[:, 0] == fl[:, 1]) & (fl[:, 0] == fl[:, 2])
    else:
        keep_f = np.zeros(0, dtype=bool)
    kept = faces[keep_f]
    used = np.zeros(len(vertices), dtype=bool)
    used[kept.reshape(-1)] = True
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(int(used.sum()))
    out_faces = remap[kept].astype(np.int32)
    out_vertices = proj[used]
    out_vertices32 = out_vertices.astype(np.float32)
    plane_id = labels[used]

    face_plane = labels[kept[:, 0]] if len(kept) else np.zeros(0, dtype=np.int64)
    tri = out_vertices[out_faces.astype(np.int64)] if len(kept) else np.zeros((0, 3, 3))
    tri_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    areas = np.bincount(face_plane, weights=tri_area, minlength=num_planes)
    tri_c = tri.mean(axis=1) if len(kept) else np.zeros((0, 3))
    wsum = np.stack([np.bincount(face_plane, weights=tri_c[:, k] * tri_area, minlength=num_planes)
                     for k in range(3)], axis=1)
    lab_sel = labels[lab_v]
    vcount_in = np.bincount(lab_sel, minlength=num_planes)
    vmean = np.stack([np.bincount(lab_sel, weights=proj[lab_v, k], minlength=num_planes)
                      for k in range(3)], axis=1) / np.maximum(vcount_in, 1)[:, None]
    centroids = np.where(areas[:, None] > 0, wsum / np.maximum(areas, 1e-300)[:, None], vmean)
    vertex_counts = np.bincount(plane_id, minlength=num_planes).astype(np.int64)
    return PlanarResult(vertices=out_vertices32, faces=out_faces,
                        plane_id=plane_id.astype(np.int64),
                        normals=plane_n, offsets=offsets, centroids=centroids, areas=areas,
                        vertex_counts=vertex_counts, source_index=np.flatnonzero(used))
