"""Split a plane where its colour sets a region apart, join touching parts of one colour
(docs/METHOD.md, Grouping, *Planes by colour*).

A poster, a whiteboard, a door panel or a rug lies in (or within a voxel of) the plane of the
wall or floor it is on, so neither the plane test nor, often, the MLP's embeddings set it apart;
its colour does. :func:`vertex_colors` gives every mesh vertex the mean colour of the keyframe
pixels it projects to where the keyframe's depth agrees (nothing in front of it), in CIELAB.
:func:`split_by_color` then, per large plane:

- smooths the colours over the plane's own mesh edges (a few rounds), so thin texture (grout,
  wood grain, narrow stripes) fades while a region of a few decimetres keeps its colour;
- takes the plane's dominant colour as the median of its densest colour mode (for one colour
  the plane's median; for two touching tops of two colours one of them, where the median of the
  mix is neither) and marks the vertices whose colour is farther than ``delta`` from it
  (lightness weighted by ``lightness_weight``: shading and soft shadows change lightness far
  more than hue), or whose hue alone sets them apart relative to the plane's own chroma spread
  (a rug of another hue close to its floor's colour);
- closes the marked set over mesh edges (one ring grown, one shrunk), so a poster with parts near
  the wall's colour stays one region, and takes its connected components;
- makes a component a plane of its own when it has at least ``min_vertices`` vertices seen by
  ``min_views`` keyframes, is at least ``min_width`` across (from its in-plane spread: a stripe
  or a shadow line is not), and holds under ``max_share`` of the plane (the rest stays the
  plane).

Before the split, :func:`join_by_color` joins planes that touch (over mesh edges, or through one
unlabelled vertex), are coplanar and have one median colour: a floor that RANSAC and the
components split cut into touching parts whose embeddings differ. A rug or a door keeps its own
plane, its colour differs.

Grouping runs the joins before the small planes are dropped (a floor piece that furniture cut
off joins its floor instead of being dropped) and the split after, then refits the planes'
borders with a colour cost (:func:`~core.planes.refit.refit_labels`), for the AirPlanes methods by
default (``ReconstructionConfig.color_split_delta``, ``color_split_geometry``); vectorised numpy
/ scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .occlusion import join_occluded_parts, project_to_pixels
from .refit import RefitParams, refit_labels


@dataclass
class ColorSplitParams:
    """Colour split of planes (defaults chosen on ``val2``, docs/METHOD.md)."""

    delta: float = 18.0            # CIELAB distance (lightness weighted) from the plane's colour
    lightness_weight: float = 0.5  # weight of the lightness difference in that distance
    smooth_rounds: int = 2         # neighbour-averaging rounds over the plane's mesh edges
    trim_rings: int = 2            # outer rings of a region given back by their own colour
    min_vertices: int = 40         # smaller regions stay in their plane
    min_width: float = 0.1         # m: a region narrower than this (its in-plane spread) stays
    max_share: float = 0.6         # a region must hold less than this share of its plane
    min_plane_vertices: int = 200  # smaller planes are not split
    min_views: int = 2             # a vertex's colour counts when this many keyframes saw it
    chroma_delta: float = 8.0      # also off when its chroma (a, b) alone is farther than
    chroma_spread: float = 8.0     # this and this many times the plane's chroma spread (0: off)


@dataclass
class ColorJoinParams:
    """Joining touching coplanar planes of one colour (defaults chosen on ``val2``)."""

    delta: float = 8.0          # CIELAB distance (lightness weighted) between the median colours
    lightness_weight: float = 0.5
    normal_dot: float = 0.95    # signed dot of the two planes' normals
    offset: float = 0.03        # m: each plane's centre to the other's plane
    min_edges: int = 3          # mesh edges between the two planes for them to touch
    via_unlabelled: bool = True  # ... or paths of two edges through an unlabelled vertex
    min_views: int = 2          # a vertex's colour counts when this many keyframes saw it
    after_split: bool = True    # the split's new regions join too (after the split)


@dataclass
class ColorParams:
    """The colour step of grouping: the occlusion rejoin by colour and the join (None: off),
    then the split (None: off)."""

    split: ColorSplitParams | None = None
    join: ColorJoinParams | None = None
    refit: RefitParams | None = None  # after the split: plane borders moved by colour


def apply_colors(labels, points, normals, edges, colors: np.ndarray, views_count: np.ndarray,
                 params: ColorParams, views=None, occlusion=None, joins: bool = True,
                 split: bool = True, embeddings=None) -> np.ndarray:
    """:func:`rejoin_occluded_by_color` (with keyframe ``views`` and the occlusion join's
    ``occlusion`` params), :func:`join_by_color` (``joins``), then :func:`split_by_color`
    (``split``), as ``params`` asks. Grouping runs the joins before the small planes are dropped
    (a floor piece of under 100 vertices cut off by furniture joins its floor instead of being
    dropped) and the split after (a split region may be smaller). With ``params.join.after_split``
    the regions the split made are then joined to touching coplanar planes of their colour: a
    plane that held a door and a strip of its wall had the mix's colour at the join, and the
    strip, split off, matches the wall's other part. Last, with ``params.refit``, the borders
    between planes are refitted with a colour cost (core/planes/refit.py): the split's regions
    have ragged borders, and a poster's or a door's edge that RANSAC or the split gave to the
    wall goes to the plane of its colour; vertices only move between neighbouring planes."""
    if joins and params.join is not None and views is not None and occlusion is not None:
        labels = rejoin_occluded_by_color(labels, points, normals, views, colors, views_count,
                                          occlusion, params.join)
    if joins and params.join is not None:
        labels = join_by_color(labels, points, normals, edges, colors, views_count, params.join)
    if split and params.split is not None:
        before = int(np.asarray(labels).max()) + 1
        labels = split_by_color(labels, points, edges, colors, views_count, params.split)
        if params.join is not None and params.join.after_split:
            labels = join_by_color(labels, points, normals, edges, colors, views_count,
                                   params.join, new_from=before)
    if split and params.refit is not None:
        seen = np.asarray(views_count) >= (params.split or ColorSplitParams()).min_views
        labels = refit_labels(labels, points, normals, edges, embeddings, params.refit, colors,
                              seen)
    return labels


def vertex_colors(points: np.ndarray, views, images, margin: float = 0.05
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex (V,3) CIELAB colour (float32, L 0..100), the mean of the pixels of ``images``
    ((K,H,W,3) uint8 or float 0..1 RGB, in the pixels of ``views``' depth maps) it projects to in
    the keyframes whose depth there is within ``margin`` (plus 2% of the depth) of it; and (V,)
    how many keyframes saw it (0: colour is 0)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    depths = np.asarray(views.depths)
    acc = np.zeros((len(pts), 3), np.float64)
    count = np.zeros(len(pts), np.int64)
    _, h, w = depths.shape
    for img, depth, K, pose in zip(images, depths, np.asarray(views.Ks), np.asarray(views.poses)):
        img = np.asarray(img)
        if img.shape[:2] != (h, w):
            raise ValueError(f"colour image {img.shape[:2]} does not match depth {(h, w)}")
        rgb = img.astype(np.float32) * np.float32(1 / 255 if img.dtype == np.uint8 else 1)
        lab = cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2LAB)
        u, v, z, inside = project_to_pixels(pts, K, pose, (h, w))
        idx = np.flatnonzero(inside)
        d = depth[v[idx], u[idx]]
        ok = (d > 0) & (np.abs(d - z[idx]) < margin + 0.02 * z[idx])
        idx = idx[ok]
        acc[idx] += lab[v[idx], u[idx]]
        count[idx] += 1
    out = np.zeros((len(pts), 3), np.float32)
    seen = count > 0
    out[seen] = acc[seen] / count[seen, None]
    return out, count


def _smooth(colors: np.ndarray, idx: np.ndarray, src: np.ndarray, dst: np.ndarray,
            seen: np.ndarray, rounds: int) -> np.ndarray:
    """Colours of ``idx`` averaged with their seen neighbours (edges src -> dst among idx)."""
    c = colors.copy()
    w = seen.astype(np.float64)
    for _ in range(int(rounds)):
        acc = c[idx] * w[idx, None]
        wsum = w[idx].copy()
        local = np.full(len(colors), -1, np.int64)
        local[idx] = np.arange(len(idx))
        ls = local[dst]
        np.add.at(acc, ls, c[src] * w[src, None])
        np.add.at(wsum, ls, w[src])
        good = wsum > 0
        c[idx[good]] = (acc[good] / wsum[good, None]).astype(c.dtype)
    return c


def _grow(mask: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    out = mask.copy()
    out[dst[mask[src]]] = True
    return out


def _shrink(mask: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    out = mask.copy()
    out[dst[~mask[src]]] = False
    return out


def _trim(verts: np.ndarray, region: np.ndarray, colors: np.ndarray, ref: np.ndarray,
          weight: np.ndarray, src: np.ndarray, dst: np.ndarray, rings: int) -> np.ndarray:
    """``verts`` less the vertices of its outer ``rings`` whose own (unsmoothed) colour is nearer
    the plane's colour ``ref`` than the region's median: smoothing spreads a region's colour a
    ring or two onto the plane around it."""
    inside = np.zeros(len(region), dtype=bool)
    inside[verts] = True
    med = np.median(colors[verts], axis=0)
    for _ in range(int(rings)):
        edge = np.zeros(len(region), dtype=bool)
        edge[src[inside[src] & ~inside[dst]]] = True  # region vertices next to the plane's rest
        cand = np.flatnonzero(edge)
        if len(cand) == 0:
            break
        c = colors[cand]
        back = (np.linalg.norm((c - ref) * weight, axis=1)
                < np.linalg.norm((c - med) * weight, axis=1))
        inside[cand[back]] = False
    return np.flatnonzero(inside)


def _width(pts: np.ndarray) -> float:
    """The in-plane extent across a region's narrow direction (a uniform strip of width w has
    standard deviation w / sqrt(12) across it)."""
    c = pts - pts.mean(0)
    ev = np.linalg.eigvalsh(c.T @ c / len(pts))
    return float(np.sqrt(12.0 * max(ev[1], 0.0)))  # ev[0] ~ 0: the plane's normal direction


def _dominant_color(c: np.ndarray, weight: np.ndarray, delta: float, samples: int = 400
                    ) -> np.ndarray:
    """The median colour of the densest colour mode of ``c`` (N,3): of evenly spaced samples, the
    one with the most samples within ``delta / 2``, and the colours within ``delta / 2`` of it.
    For a plane of one colour this is its median; for two touching tops of two colours, about
    half each, it is one of the two (the median of the mix is neither)."""
    sub = c[np.linspace(0, len(c) - 1, min(samples, len(c))).astype(np.int64)] * weight
    dist = np.linalg.norm(sub[:, None, :] - sub[None, :, :], axis=2)
    mode = sub[int(np.argmax((dist < delta / 2).sum(1)))]
    near = np.linalg.norm(c * weight - mode, axis=1) < delta / 2
    return np.median(c[near], axis=0) if near.any() else np.median(c, axis=0)


def _off_color(c: np.ndarray, ref: np.ndarray, weight: np.ndarray, p: ColorSplitParams
               ) -> np.ndarray:
    """(N,) True where colour ``c`` is off the plane's ``ref``: farther than ``p.delta`` (lightness
    weighted), or (``p.chroma_spread`` > 0) of another hue, its chroma (a, b) farther than
    ``p.chroma_delta`` and than ``p.chroma_spread`` times the plane's chroma spread (1.4826 x
    the median chroma distance of its vertices within delta / 2 of ``ref``). A rug of another
    hue can lie under ``delta`` from its floor while the floor's own chroma barely varies;
    stripes, grout and shadows change lightness, and daylit windows, whose chroma varies, get a
    wider margin."""
    far = np.linalg.norm((c - ref) * weight, axis=1) > p.delta
    if p.chroma_spread > 0:
        dch = np.linalg.norm(c[:, 1:] - ref[1:], axis=1)
        near = dch[dch < p.delta / 2]
        spread = 1.4826 * float(np.median(near)) if len(near) else 0.0
        far |= dch > max(p.chroma_delta, p.chroma_spread * spread)
    return far


def split_by_color(labels, points, edges, colors: np.ndarray, views_count: np.ndarray,
                   params: ColorSplitParams | None = None) -> np.ndarray:
    """Labels (V,) where every region of a plane whose colour sets it apart (module notes) has
    an id of its own (new ids after the existing ones); -1 stays."""
    p = params or ColorSplitParams()
    labels = np.asarray(labels, np.int64).copy()
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    num = len(labels)
    if num == 0 or len(e) == 0 or not (labels >= 0).any():
        return labels
    seen = np.asarray(views_count) >= p.min_views
    la, lb = labels[e[:, 0]], labels[e[:, 1]]
    same = (la >= 0) & (la == lb)
    src = np.concatenate([e[same, 0], e[same, 1]])
    dst = np.concatenate([e[same, 1], e[same, 0]])
    weight = np.array([p.lightness_weight, 1.0, 1.0], np.float32)
    counts = np.bincount(labels[labels >= 0])
    next_id = len(counts)
    order = np.argsort(labels[src], kind="stable")
    src, dst = src[order], dst[order]
    bounds = np.searchsorted(labels[src], np.arange(len(counts) + 1))
    for plane in np.flatnonzero(counts >= p.min_plane_vertices):
        s, d = src[bounds[plane]:bounds[plane + 1]], dst[bounds[plane]:bounds[plane + 1]]
        idx = np.flatnonzero(labels == plane)
        good = idx[seen[idx]]
        if len(good) < p.min_plane_vertices:
            continue
        c = _smooth(colors, idx, s, d, seen, p.smooth_rounds)
        ref = _dominant_color(c[good], weight, p.delta)
        far = np.zeros(num, dtype=bool)
        far[good] = _off_color(c[good], ref, weight, p)
        if far.sum() < p.min_vertices:
            continue
        member = np.zeros(num, dtype=bool)
        member[idx] = True
        region = _shrink(_grow(far, s, d), s, d) & member
        keep = region[s] & region[d]
        graph = coo_matrix((np.ones(int(keep.sum()), np.int8), (s[keep], d[keep])),
                           shape=(num, num))
        _, comp = connected_components(graph, directed=False)
        rid = np.flatnonzero(region)
        comps, inv, sizes = np.unique(comp[rid], return_inverse=True, return_counts=True)
        for k in np.flatnonzero(sizes >= p.min_vertices):
            verts = rid[inv == k]
            if (seen[verts].sum() < p.min_vertices or len(verts) >= p.max_share * len(idx)
                    or _width(pts[verts]) < p.min_width):
                continue
            verts = _trim(verts, region, colors, ref, weight, s, d, p.trim_rings)
            if len(verts) < p.min_vertices:
                continue
            labels[verts] = next_id
            next_id += 1
    return labels


def touching_pairs(labels: np.ndarray, edges: np.ndarray, num: int, min_edges: int,
                   via_unlabelled: bool) -> tuple[np.ndarray, np.ndarray]:
    """Plane pairs (a < b) joined by at least ``min_edges`` mesh edges, or (``via_unlabelled``)
    by as many paths of two edges through an unlabelled vertex (a band the refit left out)."""
    la, lb = labels[edges[:, 0]], labels[edges[:, 1]]
    cross = (la >= 0) & (lb >= 0) & (la != lb)
    a, b = np.minimum(la[cross], lb[cross]), np.maximum(la[cross], lb[cross])
    pairs = coo_matrix((np.ones(len(a)), (a, b)), shape=(num, num)).tocsr()
    if via_unlabelled:
        n = len(labels)
        u = np.concatenate([edges[:, 0], edges[:, 1]])
        w = np.concatenate([edges[:, 1], edges[:, 0]])
        k = (labels[u] < 0) & (labels[w] >= 0)
        m = coo_matrix((np.ones(int(k.sum())), (u[k], labels[w[k]])), shape=(n, num)).tocsr()
        m.data[:] = 1.0  # one path per unlabelled vertex and plane
        two = (m.T @ m).tocoo()
        up = two.row < two.col
        pairs = pairs + coo_matrix((two.data[up], (two.row[up], two.col[up])),
                                   shape=(num, num)).tocsr()
    pairs = pairs.tocoo()
    ok = pairs.data >= min_edges
    return pairs.row[ok].astype(np.int64), pairs.col[ok].astype(np.int64)


def join_by_color(labels, points, normals, edges, colors: np.ndarray, views_count: np.ndarray,
                  params: ColorJoinParams | None = None, new_from: int | None = None
                  ) -> np.ndarray:
    """Labels (V,) where planes that touch (share ``min_edges`` mesh edges), are coplanar and
    have one median colour get one id (transitively; the lowest); -1 stays. A floor that the
    RANSAC cut into touching parts is one surface of one colour; a rug on it, or a door in its
    wall, is not. With ``new_from`` only pairs with a plane id of at least it are joined (the
    regions a split just made)."""
    from .planarize import fit_planes, group_median

    p = params or ColorJoinParams()
    labels = np.asarray(labels, np.int64).copy()
    if not (labels >= 0).any():
        return labels
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    num = int(labels.max()) + 1
    a, b = touching_pairs(labels, e, num, p.min_edges, p.via_unlabelled)
    if new_from is not None:
        keep = (a >= new_from) | (b >= new_from)
        a, b = a[keep], b[keep]
    if len(a) == 0:
        return labels
    plane_n, offsets = fit_planes(pts, normals, labels, num)
    sel = labels >= 0
    counts = np.bincount(labels[sel], minlength=num)
    centres = np.stack([np.bincount(labels[sel], weights=pts[sel, k], minlength=num)
                        for k in range(3)], axis=1) / np.maximum(counts, 1)[:, None]
    seen = sel & (np.asarray(views_count) >= p.min_views)
    med = group_median(colors[seen], labels[seen], num)
    has = np.bincount(labels[seen], minlength=num) > 0
    weight = np.array([p.lightness_weight, 1.0, 1.0])
    ok = ((np.einsum("ij,ij->i", plane_n[a], plane_n[b]) > p.normal_dot)
          & (np.abs(np.einsum("ij,ij->i", centres[a], plane_n[b]) + offsets[b]) < p.offset)
          & (np.abs(np.einsum("ij,ij->i", centres[b], plane_n[a]) + offsets[a]) < p.offset)
          & has[a] & has[b]
          & (np.linalg.norm((med[a] - med[b]) * weight, axis=1) < p.delta))
    if not ok.any():
        return labels
    graph = coo_matrix((np.ones(int(ok.sum()), np.int8), (a[ok], b[ok])), shape=(num, num))
    _, comp = connected_components(graph, directed=False)
    lowest = np.full(comp.max() + 1, num, np.int64)
    np.minimum.at(lowest, comp, np.arange(num))
    labels[sel] = lowest[comp[labels[sel]]]
    return labels


def rejoin_occluded_by_color(labels, points, normals, views, colors: np.ndarray,
                             views_count: np.ndarray, occlusion, params: ColorJoinParams
                             ) -> np.ndarray:
    """Labels (V,) where parts that the occlusion join (core/planes/occlusion.py) would join on
    geometry alone (coplanar, gap hidden from every keyframe) are joined when their median
    colours agree (within ``params.delta``), whatever their embeddings: each part of such a
    group joins the group's largest part if its colour matches that part's. The AirPlanes
    embeddings of one floor's parts on either side of a bed can differ by more than the
    occlusion join's embedding limit; their colour does not."""
    from .planarize import group_median

    labels = np.asarray(labels, np.int64).copy()
    sel = labels >= 0
    if not sel.any():
        return labels
    groups = join_occluded_parts(labels, points, normals, views, None, occlusion)
    num = int(labels.max()) + 1
    counts = np.bincount(labels[sel], minlength=num)
    seen = sel & (np.asarray(views_count) >= params.min_views)
    med = group_median(colors[seen], labels[seen], num)
    has = np.bincount(labels[seen], minlength=num) > 0
    part_group = np.full(num, -1, np.int64)
    part_group[labels[sel]] = groups[sel]
    weight = np.array([params.lightness_weight, 1.0, 1.0])
    target = np.arange(num)
    for g in np.unique(part_group[part_group >= 0]):
        parts = np.flatnonzero(part_group == g)
        if len(parts) < 2:
            continue
        big = parts[np.argmax(counts[parts])]
        for q in parts:
            if (q != big and has[q] and has[big]
                    and np.linalg.norm((med[q] - med[big]) * weight) < params.delta):
                target[q] = big
    labels[sel] = target[labels[sel]]
    return labels
