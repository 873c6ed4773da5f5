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
the free space), and ``unlabelled_cost`` for "no plane". With per-vertex colours (the colour
step's border refit, core/planes/appearance.py) the cost also has
``color_weight * min(||c_i - c_l||^2 / color_scale^2, color_cap)``, c_l the plane's median
CIELAB colour (lightness weighted), capped so that one odd vertex (a shadow, a stripe) costs at
most that; ``keep_unlabelled`` then lets vertices move only between planes, and ``parallel_dot``
lets a vertex its own plane cannot hold move only to a near-parallel plane (a floor's rounded
foot stays for the support plane). Each round is one vectorised ICM pass: every vertex
considers its own label, "none" and its mesh neighbours' labels, and takes the cheapest (data +
smoothness against the neighbours' current labels). Only a vertex that gains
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
    color_weight: float = 0.0        # with per-vertex colours: weight of the colour term
    color_scale: float = 18.0        # CIELAB distance (lightness weighted) that costs 1
    color_cap: float = 1.0           # the colour term is at most this (x color_weight)
    lightness_weight: float = 0.5    # weight of the lightness difference in that distance
    keep_unlabelled: bool = False    # True: vertices only move between planes, "none" stays
    parallel_dot: float = 0.0        # > 0: a vertex infeasible on its own plane only moves to
    #                                  a plane whose normal is this parallel to it (|dot|)


def _plane_costs(idx: np.ndarray, lab: np.ndarray, points, normals, embeddings, plane_n,
                 plane_d, plane_e, params: RefitParams, colors=None, plane_c=None
                 ) -> np.ndarray:
    """Data cost D_idx(lab) for pairs (vertex idx, plane lab >= 0 or -1); with ``colors`` (V,3,
    weighted CIELAB, NaN where unseen) and the planes' ``plane_c``, plus the capped colour term."""
    cost = np.full(len(idx), np.inf if params.keep_unlabelled else params.unlabelled_cost)
    m = lab >= 0
    i, k = idx[m], lab[m]
    dist = np.abs(np.einsum("ij,ij->i", points[i], plane_n[k]) + plane_d[k])
    dot = np.einsum("ij,ij->i", normals[i], plane_n[k])
    c = (dist / params.sigma) ** 2 + params.normal_weight * (1.0 - dot) / (1.0 - params.normal_dot)
    if embeddings is not None and plane_e is not None:
        de = embeddings[i] - plane_e[k]
        c += params.embedding_weight * np.einsum("ij,ij->i", de, de) / params.embedding_scale ** 2
    if colors is not None and plane_c is not None:
        dc = colors[i] - plane_c[k]
        term = np.minimum(np.einsum("ij,ij->i", dc, dc) / params.color_scale ** 2,
                          params.color_cap)
        c += params.color_weight * np.nan_to_num(term, nan=0.0)
    c[(dist > params.max_distance) | (dot < params.normal_dot)] = np.inf
    cost[m] = c
    return cost


def _neighbour_label_counts(src: np.ndarray, dst: np.ndarray, labels: np.ndarray, base: int):
    """Per (vertex, label) key ``v * base + (label + 1)``: how many of v's neighbours carry it."""
    keys, counts = np.unique(src * base + (labels[dst] + 1), return_counts=True)
    return keys, counts


def _may_move(labels, src, dst, degree, points, normals, feats, planes,
              params: RefitParams) -> np.ndarray:
    """Vertices whose best candidate can differ from their label: those with a neighbour of
    another label, and those whose own plane costs more than "none" with every edge cut. Every
    other vertex keeps its label in an ICM pass, so leaving it out changes nothing but the time."""
    border = np.zeros(len(labels), dtype=bool)
    border[src[labels[src] != labels[dst]]] = True
    own = _costs(np.arange(len(labels)), labels, points, normals, feats, planes, params)
    return border | ((labels >= 0) & (own >= params.unlabelled_cost
                                      + params.smoothness * degree))


def _costs(idx, lab, points, normals, feats, planes, params: RefitParams) -> np.ndarray:
    plane_n, plane_d, plane_e, plane_c = planes
    return _plane_costs(idx, lab, points, normals, feats[0], plane_n, plane_d, plane_e, params,
                        feats[1], plane_c)


def _icm_pass(labels: np.ndarray, movable: np.ndarray, src, dst, degree, points, normals,
              feats, planes, params: RefitParams) -> int:
    """One synchronous pass over the ``movable`` vertices; returns how many changed."""
    base = len(planes[0]) + 1
    if params.keep_unlabelled:
        movable = movable & (labels >= 0)
    movable = movable & _may_move(labels, src, dst, degree, points, normals, feats, planes,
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
    cost = _costs(cand_v, cand_l, points, normals, feats, planes, params)
    cost = cost + params.smoothness * (degree[cand_v] - same)
    own = cand_l == labels[cand_v]
    own_cost = np.full(len(labels), np.inf)
    own_cost[cand_v[own]] = cost[own]
    if params.parallel_dot > 0:  # a vertex its plane cannot hold moves only within its surface
        cur = labels[cand_v]
        cross = (cand_l >= 0) & (cur >= 0) & ~own & ~np.isfinite(own_cost[cand_v])
        dot = np.abs(np.einsum("ij,ij->i", planes[0][cand_l[cross]], planes[0][cur[cross]]))
        cost[np.flatnonzero(cross)[dot < params.parallel_dot]] = np.inf
    order = np.lexsort((cand_l, cost, cand_v))
    first = np.ones(len(order), dtype=bool)
    first[1:] = cand_v[order][1:] != cand_v[order][:-1]
    best = order[first]
    v, lab, c = cand_v[best], cand_l[best], cost[best]
    move = (lab != labels[v]) & (c < own_cost[v] - params.min_gain)
    labels[v[move]] = lab[move]
    return int(move.sum())


def _fit(labels, points, normals, feats, num_planes):
    plane_n, plane_d = fit_planes(points, normals, labels, num_planes)
    medians = []
    for f in feats:
        ok = labels >= 0
        if f is not None and f.ndim == 2:
            ok &= ~np.isnan(f).any(axis=1)
        med = None if f is None else group_median(f[ok], labels[ok], num_planes)
        if med is not None:
            med[np.bincount(labels[ok], minlength=num_planes) == 0] = np.nan
        medians.append(med)
    return plane_n, plane_d, medians[0], medians[1]


def refit_labels(labels, points, normals, edges, embeddings=None,
                 params: RefitParams | None = None, colors=None, seen=None) -> np.ndarray:
    """Relabel vertices by ICM on the energy of the module doc; labels (V,) keep their ids
    (a plane may lose all its vertices; callers drop and compact afterwards). With per-vertex
    CIELAB ``colors`` (V,3) and ``params.color_weight`` > 0 the data cost has the capped colour
    term (vertices where ``seen`` is False have none)."""
    params = params or RefitParams()
    labels = np.asarray(labels, dtype=np.int64).copy()
    if not (labels >= 0).any() or params.rounds <= 0:
        return labels
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    emb = None if embeddings is None else np.asarray(embeddings, np.float64).reshape(len(points),
                                                                                     -1)
    feats = (emb, _weighted_colors(colors, seen, params, len(points)))
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    degree = np.bincount(src, minlength=len(labels))
    parity = (np.arange(len(labels)) % 2).astype(bool)
    num_planes = int(labels.max()) + 1
    for _ in range(int(params.rounds)):
        planes = _fit(labels, points, normals, feats, num_planes)
        changed = 0
        for cls in (parity, ~parity):
            changed += _icm_pass(labels, cls, src, dst, degree, points, normals, feats, planes,
                                 params)
        if changed == 0:
            break
    return labels


def _weighted_colors(colors, seen, params: RefitParams, num: int) -> np.ndarray | None:
    """Colours with the lightness weighted, NaN where not ``seen``; None without the term."""
    if colors is None or params.color_weight <= 0:
        return None
    c = np.asarray(colors, np.float64).reshape(num, 3) * np.array(
        [params.lightness_weight, 1.0, 1.0])
    if seen is not None:
        c[~np.asarray(seen, bool)] = np.nan
    return c
