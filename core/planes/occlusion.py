"""Join the parts of one plane that an occluder separates (docs/METHOD.md, Grouping).

Connected components over mesh edges cut a plane wherever something in front of it hides a band
of it: the floor under a bed, a wall behind a wardrobe. Nothing says those parts are different
planes. :func:`join_occluded_parts` joins two parts when

- they are coplanar: signed normal dot above ``normal_dot`` and each part's centre within
  ``offset`` of the other part's plane (tighter than the merge rule, which lets a 15 cm step
  merge with the floor before components split them again);
- for the embedding method, their median embeddings are within ``embedding_distance``;
- the gap between them is hidden: points sampled on the plane along the shortest segments between
  the two parts are checked against every keyframe depth map. A point is *seen empty* when a
  camera that looks at it measures depth beyond it (by more than ``seen_margin``): the camera saw
  through the plane there. If more than ``max_seen_fraction`` of the gap points were seen empty
  (two same-height tables with the floor visible between them) the parts stay apart; points
  behind surface or outside every view count as hidden.

The offset test widens with the parts' own roughness: ``offset + offset_spread * (s_i + s_j)``,
``s`` a part's robust spread about its plane (1.4826 x the median distance), so two parts of one
wall fused from noisy depth (whose error grows with depth) are still coplanar while exact-depth
parts keep the 3 cm test.

:func:`rejoin_fragments` runs after the join: noisy depth leaves holes of a voxel or two in a fused
surface, and the components split cuts a plane's islands off along them; an island smaller than
a plane (``min_vertices``) whose nearest vertex of a larger part of the same RANSAC plane is within
``fragment_gap`` joins that part unless the keyframes saw through the middle of that gap.

Parts are joined transitively (connected components of the accepted pairs). Vectorised numpy /
scipy; the loops run over candidate pairs (parts of similar planes) and keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .planarize import fit_planes, group_median


class Views(Protocol):
    """Keyframe depth maps: ``depths`` (K,H,W) metres (0 invalid), ``Ks`` (K,3,3), ``poses``
    (K,4,4) camera-to-world, in the mesh's frame (core.depth.keyframes.DepthFrames is one)."""

    depths: np.ndarray
    Ks: np.ndarray
    poses: np.ndarray


@dataclass
class JoinParams:
    """Occlusion-aware joining of coplanar parts (defaults chosen on ``val``, docs/METHOD.md)."""

    normal_dot: float = 0.95          # signed dot of the two parts' plane normals
    offset: float = 0.03              # m: each part's centre to the other part's plane
    embedding_distance: float = 0.5   # embedding method: median embeddings closer than this
    max_gap: float = 3.0              # m: parts farther apart than this are not tested
    min_vertices: int = 20            # smaller parts are left as they are
    seen_margin: float = 0.10         # m: depth beyond a gap point by more than this = seen empty
    max_seen_fraction: float = 0.1    # parts stay apart when more of their gap was seen empty
    min_covered_fraction: float = 0.5  # ... or when less of it was seen behind or at surface
    min_gap: float = 0.1              # m: closer parts touch (a crease, a proud panel): no gap
    segments: int = 8                 # shortest segments sampled per pair
    step: float = 0.04                # m: spacing of the gap points along a segment
    query_vertices: int = 4000        # at most this many vertices of a part query the other's tree
    support_distance: float = 0.0     # m: on the floor this close: joins it (support.py; 0 off)
    offset_spread: float = 0.0        # offset test + this x the two parts' spreads (0: fixed)
    fragment_gap: float = 0.0         # m: an island this near a larger part joins it (0: off)
    fragment_min_vertices: int = 10   # ... if it has at least this many vertices (crumbs stay out)


def _part_planes(labels: np.ndarray, points: np.ndarray, normals: np.ndarray, num: int):
    plane_n, offsets = fit_planes(points, normals, labels, num)
    sel = labels >= 0
    counts = np.bincount(labels[sel], minlength=num)
    centres = np.stack([np.bincount(labels[sel], weights=points[sel, k], minlength=num)
                        for k in range(3)], axis=1) / np.maximum(counts, 1)[:, None]
    return plane_n, offsets, centres, counts


def part_spreads(labels: np.ndarray, points: np.ndarray, plane_n: np.ndarray,
                 offsets: np.ndarray, num: int) -> np.ndarray:
    """(num,) robust spread of each part about its plane: 1.4826 x the median |n . p + d| of its
    vertices (the standard deviation for Gaussian noise); 0 for empty parts."""
    sel = labels >= 0
    lab = labels[sel]
    res = np.abs(np.einsum("ij,ij->i", points[sel], plane_n[lab]) + offsets[lab])
    return 1.4826 * group_median(res, lab, num)


def candidate_pairs(plane_n: np.ndarray, offsets: np.ndarray, centres: np.ndarray,
                    ok: np.ndarray, params: JoinParams, plane_e: np.ndarray | None = None,
                    spread: np.ndarray | None = None) -> np.ndarray:
    """(M,2) part pairs i < j that are coplanar (and, with embeddings, close in embedding).
    With ``spread`` (per part, :func:`part_spreads`) the offset test is ``params.offset +
    params.offset_spread * (spread_i + spread_j)``."""
    dots = plane_n @ plane_n.T
    # distance of part j's centre to part i's plane, both ways
    dist = np.abs(centres @ plane_n.T + offsets[None, :])  # [j, i]
    tol = params.offset
    if spread is not None and params.offset_spread > 0:
        tol = params.offset + params.offset_spread * (spread[:, None] + spread[None, :])
    adj = (dots > params.normal_dot) & (dist < tol) & (dist.T < tol)
    if plane_e is not None:
        edist = np.linalg.norm(plane_e[:, None, :] - plane_e[None, :, :], axis=2)
        adj &= edist < params.embedding_distance
    adj &= ok[:, None] & ok[None, :]
    i, j = np.nonzero(np.triu(adj, 1))
    return np.stack([i, j], axis=1)


def gap_points(a_pts: np.ndarray, b_pts: np.ndarray, tree_a: cKDTree, normal: np.ndarray,
               offset: float, params: JoinParams, rng: np.random.Generator
               ) -> tuple[np.ndarray, float]:
    """Points on the plane ``normal . x + offset = 0`` along the ``params.segments`` shortest
    segments from part B's vertices to part A's, ends left out; and the shortest gap (m)."""
    if len(b_pts) > params.query_vertices:
        b_pts = b_pts[rng.choice(len(b_pts), params.query_vertices, replace=False)]
    dist, idx = tree_a.query(b_pts, k=1)
    gap = float(dist.min())
    if gap > params.max_gap:
        return np.zeros((0, 3)), gap
    best = np.argsort(dist, kind="stable")[:params.segments]
    starts, ends, lengths = a_pts[idx[best]], b_pts[best], dist[best]
    n_steps = int(np.ceil(lengths.max() / params.step)) + 1
    t = np.linspace(0.0, 1.0, n_steps)
    pts = starts[:, None, :] + t[None, :, None] * (ends - starts)[:, None, :]
    along = t[None, :] * lengths[:, None]
    inner = (along > 1.5 * params.step) & (along < lengths[:, None] - 1.5 * params.step)
    pts = pts[inner]
    pts = pts - (pts @ normal + offset)[:, None] * normal[None, :]
    return pts, gap


def project_to_pixels(points: np.ndarray, K: np.ndarray, pose: np.ndarray,
                      shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """World ``points`` (M, 3) in a keyframe (``K``, camera-to-world ``pose``, image ``shape``):
    (M,) rounded pixel ``u``, ``v``, camera depth ``z`` and ``inside`` (in front and in the
    image)."""
    cam = (points - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = np.round(K[0, 0] * cam[:, 0] / zs + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * cam[:, 1] / zs + K[1, 2]).astype(np.int64)
    inside = front & (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    return u, v, z, inside


def gap_evidence(points: np.ndarray, views: Views, margin: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per point (M,): ``empty``, some keyframe that looks at it measures depth more than
    ``margin`` beyond it (the camera saw through it); ``covered``, some keyframe measures
    surface in front of it or at it (an occluder, or a surface on the plane that neither part
    took)."""
    empty = np.zeros(len(points), dtype=bool)
    covered = np.zeros(len(points), dtype=bool)
    if len(points) == 0:
        return empty, covered
    depths = np.asarray(views.depths)
    _, h, w = depths.shape
    for depth, K, pose in zip(depths, np.asarray(views.Ks), np.asarray(views.poses)):
        u, v, z, inside = project_to_pixels(points, K, pose, (h, w))
        d = np.zeros(len(points), dtype=np.float64)
        d[inside] = depth[v[inside], u[inside]]
        seen = inside & (d > 0)
        empty |= seen & (d > z + margin)
        covered |= seen & (d <= z + margin)
    return empty, covered


def seen_empty(points: np.ndarray, views: Views, margin: float) -> np.ndarray:
    """(M,) True where some keyframe saw through the point (:func:`gap_evidence`)."""
    return gap_evidence(points, views, margin)[0]


def join_occluded_parts(labels, points, normals, views: Views, embeddings=None,
                        params: JoinParams | None = None, seed: int = 0) -> np.ndarray:
    """Labels (V,) with coplanar parts whose gap is hidden from every keyframe given one id
    (module doc). ``labels`` are part ids (-1 none), e.g. after connected components; the
    result numbers the joined groups by their smallest part id, unlabelled vertices stay -1."""
    params = params or JoinParams()
    labels = np.asarray(labels, dtype=np.int64).copy()
    sel = labels >= 0
    if not sel.any():
        return labels
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    num = int(labels.max()) + 1
    plane_n, offsets, centres, counts = _part_planes(labels, points, normals, num)
    plane_e = None
    if embeddings is not None:
        emb = np.asarray(embeddings, dtype=np.float64).reshape(len(points), -1)
        plane_e = group_median(emb[sel], labels[sel], num)
    spread = (part_spreads(labels, points, plane_n, offsets, num)
              if params.offset_spread > 0 else None)
    pairs = candidate_pairs(plane_n, offsets, centres, counts >= params.min_vertices, params,
                            plane_e, spread)
    if len(pairs) == 0:
        return labels
    order = np.argsort(labels, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(labels[sel], minlength=num))])
    order = order[len(labels) - int(sel.sum()):]  # drop the -1 entries (sorted first)
    part_pts = {}
    trees: dict[int, cKDTree] = {}
    rng = np.random.default_rng(seed)
    tested, gap_pts, owner = [], [], []
    for i, j in pairs:
        for k in (i, j):
            if k not in part_pts:
                part_pts[k] = points[order[bounds[k]:bounds[k + 1]]]
        a, b = (i, j) if counts[i] >= counts[j] else (j, i)  # the smaller part queries
        if a not in trees:
            trees[a] = cKDTree(part_pts[a])
        pts, gap = gap_points(part_pts[a], part_pts[b], trees[a], plane_n[a], offsets[a], params,
                              rng)
        if params.min_gap <= gap <= params.max_gap and len(pts):
            owner.append(np.full(len(pts), len(tested)))
            tested.append((i, j))
            gap_pts.append(pts)
    if not tested:
        return labels
    owner = np.concatenate(owner)
    empty, covered = gap_evidence(np.concatenate(gap_pts), views, params.seen_margin)
    total = np.bincount(owner, minlength=len(tested))
    empty_frac = np.bincount(owner, weights=empty, minlength=len(tested)) / total
    covered_frac = np.bincount(owner, weights=covered & ~empty, minlength=len(tested)) / total
    hidden = (empty_frac <= params.max_seen_fraction) & \
        (covered_frac >= params.min_covered_fraction)
    accepted = [pair for pair, ok in zip(tested, hidden) if ok]
    if not accepted:
        return labels
    acc = np.asarray(accepted)
    graph = coo_matrix((np.ones(len(acc)), (acc[:, 0], acc[:, 1])), shape=(num, num))
    _, comp = connected_components(graph, directed=False)
    first = np.full(comp.max() + 1, num, dtype=np.int64)
    np.minimum.at(first, comp, np.arange(num))
    labels[sel] = first[comp[labels[sel]]]
    return labels


def rejoin_fragments(parts, planes, points, views: Views, min_vertices: int, max_gap: float,
                     margin: float = 0.10, min_island: int = 1) -> np.ndarray:
    """Part ids (V,) where each island, a part of ``min_island`` up to ``min_vertices`` vertices,
    takes the id of the larger part whose vertex of its own RANSAC plane (``planes``, per vertex:
    the labels the components split cut into ``parts``) is nearest to it, when that vertex is within
    ``max_gap`` and no keyframe saw through the middle of the shortest segment between them (depth
    more than ``margin`` beyond it). Noisy depth leaves holes of a voxel or two in a fused surface
    (a ceiling seen at grazing angles, a sofa back); the islands they cut off would be dropped as
    small planes. Crumbs under ``min_island`` vertices stay out: a plane object in Blender would
    carry them as loose parts of a few faces. -1 stays."""
    parts = np.asarray(parts, np.int64).copy()
    planes = np.asarray(planes, np.int64)
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    sel = (parts >= 0) & (planes >= 0)
    if max_gap <= 0 or not sel.any():
        return parts
    num = int(parts.max()) + 1
    counts = np.bincount(parts[parts >= 0], minlength=num)
    size = np.where(sel, counts[np.maximum(parts, 0)], 0)
    big = sel & (size >= min_vertices)
    small = sel & (size < min_vertices) & (size >= min_island)
    src, dst, gap, mids = [], [], [], []
    for plane in np.intersect1d(planes[big], planes[small]):
        bv = np.flatnonzero(big & (planes == plane))
        sv = np.flatnonzero(small & (planes == plane))
        dist, near = cKDTree(pts[bv]).query(pts[sv])
        sp = parts[sv]
        order = np.lexsort((dist, sp))  # per island, its vertex nearest to a larger part first
        first = order[np.r_[True, sp[order][1:] != sp[order][:-1]]]
        first = first[dist[first] < max_gap]
        src.append(sp[first])
        dst.append(parts[bv[near[first]]])
        gap.append(dist[first])
        mids.append(0.5 * (pts[sv[first]] + pts[bv[near[first]]]))
    if not src or not sum(len(x) for x in src):
        return parts
    src, dst, gap, mids = (np.concatenate(x) for x in (src, dst, gap, mids))
    order = np.lexsort((gap, src))  # an island on two planes: the nearer larger part
    keep = order[np.r_[True, src[order][1:] != src[order][:-1]]]
    empty, _ = gap_evidence(mids[keep], views, margin)
    target = np.arange(num)
    target[src[keep][~empty]] = dst[keep][~empty]
    lab = parts >= 0
    parts[lab] = target[parts[lab]]
    return parts
