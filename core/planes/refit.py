"""Global refit of all planes together: energy-based relabelling of the vertices (docs/METHOD.md,
Grouping).

Sequential RANSAC is greedy: the first plane takes every vertex within ``r_d`` that passes its
tests, including the band of a neighbouring plane along their crease, and no later plane can take
it back. :func:`refit_labels` lowers one energy over all vertices and planes at once,

    E(L) = sum_i D_i(L_i) + smoothness * #{mesh edges (i, j): L_i != L_j}

with the data cost of vertex ``i`` on plane ``l``

    D_i(l) = (dist_il / sigma)^2 + normal_weight * (1 - n_i . n_l) / (1 - normal_dot)
             [+ embedding_weight * ||e_i - e_l||^2 / embedding_scale^2, embedding method]

infinite where ``dist_il > max_distance`` or ``n_i . n_l < normal_dot`` (signed: mesh normals face
the free space), and ``unlabelled_cost`` for "no plane". Each round is one vectorised ICM pass:
every vertex considers its own label, "none" and its mesh neighbours' labels, and takes the
cheapest (data + smoothness against the neighbours' current labels). Only a vertex that gains
more than ``min_gain`` moves, and each round moves the even-numbered vertices, then the odd ones
(so about half of a vertex's neighbours keep their labels while it moves), which damps two
neighbours swapping labels back and forth. Planes are refitted (median normal and offset, median
embedding) between rounds. No new plane is created here; a plane may only grow from a neighbour,
so parts the occlusion join made one stay one label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .planarize import fit_planes, group_median


@dataclass
class RefitParams:
    """Energy-based relabelling (defaults chosen on ``val2``, docs/METHOD.md)."""

    rounds: int = 4                  # ICM rounds (each: both parity classes, then a refit)
    sigma: float = 0.02              # m: distance scale of the data cost
    max_distance: float = 0.10       # m: farther from a plane is infeasible (r_d)
    normal_dot: float = 0.8          # signed n_i . n_l below this is infeasible
    normal_weight: float = 1.0
    embedding_weight: float = 1.0    # embedding method only
    embedding_scale: float = 0.5     # embedding distance that costs embedding_weight
    unlabelled_cost: float = 4.0     # cost of "no plane"
    smoothness: float = 1.0          # per mesh edge whose ends differ
    min_gain: float = 1e-6


def _plane_costs(idx: np.ndarray, lab: np.ndarray, points, normals, embeddings, plane_n,
                 plane_d, plane_e, params: RefitParams) -> np.ndarray:
    """Data cost D_idx(lab) for pairs (vertex idx, plane lab >= 0 or -1)."""
    cost = np.full(len(idx), params.unlabelled_cost, dtype=np.float64)
    m = lab >= 0
    i, k = idx[m], lab[m]
    dist = np.abs(np.einsum("ij,ij->i", points[i], plane_n[k]) + plane_d[k])
    dot = np.einsum("ij,ij->i", normals[i], plane_n[k])
    c = (dist / params.sigma) ** 2 + params.normal_weight * (1.0 - dot) / (1.0 - params.normal_dot)
    if embeddings is not None and plane_e is not None:
        de = embeddings[i] - plane_e[k]
        c += params.embedding_weight * np.einsum("ij,ij->i", de, de) / params.embedding_scale ** 2
    c[(dist > params.max_distance) | (dot < params.normal_dot)] = np.inf
    cost[m] = c
    return cost


def _neighbour_label_counts(src: np.ndarray, dst: np.ndarray, labels: np.ndarray, base: int):
    """Per (vertex, label) key ``v * base + (label + 1)``: how many of v's neighbours carry it."""
    keys, counts = np.unique(src * base + (labels[dst] + 1), return_counts=True)
    return keys, counts


def _may_move(labels, src, dst, degree, points, normals, embeddings, planes,
              params: RefitParams) -> np.ndarray:
    """Vertices whose best candidate can differ from their label: those with a neighbour of
    another label, and those whose own plane costs more than "none" with every edge cut. Every
    other vertex keeps its label in an ICM pass, so leaving it out changes nothing but the time."""
    border = np.zeros(len(labels), dtype=bool)
    border[src[labels[src] != labels[dst]]] = True
    own = _plane_costs(np.arange(len(labels)), labels, points, normals, embeddings, *planes,
                       params)
    return border | ((labels >= 0) & (own >= params.unlabelled_cost
                                      + params.smoothness * degree))


def _icm_pass(labels: np.ndarray, movable: np.ndarray, src, dst, degree, points, normals,
              embeddings, planes, params: RefitParams) -> int:
    """One synchronous pass over the ``movable`` vertices; returns how many changed."""
    plane_n, plane_d, plane_e = planes
    num_planes = len(plane_n)
    base = num_planes + 1
    movable = movable & _may_move(labels, src, dst, degree, points, normals, embeddings, planes,
                                  params)
    e = movable[src]
    keys, counts = _neighbour_label_counts(src[e], dst[e], labels, base)
    # candidates: (v, own label), (v, none), (v, each neighbour's label)
    mv = np.flatnonzero(movable)
    cand_v = np.concatenate([mv, mv, src[e]])
    cand_l = np.concatenate([labels[mv], np.full(len(mv), -1), labels[dst[e]]])
    ck = np.unique(cand_v * base + (cand_l + 1))
    cand_v, cand_l = ck // base, ck % base - 1
    pos = np.searchsorted(keys, ck)
    pos = np.minimum(pos, len(keys) - 1)
    same = np.where(keys[pos] == ck, counts[pos], 0)
    cost = _plane_costs(cand_v, cand_l, points, normals, embeddings, plane_n, plane_d, plane_e,
                        params)
    cost = cost + params.smoothness * (degree[cand_v] - same)
    own = cand_l == labels[cand_v]
    own_cost = np.full(len(labels), np.inf)
    own_cost[cand_v[own]] = cost[own]
    order = np.lexsort((cand_l, cost, cand_v))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cand_v[order][1:] != cand_v[order][:-1]
    best = order[first]
    v, lab, c = cand_v[best], cand_l[best], cost[best]
    move = (lab != labels[v]) & (c < own_cost[v] - params.min_gain)
    labels[v[move]] = lab[move]
    return int(move.sum())


def _fit(labels, points, normals, embeddings, num_planes):
    plane_n, plane_d = fit_planes(points, normals, labels, num_planes)
    plane_e = None
    if embeddings is not None:
        sel = labels >= 0
        plane_e = group_median(embeddings[sel], labels[sel], num_planes)
    return plane_n, plane_d, plane_e


def refit_labels(labels, points, normals, edges, embeddings=None,
                 params: RefitParams | None = None) -> np.ndarray:
    """Relabel vertices by ICM on the energy of the module doc; labels (V,) keep their ids
    (a plane may lose all its vertices; callers drop and compact afterwards)."""
    params = params or RefitParams()
    labels = np.asarray(labels, dtype=np.int64).copy()
    if not (labels >= 0).any() or params.rounds <= 0:
        return labels
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    emb = None if embeddings is None else np.asarray(embeddings, np.float64).reshape(len(points),
                                                                                     -1)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    degree = np.bincount(src, minlength=len(labels))
    parity = (np.arange(len(labels)) % 2).astype(bool)
    num_planes = int(labels.max()) + 1
    for _ in range(int(params.rounds)):
        planes = _fit(labels, points, normals, emb, num_planes)
        changed = 0
        for cls in (parity, ~parity):
            changed += _icm_pass(labels, cls, src, dst, degree, points, normals, emb, planes,
                                 params)
        if changed == 0:
            break
    return labels
