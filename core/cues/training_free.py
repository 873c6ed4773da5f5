"""The default, training-free plane cues: colour superpixels merged by plane fit.

Parameters and why: docs/METHOD.md, Cues.

No pretrained network can be had here, so the per-pixel plane embedding comes from a 2-D plane
instance segmentation built from the colour image together with the depth:

1. **Superpixels**: SLIC (scikit-image) on a stack of CIE Lab colour, camera-frame normals
   (:mod:`core.cues.normals`, weighted by ``normal_weight``) and log depth (``depth_weight``),
   restricted to pixels with depth. So superpixel borders follow colour edges *and* creases and
   occlusion boundaries even between surfaces of one colour.
2. **Region statistics** (``np.bincount``): pixel count, first and second moments of the
   back-projected points (a plane fit for any union of regions is a 3x3 eigen-problem on summed
   moments), Lab mean and variance.
3. **Boundary statistics** between adjacent regions (horizontal and vertical pixel pairs with
   different labels, aggregated per region pair with ``np.unique``): the mean *oriented* Lab
   difference across the border, sampled ``band`` pixels to either side of it on a slightly
   blurred image (texture and noise average out along the border; a real colour edge does not),
   and the fraction of pairs across a depth jump.
4. **Merging** in rounds, each fully vectorised over the region adjacency graph's edges. An edge
   may merge when the union still fits one plane -- both sides' RMS distance to the union's plane
   below ``plane_tol + plane_tol_rel * z^2`` (z the mean depth; this is the depth-noise growth of
   structured-light and ToF sensors), their own plane normals within ``normal_angle_deg`` (when
   both have enough pixels), and no depth jump along most of the border -- *and* the colours agree:
   the border's Lab difference (L weighted by ``lightness_weight``, so that shading counts less than
   hue) under ``color_tol + color_texture * min(std_a, std_b)`` (a textured pair of regions
   tolerates more, a plain wall next to anything does not). Each round merges the edges that are
   the cheapest passing edge of *both* their regions (a matching, so every union tested is the one
   made), then updates the statistics by summation. When no colour-compatible edge is left, a
   second phase lets regions under ``min_area`` of the image join their cheapest coplanar
   neighbour whatever the colour (the paper's training data drops planes under 1% of the image;
   it also keeps the drawings on a poster inside the poster). Smooth shading passes the colour
   test because the difference is measured *across* the border, not between region means.
   The colour phase also needs the two regions' *texture* (mean Lab gradient magnitude, away
   from superpixel borders) to be alike: a busy poster on a plain wall whose colour it shares at
   the border stays apart (phase two ignores texture as it ignores colour, so that rugs and
   shelves do not stay in fragments). A third phase joins regions that share no border but
   fit one plane and have alike mean colours and textures: a wall or floor cut in two by a chair
   or table in front of it is one plane, and the MLP must not be taught to push its parts apart.
5. **Embedding**: segments sorted by size get :func:`core.cues.base.lattice_codes` (integer
   lattice, pairwise distance >= 1 > t_e = 0.9); pixels without depth get zeros and are invalid.
6. **Planar probability**: ``p_local * p_segment`` where
   ``p_local = exp(-(a / curvature_deg)^2 / 2)``
   with ``a`` the largest angle between a pixel's normal and its neighbours ``curvature_offset``
   pixels away (curvature; noise-level on a plane, growing with the offset on a curved surface), and
   ``p_segment`` the same Gaussian of the segment's normal spread (the angle of the mean
   ``n_pixel . n_plane`` over the segment, ``spread_deg``) -- a large curved patch that still passed
   the plane-fit tolerance is caught by its spread. Invalid pixels get 0.

Loops: the merge rounds (a few dozen at most) and four pixel-pair directions; no loop over pixels
or regions.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from skimage.segmentation import slic

from .base import PlaneCues, check_inputs, lattice_codes
from .normals import backproject, max_normal_curvature, normals_from_depth, weighted_points


@dataclass
class TrainingFreeParams:
    # Normals (core.cues.normals).
    normal_window: int = 7
    normal_step: int = 3
    # Superpixels.
    n_segments: int = 300
    compactness: float = 10.0
    slic_iterations: int = 6
    normal_weight: float = 20.0     # Lab units per unit normal difference
    depth_weight: float = 40.0      # Lab units per unit of log depth
    # Merging.
    plane_tol: float = 0.012        # m: RMS distance to the union's plane at z = 0 ...
    plane_tol_rel: float = 0.004    # ... plus this times z^2 (m^-1)
    normal_angle_deg: float = 20.0  # plane normals of two regions must agree within this
    min_fit_pixels: int = 40        # regions smaller than this skip the normal test
    jump_rel: float = 0.04          # relative depth change across a pixel pair = depth jump
    max_jump_fraction: float = 0.3  # edges with more depth-jump pairs than this never merge
    color_tol: float = 7.0          # Lab Delta-E across the border ...
    color_texture: float = 1.0      # ... plus this times the smaller of the two regions' Lab std
    lightness_weight: float = 0.5   # weight of L in Delta-E (shading changes mostly L)
    band: int = 2                   # border colour sampled this many pixels to either side
    blur_sigma: float = 1.0         # Gaussian blur (pixels) before the border colour samples
    min_area: float = 0.01          # phase two: regions under this fraction of the image
    max_rounds: int = 60
    # Phase three: regions that do not touch (a plane cut in two by an occluder in front of it)
    # merge when the union fits one plane and their mean colours agree within this Lab Delta-E
    # (plus color_texture times the smaller std). Both must have at least far_min_area of the
    # image. far_color_tol <= 0 turns the phase off.
    far_color_tol: float = 8.0
    far_min_area: float = 0.002
    # Texture (mean Lab gradient magnitude away from superpixel borders): regions merge only when
    # the busier one is at most texture_ratio times the plainer one plus texture_abs (Lab units per
    # pixel). Keeps posters and pictures whose background matches the wall's colour off the wall.
    # texture_ratio <= 0 turns the test off.
    texture_ratio: float = 2.5
    texture_abs: float = 1.5
    texture_border: int = 2         # pixels this close to a superpixel border carry no texture
    min_texture_pixels: int = 20
    # Planar probability (from coarser normals than the ones the segmentation and the MLP use).
    planarity_window: int = 11
    planarity_step: int = 4
    curvature_offsets: tuple = (8, 16)
    curvature_deg: float = 15.0
    spread_deg: float = 15.0
    no_normal_prob: float = 0.5     # p_local where there is depth but too little for a normal
    jump_prob: float = 0.05         # p_local where the normal failed the depth-jump test


def _lab(color: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(color, dtype=np.float32), cv2.COLOR_RGB2Lab)


CLOSED_FORM_MIN = 128  # batches this large get the closed form (smallest_eigenvector)


def smallest_eigenvector(cov: np.ndarray) -> np.ndarray:
    """(R, 3) unit eigenvectors of the smallest eigenvalue of symmetric (R, 3, 3) matrices, up to
    sign.

    Closed form (the trigonometric eigenvalue, then the longest cross product of two rows of
    ``cov - lambda I``): 3x faster than a batched ``np.linalg.eigh`` (1.5-4 us per 3x3 on these
    cores) on 600 matrices; small batches, and matrices whose two smallest eigenvalues are too
    close for the cross product (a line of points, one point, none), go to ``eigh``.
    """
    cov = np.asarray(cov, dtype=np.float64)
    if len(cov) < CLOSED_FORM_MIN:  # the closed form's three dozen operations cost more than eigh
        return _eigh_smallest(cov)
    return _closed_form_smallest(cov)


def _eigh_smallest(cov: np.ndarray) -> np.ndarray:
    out = np.zeros(cov.shape[:-1])
    if len(cov):
        out[:] = np.linalg.eigh(cov)[1][:, :, 0]
    return out


def _closed_form_smallest(cov: np.ndarray) -> np.ndarray:
    """:func:`smallest_eigenvector`'s closed form (``eigh`` for the matrices it cannot do); each
    matrix's result is its own, whatever else is in the batch."""
    out = np.zeros(cov.shape[:-1])
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    q = (a00 + a11 + a22) / 3
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    off = a01 * a01 + a02 * a02 + a12 * a12
    pp = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2 * off) / 6)
    with np.errstate(invalid="ignore", divide="ignore"):
        det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
               + a02 * (a01 * a12 - b11 * a02))
        r = np.clip(det / (2 * pp ** 3), -1, 1)
        lam = q + 2 * pp * np.cos(np.arccos(r) / 3 + 2 * np.pi / 3)
        m00, m11, m22 = a00 - lam, a11 - lam, a22 - lam
        # cross products of the rows of cov - lam I: (0, 1), (0, 2), (1, 2)
        c = (np.stack([a01 * a12 - a02 * m11, a02 * a01 - m00 * a12, m00 * m11 - a01 * a01], 1),
             np.stack([a01 * m22 - a02 * a12, a02 * a02 - m00 * m22, m00 * a12 - a01 * a02], 1),
             np.stack([m11 * m22 - a12 * a12, a12 * a02 - a01 * m22, a01 * a12 - m11 * a02], 1))
        n2 = [np.einsum("ij,ij->i", x, x) for x in c]
        best = np.where(n2[0] >= n2[1], 0, 1)
        best = np.where(n2[2] > np.maximum(n2[0], n2[1]), 2, best)
        pick = np.where((best == 0)[:, None], c[0], np.where((best == 1)[:, None], c[1], c[2]))
        cmax = np.sqrt(np.maximum(np.maximum(n2[0], n2[1]), n2[2]))
        ok = np.isfinite(cmax) & (pp > 0) & (cmax > 1e-3 * pp * pp)
        out[ok] = pick[ok] / cmax[ok, None]
    bad = np.flatnonzero(~ok)
    if len(bad):
        out[bad] = np.linalg.eigh(cov[bad])[1][:, :, 0]
    return out


def _moments(bc, pc: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per-region first (R, 3) and second (R, 3, 3) moments of the float64 point coordinates
    ``pc`` (x, y, z columns) by the per-pixel ``bc`` (a weighted bincount); the second moments'
    six distinct sums once (``x_i x_j`` is ``x_j x_i`` to the bit)."""
    s1 = np.stack([bc(pc[i]) for i in range(3)], 1)
    s2 = np.empty((len(s1), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            s2[:, i, j] = bc(pc[i] * pc[j])
            s2[:, j, i] = s2[:, i, j]
    return s1, s2


def _moment_cov(n: np.ndarray, s1: np.ndarray, s2: np.ndarray):
    """Means (R, 3) and covariances (R, 3, 3) of moment sets."""
    nn = np.maximum(n, 1)[:, None]
    mean = s1 / nn
    return mean, s2 / nn[..., None] - mean[:, :, None] * mean[:, None, :]


def _plane_fit(n: np.ndarray, s1: np.ndarray, s2: np.ndarray):
    """Plane of each moment set: normals (R,3) (sign arbitrary), offsets (R,) with
    n . x + d = 0, means (R,3)."""
    mean, cov = _moment_cov(n, s1, s2)
    normal = smallest_eigenvector(cov)
    return normal, -(normal * mean).sum(1), mean


def _sq_dist_sum(normal, d, n, s1, s2):
    """Sum of squared distances of a moment set (n, s1, s2) to the plane (normal, d)."""
    quad = np.einsum("ei,eij,ej->e", normal, s2, normal)
    return np.maximum(quad + 2 * d * (normal * s1).sum(1) + n * d * d, 0)


class _Regions:
    """Additive statistics of the current regions (moments of points and colour, texture sums)."""

    def __init__(self, labels: np.ndarray, pts: np.ndarray, lab: np.ndarray, count: int,
                 texture: np.ndarray | None = None):
        lbl = labels.ravel()
        m = lbl >= 0
        lbl = lbl[m]
        cols = lambda a: [a[..., i].ravel()[m].astype(np.float64) for i in range(3)]
        bc = lambda w: np.bincount(lbl, weights=w, minlength=count)
        self.n = bc(None).astype(np.float64)
        self.s1, self.s2 = _moments(bc, cols(pts))
        cc = cols(lab)
        self.c1 = np.stack([bc(cc[i]) for i in range(3)], 1)
        self.c2 = np.stack([bc(cc[i] ** 2) for i in range(3)], 1)
        # texture: sum and count of the pixels that carry one (NaN = none, near superpixel borders)
        t = np.full(m.sum(), np.nan) if texture is None else texture.ravel()[m].astype(np.float64)
        has = np.isfinite(t)
        self.t1 = bc(np.where(has, t, 0))
        self.tn = bc(has.astype(np.float64))
        # each region's own plane normal once fitted, and by which method (0 none, 1 eigh, 2 the
        # closed form), kept while the region does not merge
        self._normal = np.zeros((count, 3))
        self._method = np.zeros(count, np.int8)

    def merge(self, new_id: np.ndarray, count: int) -> None:
        def red(a):
            out = np.zeros((count,) + a.shape[1:])
            np.add.at(out, new_id, a)
            return out
        self.n, self.s1, self.s2, self.c1, self.c2, self.t1, self.tn = (
            red(a) for a in (self.n, self.s1, self.s2, self.c1, self.c2, self.t1, self.tn))
        # a region that merged with none keeps its moments to the bit (0 + x = x), so its normal
        alone = np.bincount(new_id, minlength=count)[new_id] == 1
        normal, method = np.zeros((count, 3)), np.zeros(count, np.int8)
        normal[new_id[alone]] = self._normal[alone]
        method[new_id[alone]] = self._method[alone]
        self._normal, self._method = normal, method

    def normals(self, used: np.ndarray) -> np.ndarray:
        """The plane normals of the regions ``used`` (unique ids), the very bits
        ``_plane_fit(n[used], s1[used], s2[used])`` gives: the method follows the batch size as
        there, and a normal fitted by that method before is reused."""
        method = 2 if len(used) >= CLOSED_FORM_MIN else 1
        need = used[self._method[used] != method]
        if len(need):
            _, cov = _moment_cov(self.n[need], self.s1[need], self.s2[need])
            self._normal[need] = (_closed_form_smallest if method == 2 else _eigh_smallest)(cov)
            self._method[need] = method
        return self._normal[used]

    def texture_compatible(self, ea: np.ndarray, eb: np.ndarray,
                           p: "TrainingFreeParams") -> np.ndarray:
        """Per region pair: whether neither side is much more textured than the other (a busy
        poster next to a plain wall is not; regions without texture samples always are)."""
        if p.texture_ratio <= 0:
            return np.ones(len(ea), bool)
        t = self.t1 / np.maximum(self.tn, 1)
        lo, hi = np.minimum(t[ea], t[eb]), np.maximum(t[ea], t[eb])
        unknown = (self.tn[ea] < p.min_texture_pixels) | (self.tn[eb] < p.min_texture_pixels)
        return unknown | (hi <= p.texture_ratio * lo + p.texture_abs)

    def color_std(self) -> np.ndarray:
        nn = np.maximum(self.n, 1)[:, None]
        var = np.maximum(self.c2 / nn - (self.c1 / nn) ** 2, 0)
        return np.sqrt(var.sum(1))


def _boundary_pairs(labels: np.ndarray, lab_blur: np.ndarray, depth: np.ndarray, band: int,
                    jump_rel: float):
    """Per region pair (a < b): keys, summed oriented Lab difference (c_a - c_b), pair count,
    depth-jump count."""
    h, w = labels.shape
    keys, diffs, jumps = [], [], []
    for axis in (0, 1):
        if axis == 1:
            la, lb = labels[:, :-1], labels[:, 1:]
            za, zb = depth[:, :-1], depth[:, 1:]
        else:
            la, lb = labels[:-1], labels[1:]
            za, zb = depth[:-1], depth[1:]
        sel = (la != lb) & (la >= 0) & (lb >= 0)
        ys, xs = np.nonzero(sel)
        if ys.size == 0:
            continue
        # pixel a at (ys, xs), pixel b one step further along the axis
        dy, dx = (1, 0) if axis == 0 else (0, 1)
        ya, xa = ys, xs
        yb, xb = ys + dy, xs + dx
        a = labels[ya, xa]
        b = labels[yb, xb]
        # colour samples `band` pixels away from the border, if still in the same region
        ya2 = np.clip(ya - band * dy, 0, h - 1)
        xa2 = np.clip(xa - band * dx, 0, w - 1)
        yb2 = np.clip(yb + band * dy, 0, h - 1)
        xb2 = np.clip(xb + band * dx, 0, w - 1)
        oka = labels[ya2, xa2] == a
        okb = labels[yb2, xb2] == b
        ya2, xa2 = np.where(oka, ya2, ya), np.where(oka, xa2, xa)
        yb2, xb2 = np.where(okb, yb2, yb), np.where(okb, xb2, xb)
        diff = lab_blur[ya2, xa2] - lab_blur[yb2, xb2]
        swap = a > b
        diff[swap] *= -1
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        keys.append(lo.astype(np.int64) << 32 | hi.astype(np.int64))
        diffs.append(diff)
        z1, z2 = za[sel], zb[sel]
        jumps.append(np.abs(z1 - z2) > jump_rel * np.minimum(z1, z2))
    if not keys:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    keys = np.concatenate(keys)
    diffs = np.concatenate(diffs).astype(np.float64)
    jumps = np.concatenate(jumps).astype(np.float64)
    uk, inv = np.unique(keys, return_inverse=True)
    dsum = np.stack([np.bincount(inv, weights=diffs[:, i], minlength=len(uk)) for i in range(3)], 1)
    cnt = np.bincount(inv, minlength=len(uk)).astype(np.float64)
    jcnt = np.bincount(inv, weights=jumps, minlength=len(uk))
    return uk, dsum, cnt, jcnt


def _aggregate_edges(a, b, dsum, cnt, jcnt, cache: "_UnionCache | None" = None,
                     carry: np.ndarray | None = None):
    """Drop self edges, orient a < b (negating the oriented colour sums), sum duplicates; with
    ``cache``, also the union fits of the edges ``carry`` marks (both regions unmerged)."""
    keep = a != b
    a, b, dsum, cnt, jcnt = a[keep], b[keep], dsum[keep], cnt[keep], jcnt[keep]
    swap = a > b
    dsum = np.where(swap[:, None], -dsum, dsum)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keys = lo.astype(np.int64) << 32 | hi.astype(np.int64)
    uk, inv = np.unique(keys, return_inverse=True)
    n = len(uk)
    ds = np.stack([np.bincount(inv, weights=dsum[:, i], minlength=n) for i in range(3)], 1)
    out = ((uk >> 32).astype(np.int64), (uk & 0xFFFFFFFF).astype(np.int64), ds,
           np.bincount(inv, weights=cnt, minlength=n), np.bincount(inv, weights=jcnt, minlength=n))
    if cache is None:
        return out
    # an edge of two unmerged regions is the only one of its new key: its fit moves there
    carried = _UnionCache(n)
    src = np.flatnonzero(carry[keep] & (cache.method[keep] > 0))  # among the kept edges
    old = np.flatnonzero(keep)[src]
    dst = inv[src]
    carried.method[dst], carried.fits[dst], carried.cost[dst] = (
        cache.method[old], cache.fits[old], cache.cost[old])
    return out + (carried,)


def _merge_targets(idx: np.ndarray, cost: np.ndarray, ea: np.ndarray, eb: np.ndarray,
                   size: np.ndarray) -> np.ndarray:
    """One round's merges over the candidate edges ``idx``: (R,) target region of every region.

    Every region picks its cheapest candidate edge (ties: lower edge index). A region whose pick
    leads to a neighbour at least twice its size is a *leaf* and joins that neighbour if the
    neighbour is not itself a leaf (a star around a big region, every leaf tested against it).
    Other regions merge in pairs when the edge is the pick of both (the cheapest candidate edge
    overall always is, so a round with candidates always merges something).
    """
    count = len(size)
    srt = idx[np.lexsort((idx, cost[idx]))]
    regs = np.concatenate([ea[srt], eb[srt]])
    other = np.concatenate([eb[srt], ea[srt]])
    rank = np.concatenate([np.arange(len(srt))] * 2)
    o = np.lexsort((rank, regs))
    first = np.ones(len(o), bool)
    first[1:] = regs[o][1:] != regs[o][:-1]
    partner = np.full(count, -1, np.int64)
    pick = np.full(count, -1, np.int64)
    partner[regs[o][first]] = other[o][first]
    pick[regs[o][first]] = rank[o][first]
    has = partner >= 0
    leaf = has & (size[np.maximum(partner, 0)] >= 2 * size)
    target = np.arange(count)
    mutual = has & ~leaf & (pick[np.maximum(partner, 0)] == pick)
    mutual &= ~leaf[np.maximum(partner, 0)]
    # pairs: the higher id joins the lower one
    pair_lo = mutual & (partner > np.arange(count))
    in_pair = mutual
    join = leaf & ~leaf[np.maximum(partner, 0)] & ~in_pair[np.maximum(partner, 0)]
    target[join] = partner[join]
    hi = np.nonzero(mutual & ~pair_lo)[0]
    target[hi] = partner[hi]
    return target


def _texture(lab_blur: np.ndarray, labels: np.ndarray, p: TrainingFreeParams) -> np.ndarray | None:
    """(H, W) Lab gradient magnitude, NaN within ``texture_border`` pixels of a superpixel border
    (there the gradient is the border's colour edge, not the surface's texture)."""
    if p.texture_ratio <= 0:
        return None
    gx = cv2.Sobel(lab_blur, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(lab_blur, cv2.CV_32F, 0, 1, ksize=3) / 8
    q = gx * gx + gy * gy
    mag = np.sqrt(q[..., 0] + q[..., 1] + q[..., 2])  # .sum(-1)'s order, without its slow loop
    border = np.zeros(labels.shape, bool)
    border[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    border[:, :-1] |= labels[:, 1:] != labels[:, :-1]
    border[1:] |= labels[1:] != labels[:-1]
    border[:-1] |= labels[1:] != labels[:-1]
    if p.texture_border > 1:
        k = np.ones((2 * p.texture_border - 1,) * 2, np.uint8)
        border = cv2.dilate(border.astype(np.uint8), k).astype(bool)
    return np.where(border, np.nan, mag).astype(np.float32)


class _UnionCache:
    """Per edge of the merge loop: the union-plane part of :func:`_union_fits` (the RMS test and
    the cost, both symmetric in the two regions) and the method that fitted it (0 none, 1 eigh,
    2 the closed form), kept while neither region merges (their moments keep their bits)."""

    def __init__(self, n: int):
        self.method = np.zeros(n, np.int8)
        self.fits = np.zeros(n, bool)
        self.cost = np.zeros(n)


def _union_fits(regions: "_Regions", ea: np.ndarray, eb: np.ndarray, p: TrainingFreeParams,
                where: np.ndarray | None = None, cache: _UnionCache | None = None):
    """Per region pair: whether the union still fits one plane (module doc, step 4), and the larger
    of the two sides' RMS distances to the union's plane over the tolerance (a cost).

    ``where`` (bool per pair): fit only those pairs; the others get ``False`` and cost 0.
    ``cache`` (with ``where``): union fits kept from earlier rounds, reused where they came from
    the method this batch's size picks, so the bits are those of a fresh fit; updated in place."""
    if where is not None:
        fits = np.zeros(len(ea), bool)
        cost = np.zeros(len(ea))
        sel = np.flatnonzero(where)
        if len(sel):
            method = 2 if len(sel) >= CLOSED_FORM_MIN else 1
            todo = sel if cache is None else sel[cache.method[sel] != method]
            union_ok, union_cost = _union_plane(regions, ea[todo], eb[todo], p, method)
            if cache is None:
                fits[sel], cost[sel] = union_ok, union_cost
            else:
                cache.method[todo], cache.fits[todo], cache.cost[todo] = (
                    method, union_ok, union_cost)
                fits[sel], cost[sel] = cache.fits[sel], cache.cost[sel]
            fits[sel] &= _normals_agree(regions, ea[sel], eb[sel], p)
        return fits, cost
    fits, cost = _union_plane(regions, ea, eb, p, 2 if len(ea) >= CLOSED_FORM_MIN else 1)
    return fits & _normals_agree(regions, ea, eb, p), cost


def _union_plane(regions: "_Regions", ea: np.ndarray, eb: np.ndarray, p: TrainingFreeParams,
                 method: int) -> tuple[np.ndarray, np.ndarray]:
    """Whether both sides lie within the tolerance of their union's plane (fitted by ``method``:
    1 eigh, 2 the closed form), and the larger RMS distance over the tolerance."""
    n_a, n_b = regions.n[ea], regions.n[eb]
    s1a, s1b, s2a, s2b = regions.s1[ea], regions.s1[eb], regions.s2[ea], regions.s2[eb]
    mean_u, cov = _moment_cov(n_a + n_b, s1a + s1b, s2a + s2b)
    normal_u = (_closed_form_smallest if method == 2 else _eigh_smallest)(cov)
    d_u = -(normal_u * mean_u).sum(1)
    rms_a = np.sqrt(_sq_dist_sum(normal_u, d_u, n_a, s1a, s2a) / np.maximum(n_a, 1))
    rms_b = np.sqrt(_sq_dist_sum(normal_u, d_u, n_b, s1b, s2b) / np.maximum(n_b, 1))
    z = mean_u[:, 2]
    tol = p.plane_tol + p.plane_tol_rel * z * z
    return (rms_a < tol) & (rms_b < tol), np.maximum(rms_a, rms_b) / tol


def _normals_agree(regions: "_Regions", ea: np.ndarray, eb: np.ndarray, p: TrainingFreeParams
                   ) -> np.ndarray:
    """False for the pairs of two regions of at least ``min_fit_pixels`` whose own planes are
    more than ``normal_angle_deg`` apart."""
    n_a, n_b = regions.n[ea], regions.n[eb]
    big = (n_a >= p.min_fit_pixels) & (n_b >= p.min_fit_pixels)
    # the regions' own planes, fitted only for the regions of pairs that take the normal test
    used, inv = np.unique(np.concatenate([ea[big], eb[big]]), return_inverse=True)
    normal_r = regions.normals(used)
    nb = int(big.sum())
    dot = np.ones(len(ea))
    dot[big] = np.abs((normal_r[inv[:nb]] * normal_r[inv[nb:]]).sum(1))
    return ~big | (dot > np.cos(np.deg2rad(p.normal_angle_deg)))


def _merge_disjoint_coplanar(regions: "_Regions", mapping: np.ndarray, count: int, total: float,
                             p: TrainingFreeParams) -> tuple[np.ndarray, int]:
    """Phase three: merge regions of one plane that an occluder cut apart (they share no border,
    so phases one and two never test them): every pair of regions of at least ``far_min_area`` of
    the image whose union fits one plane and whose mean colours agree, in matching rounds as
    above."""
    for _ in range(p.max_rounds):
        big = np.flatnonzero(regions.n >= p.far_min_area * total)
        if len(big) < 2:
            break
        ia, ib = np.triu_indices(len(big), 1)
        ea, eb = big[ia], big[ib]
        nn = np.maximum(regions.n, 1)[:, None]
        mean = regions.c1 / nn
        cdiff = np.linalg.norm(mean[ea] - mean[eb], axis=1)
        std = regions.color_std()
        ctol = p.far_color_tol + p.color_texture * np.minimum(std[ea], std[eb])
        alike = (cdiff < ctol) & regions.texture_compatible(ea, eb, p)
        fits, geo_cost = _union_fits(regions, ea, eb, p, alike)
        cand = fits & alike
        if not cand.any():
            break
        merged = _apply_merges(regions, mapping, cand, cdiff / ctol + geo_cost, ea, eb)
        if merged is None:
            break
        _new_id, mapping, count = merged
    return mapping, count


def _apply_merges(regions: "_Regions", mapping: np.ndarray, cand: np.ndarray, cost: np.ndarray,
                  ea: np.ndarray, eb: np.ndarray):
    """One matching round over the candidate pairs: merge the regions' statistics and return
    ``(new_id, mapping, count)`` (old region -> new region, superpixel -> new region, regions),
    or None when nothing merges."""
    target = _merge_targets(np.nonzero(cand)[0], cost, ea, eb, regions.n)
    if np.all(target == np.arange(len(target))):
        return None
    uniq, new_id = np.unique(target, return_inverse=True)
    regions.merge(new_id, len(uniq))
    return new_id, new_id[mapping], len(uniq)


def superpixels(color: np.ndarray, depth: np.ndarray, normals: np.ndarray,
                params: TrainingFreeParams, lab: np.ndarray | None = None) -> np.ndarray:
    """SLIC labels (H, W) int32 over pixels with depth (0..S-1; -1 without depth); ``lab``:
    the colour's CIE Lab when at hand."""
    valid = depth > 0
    if not valid.any():
        return np.full(depth.shape, -1, np.int32)
    lab = _lab(color) if lab is None else lab
    logz = np.log(np.where(valid, depth, np.median(depth[valid])))
    feats = np.concatenate([lab, normals * params.normal_weight,
                            (logz * params.depth_weight)[..., None]], axis=-1).astype(np.float64)
    # skimage rescales the whole stack to [0, 1]; scale the compactness (given in Lab units) alike.
    # No ``mask=``: skimage then seeds with k-means (slow); pixels without depth are cut out below.
    span = float(feats.max() - feats.min()) or 1.0
    lbl = slic(feats, n_segments=params.n_segments, compactness=params.compactness / span,
               max_num_iter=params.slic_iterations, channel_axis=-1, convert2lab=False,
               enforce_connectivity=True, start_label=0)
    lbl = np.where(valid, lbl, -1)
    return lbl.astype(np.int32)


def segment_planes(color: np.ndarray, depth: np.ndarray, K: np.ndarray,
                   params: TrainingFreeParams | None = None, normals=None, normal_valid=None,
                   initial: np.ndarray | None = None) -> np.ndarray:
    """2-D plane instance segmentation: (H, W) int32 labels 0..S-1 by decreasing size, -1 = no
    depth.

    ``initial`` replaces the SLIC superpixels (labels >= 0, -1 = ignore), e.g. for tests.
    """
    p = params or TrainingFreeParams()
    color, depth, K = check_inputs(color, depth, K)
    if normals is None:
        normals, _normal_valid = normals_from_depth(depth, K, p.normal_window, p.normal_step)
    lab = _lab(color)
    labels = superpixels(color, depth, normals, p, lab) if initial is None else \
        np.where(depth > 0, initial, -1).astype(np.int32)
    if labels.max() < 0:
        return labels
    # compact ids: each label's rank among the labels present (np.unique's inverse, no sort)
    present = np.bincount(labels.ravel() + 1) > 0  # slot 0: -1
    rank = np.cumsum(present) - 1 - present[0]
    labels = rank[labels + 1].astype(np.int64)
    count = int(labels.max()) + 1
    pts = backproject(depth, K)
    lab_w = lab * np.array([p.lightness_weight, 1.0, 1.0], np.float32)
    lab_blur = cv2.GaussianBlur(lab_w, (0, 0), p.blur_sigma) if p.blur_sigma > 0 else lab_w
    regions = _Regions(labels, pts, lab_w, count, _texture(lab_blur, labels, p))
    keys, dsum, cnt, jcnt = _boundary_pairs(labels, lab_blur, depth, p.band, p.jump_rel)
    ea, eb = (keys >> 32).astype(np.int64), (keys & 0xFFFFFFFF).astype(np.int64)
    total = float((labels >= 0).sum())
    mapping = np.arange(count)  # original superpixel -> current region
    cache = _UnionCache(len(ea))
    for _ in range(p.max_rounds):
        if len(ea) == 0:
            break
        n_a, n_b = regions.n[ea], regions.n[eb]
        jump_ok = jcnt <= p.max_jump_fraction * cnt
        texture_ok = regions.texture_compatible(ea, eb, p)
        std = regions.color_std()
        cdiff = np.linalg.norm(dsum, axis=1) / np.maximum(cnt, 1)
        ctol = p.color_tol + p.color_texture * np.minimum(std[ea], std[eb])
        color_ok = texture_ok & (cdiff < ctol)
        small = np.minimum(n_a, n_b) < p.min_area * total
        # The plane fit of the union (the costly part) only where an edge can still be a
        # candidate of either phase; the others' cost is never read.
        fits, geo_cost = _union_fits(regions, ea, eb, p, jump_ok & (color_ok | small), cache)
        geom = fits & jump_ok
        cost = cdiff / ctol + geo_cost
        cand = geom & color_ok
        if not cand.any():  # phase two: small regions join their cheapest coplanar neighbour
            cand = geom & small
            if not cand.any():
                break
        merged = _apply_merges(regions, mapping, cand, cost, ea, eb)
        if merged is None:
            break
        new_id, mapping, count = merged
        alone = np.bincount(new_id, minlength=count)[new_id] == 1  # regions that did not merge
        ea, eb, dsum, cnt, jcnt, cache = _aggregate_edges(
            new_id[ea], new_id[eb], dsum, cnt, jcnt, cache, alone[ea] & alone[eb])
    if p.far_color_tol > 0:
        mapping, count = _merge_disjoint_coplanar(regions, mapping, count, total, p)
    # relabel by decreasing size
    order = np.argsort(-regions.n, kind="stable")
    rank = np.empty(count, np.int64)
    rank[order] = np.arange(count)
    out = np.where(labels >= 0, rank[mapping[np.maximum(labels, 0)]], -1)
    return out.astype(np.int32)


class TrainingFreeCues:
    """Default provider: ``TrainingFreeCues(params)(color, depth, K) -> PlaneCues``."""

    name = "default"
    embedding_dim = 3

    def __init__(self, params: TrainingFreeParams | None = None):
        self.params = params or TrainingFreeParams()

    def __call__(self, color, depth, K, index: int | None = None) -> PlaneCues:
        p = self.params
        color, depth, K = check_inputs(color, depth, K)
        prepared = weighted_points(depth, K)
        normals, nvalid = normals_from_depth(depth, K, p.normal_window, p.normal_step,
                                             prepared=prepared)
        seg = segment_planes(color, depth, K, p, normals, nvalid)
        n_seg = int(seg.max()) + 1
        codes = lattice_codes(n_seg, self.embedding_dim)
        emb = np.zeros(seg.shape + (self.embedding_dim,), np.float32)
        has = seg >= 0
        emb[has] = codes[seg[has]]
        prob = planar_probability(depth, K, normals, nvalid, seg, p, prepared)
        return PlaneCues(planar_prob=prob, embedding=emb, normals=normals,
                         valid=nvalid & has, segments=seg)


def planar_probability(depth, K, normals, nvalid, seg, params: TrainingFreeParams,
                       prepared=None) -> np.ndarray:
    """(H, W) float32 planar probability from local curvature and the segments' normal spread.

    ``prepared``: :func:`core.cues.normals.weighted_points` of ``depth``, when at hand."""
    p = params
    coarse, cvalid, support = normals_from_depth(depth, K, p.planarity_window, p.planarity_step,
                                                 return_support=True, prepared=prepared)
    ang = max_normal_curvature(coarse, cvalid, p.curvature_offsets)
    p_local = np.exp(-0.5 * (np.rad2deg(ang) / p.curvature_deg) ** 2)
    has = depth > 0
    # image border, holes: no local evidence either way
    p_local[~cvalid & has & ~support] = p.no_normal_prob
    # a depth edge or a surface curved enough to fail the inverse-depth linearity test
    p_local[~cvalid & has & support] = p.jump_prob
    # A pixel is planar when some window around it fits a plane: the best curvature score within
    # the curvature reach, so the bands along creases and depth edges (where every window
    # centred there straddles two surfaces) are not taken for clutter. Clutter stays low: no
    # window near it fits, and its segment's normal spread (below) is large.
    # Only measured curvature spreads; the no-evidence value of holes and borders does not.
    reach = 2 * max(p.curvature_offsets) + 1
    measured = np.where(cvalid, p_local, 0).astype(np.float32)
    p_local = np.maximum(p_local, cv2.dilate(measured, np.ones((reach, reach), np.uint8)))
    normals, nvalid = coarse, cvalid
    n_seg = int(seg.max()) + 1
    p_seg = np.ones(seg.shape, np.float64)
    if n_seg > 0:
        m = (seg >= 0) & nvalid
        s = seg[m]
        nrm = normals[m].astype(np.float64)
        cnt = np.bincount(s, minlength=n_seg).astype(np.float64)
        # the prepared x, y, z times a weight of 1 are the back-projected points, to the bit
        pc = [a[m] for a in prepared[2]] if prepared is not None else \
            [c[m].astype(np.float64) for c in np.moveaxis(backproject(depth, K), -1, 0)]
        bc = lambda w: np.bincount(s, weights=w, minlength=n_seg)
        s1, s2 = _moments(bc, pc)
        plane_n, _, _ = _plane_fit(cnt, s1, s2)
        prod = nrm * plane_n[s]
        dots = np.abs(prod[:, 0] + prod[:, 1] + prod[:, 2])
        mean_dot = bc(dots) / np.maximum(cnt, 1)
        spread = np.rad2deg(np.arccos(np.clip(mean_dot, -1, 1)))
        ps = np.exp(-0.5 * (spread / p.spread_deg) ** 2)
        ps[cnt < 3] = 1.0
        has = seg >= 0
        p_seg[has] = ps[seg[has]]
    prob = p_local * p_seg
    prob[~(depth > 0)] = 0
    return prob.astype(np.float32)
