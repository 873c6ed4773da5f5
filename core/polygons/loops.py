"""Closed 2-D loops, many at once: ``points (K,2)`` with ``starts (L,)`` (loop ``l`` is
``points[starts[l]:starts[l+1]]``), as traced by core/polygons/occupancy.py.

Douglas-Peucker simplification, least-squares corner fitting, areas, point-in-loop and
simplicity tests. NUMPY ONLY (also runs inside Blender); loops run over recursion levels and
chunks of edge pairs, never over points.
"""

from __future__ import annotations

import numpy as np


def signed_area(loop: np.ndarray) -> float:
    """Shoelace area of a closed (K,2) loop: positive when counter-clockwise."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def cross2(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


def simplify_loops(points: np.ndarray, starts: np.ndarray, tolerance: float) -> np.ndarray:
    """Douglas-Peucker over closed loops ``points[starts[l]:starts[l+1]]`` (K,2) all at once.

    Each loop is split at its first point and the point farthest from it; a chord is split at
    its farthest interior point while that lies more than ``tolerance`` from it. Returns the
    keep mask (K,). One numpy pass per recursion level over every open chord."""
    n = len(points)
    ends = np.r_[starts[1:], n]
    keep = np.zeros(n, dtype=bool)
    keep[starts] = True
    # Chords are index pairs (s, e) in an index space where loop l's e == ends[l] means
    # starts[l] again (the loop closed).
    loop_of = np.repeat(np.arange(len(starts)), ends - starts)
    d0 = np.linalg.norm(points - points[starts][loop_of], axis=1)
    far = segment_argmax(d0, starts, ends)
    keep[far] = True
    s = np.concatenate([starts, far])
    e = np.concatenate([far, ends])
    loop_s = np.concatenate([np.arange(len(starts))] * 2)
    while len(s):
        open_ = e - s > 1
        s, e, loop_s = s[open_], e[open_], loop_s[open_]
        if not len(s):
            break
        cnt = e - s - 1
        seg = np.repeat(np.arange(len(s)), cnt)
        idx = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt) + np.repeat(s + 1, cnt)
        end_pt = np.where((e == ends[loop_s])[:, None], points[starts[loop_s]],
                          points[np.minimum(e, n - 1)])
        dist = _point_segment_distance(points[idx], points[s][seg], end_pt[seg])
        bounds = np.r_[0, np.cumsum(cnt)[:-1]]
        best = segment_argmax(dist, bounds, bounds + cnt)
        split = dist[best] > tolerance
        mid = idx[best[split]]
        keep[mid] = True
        s, e, loop_s = (np.concatenate([s[split], mid]), np.concatenate([mid, e[split]]),
                        np.concatenate([loop_s[split]] * 2))
    return keep


def segment_argmax(values: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Index of the largest value within each range [starts, ends) (first one on ties)."""
    seg = np.repeat(np.arange(len(starts)), ends - starts)
    order = np.lexsort((-values, seg))
    return order[np.searchsorted(seg[order], np.arange(len(starts)))]


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                              1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def loop_areas(points: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Signed shoelace areas of the closed loops ``points[starts[l]:starts[l+1]]``."""
    nxt = _next_in_loop(len(points), starts)
    cross = points[:, 0] * points[nxt, 1] - points[nxt, 0] * points[:, 1]
    return 0.5 * np.add.reduceat(cross, starts) if len(starts) else np.zeros(0)


def _next_in_loop(n: int, starts: np.ndarray) -> np.ndarray:
    nxt = np.arange(1, n + 1)
    nxt[np.r_[starts[1:], n] - 1] = starts
    return nxt


def fit_loop_edges(points: np.ndarray, starts: np.ndarray, keep: np.ndarray,
                   max_shift: float) -> np.ndarray:
    """Move each kept vertex of the loops to the intersection of the least-squares lines of the
    two runs of traced points on either side of it (DP vertices sit on the traced contour, so a
    rounded corner would otherwise be cut by a chord). A vertex whose lines are nearly parallel
    or meet farther than ``max_shift`` from it stays where it is. Returns (kept, 2)."""
    kept = np.flatnonzero(keep)
    loop_of = np.searchsorted(starts, kept, side="right") - 1
    ends = np.r_[starts[1:], len(points)]
    run_end = np.r_[kept[1:], 0]  # the next kept vertex, or the loop end for a loop's last run
    last = np.r_[loop_of[1:] != loop_of[:-1], True]
    run_end[last] = ends[loop_of[last]]
    count = run_end - kept + 1
    idx = (np.repeat(kept, count) + np.arange(count.sum())
           - np.repeat(np.cumsum(count) - count, count))
    closing = idx == np.repeat(ends[loop_of], count)
    idx[closing] = np.repeat(starts[loop_of], count)[closing]
    # Segments between consecutive run points, weighted by length (the traced contour is
    # reduced to its corners, so a long straight stretch is just two points).
    seg_a, seg_b = points[idx[:-1]], points[idx[1:]]
    inner = np.ones(len(idx) - 1, dtype=bool)
    inner[np.cumsum(count)[:-1] - 1] = False  # no segment across two runs
    seg_a, seg_b = seg_a[inner], seg_b[inner]
    length = np.linalg.norm(seg_b - seg_a, axis=1)
    bounds = np.r_[0, np.cumsum(count - 1)[:-1]]
    total = np.maximum(np.add.reduceat(length, bounds), 1e-300)
    mid, d = (seg_a + seg_b) / 2, seg_b - seg_a
    c = np.add.reduceat(mid * length[:, None], bounds) / total[:, None]
    q = mid - np.repeat(c, count - 1, axis=0)
    def moment(i: int, j: int) -> np.ndarray:
        return np.add.reduceat(length * (q[:, i] * q[:, j] + d[:, i] * d[:, j] / 12), bounds)
    sxx, syy, sxy = moment(0, 0), moment(1, 1), moment(0, 1)
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    n = np.stack([-np.sin(theta), np.cos(theta)], axis=1)  # line of run r: n . x = h
    h = np.einsum("ij,ij->i", n, c)
    prev = np.arange(len(kept)) - 1
    first = np.r_[True, loop_of[1:] != loop_of[:-1]]
    prev[first] = np.flatnonzero(last)
    na, nb, ha, hb = n[prev], n, h[prev], h
    det = na[:, 0] * nb[:, 1] - na[:, 1] * nb[:, 0]
    safe = np.where(np.abs(det) > 1e-9, det, 1.0)
    x = np.stack([(ha * nb[:, 1] - hb * na[:, 1]) / safe,
                  (na[:, 0] * hb - nb[:, 0] * ha) / safe], 1)
    orig = points[kept]
    ok = (np.abs(det) > np.sin(np.radians(10))) & (np.linalg.norm(x - orig, axis=1) <= max_shift)
    return np.where(ok[:, None], x, orig)


def loops_are_simple(loops: list[np.ndarray], eps: float = 1e-12) -> bool:
    """True when no two edges of the closed loops (each (K,2)) cross or touch, apart from
    consecutive edges of one loop sharing their vertex. O(E^2) over the edges, in chunks."""
    if any(len(loop) < 3 for loop in loops):
        return False
    a = np.concatenate(loops)
    b = np.concatenate([np.roll(loop, -1, axis=0) for loop in loops])
    sizes = np.array([len(loop) for loop in loops])
    loop_id = np.repeat(np.arange(len(loops)), sizes)
    pos = np.arange(len(a)) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    chunk = max(1, (1 << 20) // max(len(a), 1))  # edge pairs per pass: ~16 MB temporaries
    for s in range(0, len(a), chunk):
        i = np.arange(s, min(s + chunk, len(a)))[:, None]
        j = np.arange(len(a))[None, :]
        gap = np.abs(pos[i] - pos[j])
        same = loop_id[i] == loop_id[j]
        adjacent = same & ((gap == 1) | (gap == sizes[loop_id[i]] - 1))
        test = (j > i) & ~adjacent
        if (test & _segments_touch(a[i], b[i], a[j], b[j], eps)).any():
            return False
    return True


def _segments_touch(p1, p2, q1, q2, eps: float) -> np.ndarray:
    """Whether segments p1-p2 and q1-q2 (broadcast arrays (...,2)) intersect, ends included."""
    d1, d2 = cross2(q2 - q1, p1 - q1), cross2(q2 - q1, p2 - q1)
    d3, d4 = cross2(p2 - p1, q1 - p1), cross2(p2 - p1, q2 - p1)
    proper = (d1 * d2 < -eps) & (d3 * d4 < -eps)
    near = (((np.abs(d1) <= eps) & _on_segment(q1, q2, p1))
            | ((np.abs(d2) <= eps) & _on_segment(q1, q2, p2)))
    near |= (((np.abs(d3) <= eps) & _on_segment(p1, p2, q1))
             | ((np.abs(d4) <= eps) & _on_segment(p1, p2, q2)))
    return proper | near


def _on_segment(a, b, p) -> np.ndarray:
    return ((np.minimum(a[..., 0], b[..., 0]) <= p[..., 0])
            & (p[..., 0] <= np.maximum(a[..., 0], b[..., 0]))
            & (np.minimum(a[..., 1], b[..., 1]) <= p[..., 1])
            & (p[..., 1] <= np.maximum(a[..., 1], b[..., 1])))


def point_in_loop(p: np.ndarray, loop: np.ndarray) -> bool:
    """Crossing-number test of the point ``p`` (2,) against the closed loop (K,2)."""
    a, b = loop, np.roll(loop, -1, axis=0)
    straddle = (a[:, 1] > p[1]) != (b[:, 1] > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(straddle & (x > p[0])) % 2)
