"""Occupancy grids of plane polygons (core/polygons/outline.py): triangles rasterized into cells,
cleaned of voxel-scale noise, and traced into closed boundary loops.

Grid ``occ[i, j]`` covers cell ``[i, i+1] x [j, j+1]`` in cell units (plane ``u`` along ``i``,
``v`` along ``j``). NUMPY ONLY (also runs inside Blender); loops run over chunks of triangles,
filter passes and pointer-jumping rounds, never over cells or triangles.
"""

from __future__ import annotations

import numpy as np

# Rasterization works through triangles in chunks of at most this many candidate cells.
_CHUNK_CELLS = 1 << 22
def smooth_occupancy(occ: np.ndarray, radius: int) -> np.ndarray:
    """``occ`` cleaned of features narrower than a (2 radius + 1)-cell square, then straightened.

    Morphological opening (removes spikes) and closing (fills notches and pinholes) with that
    square, averaged over both orders, then a box filter applied twice per axis and a threshold
    at one half: sawtooth borders go to their mean line (a Douglas-Peucker chord through
    sawtooth tips would otherwise keep every tooth); a straight border stays where it is."""
    if radius <= 0:
        return occ
    # Closing then opening fills notches first and favours spikes; opening then closing the
    # reverse: their mean is biased neither way.
    close_open = _dilate(_erode(_erode(_dilate(occ, radius), radius), radius), radius)
    open_close = _erode(_dilate(_dilate(_erode(occ, radius), radius), radius), radius)
    f = 0.5 * (close_open.astype(np.float32) + open_close)
    for axis in (0, 1, 0, 1):  # half the radius: the box rounds convex corners
        f = _box_filter(f, max(1, radius // 2), axis)
    return f >= 0.5


def _dilate(occ: np.ndarray, r: int) -> np.ndarray:
    """Set where any cell of the (2r+1)-square around is set (separable: one pass per axis)."""
    return _window_sum(_window_sum(occ, r, 0) > 0, r, 1) > 0


def _erode(occ: np.ndarray, r: int) -> np.ndarray:
    """Set where every cell of the (2r+1)-square around is set."""
    w = 2 * r + 1
    return _window_sum(_window_sum(occ, r, 0) == w, r, 1) == w


def _box_filter(f: np.ndarray, r: int, axis: int) -> np.ndarray:
    """Mean over a (2r+1) window along ``axis`` (zero outside)."""
    return (_window_sum(f, r, axis) / np.float32(2 * r + 1)).astype(np.float32)


def _window_sum(f: np.ndarray, r: int, axis: int) -> np.ndarray:
    """Sum over a (2r+1) window along ``axis`` (zero outside), by a cumulative sum: exact
    integer counts for a boolean grid, float32 for a float one (cell values <= 1, so the
    rounding stays far below the thresholds used)."""
    dtype = np.int32 if f.dtype == bool else np.float32
    pad = [(0, 0), (0, 0)]
    pad[axis] = (r + 1, r)
    c = np.cumsum(np.pad(f.astype(dtype, copy=False), pad), axis=axis, dtype=dtype)
    n = f.shape[axis]
    hi = [slice(None)] * 2
    lo = [slice(None)] * 2
    hi[axis], lo[axis] = slice(2 * r + 1, 2 * r + 1 + n), slice(0, n)
    return c[tuple(hi)] - c[tuple(lo)]


def rasterize_triangles(tri: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean grid ``shape`` whose cell (i, j) is set when its centre (i+.5, j+.5) lies in one
    of the triangles ``tri`` (F,3,2) given in cell units (either winding; degenerate ones add
    nothing). Scanline fill: per triangle and cell row, the span of covered centres goes into
    a difference array (+1 at its first cell, -1 after its last), summed along the rows."""
    nx, ny = shape
    y = tri[:, :, 1]
    row_lo = np.maximum(np.ceil(y.min(axis=1) - 0.5), 0).astype(np.int64)
    row_hi = np.minimum(np.floor(y.max(axis=1) - 0.5), ny - 1).astype(np.int64)
    rows = np.maximum(row_hi - row_lo + 1, 0)
    diff = np.zeros((nx + 1) * ny, dtype=np.int64)
    bounds = np.searchsorted(np.cumsum(rows), np.arange(0, rows.sum(), _CHUNK_CELLS), "right")
    bounds = np.unique(np.concatenate([[0], bounds, [len(rows)]]))
    for s, e in zip(bounds[:-1], bounds[1:]):
        k = np.repeat(np.arange(s, e), rows[s:e])
        j = row_lo[k] + np.arange(len(k)) - np.repeat(np.cumsum(rows[s:e]) - rows[s:e], rows[s:e])
        lo, hi = _row_spans(tri[k], j + 0.5)
        i_lo = np.maximum(np.ceil(lo - 0.5), 0).astype(np.int64)
        i_hi = np.minimum(np.floor(hi - 0.5), nx - 1).astype(np.int64)
        ok = i_lo <= i_hi
        diff += np.bincount(i_lo[ok] * ny + j[ok], minlength=len(diff))
        diff -= np.bincount((i_hi[ok] + 1) * ny + j[ok], minlength=len(diff))
    return np.cumsum(diff.reshape(nx + 1, ny), axis=0)[:nx] > 0


def _row_spans(tri: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x-extent of each triangle (R,3,2) on the horizontal line at ``y`` (R,); an empty span
    (lo > hi) where the line misses it."""
    p, q = tri, np.roll(tri, -1, axis=1)
    y0, y1, yy = p[..., 1], q[..., 1], y[:, None]
    crosses = (np.minimum(y0, y1) <= yy) & (yy <= np.maximum(y0, y1)) & (y0 != y1)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = p[..., 0] + (yy - y0) * (q[..., 0] - p[..., 0]) / (y1 - y0)
    lo = np.where(crosses, x, np.inf).min(axis=1)
    hi = np.where(crosses, x, -np.inf).max(axis=1)
    return lo, hi


# Directions of crack edges: 0 +x, 1 +y, 2 -x, 3 -y; a left turn is (d + 1) % 4.
_STEP = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]])


def trace_loops(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed boundary loops of the set cells of ``occ`` (W,H) with the set side on the left.

    Returns ``(points (K,2) float64 grid-corner coordinates, starts (L,) int64)``: loop ``l`` is
    ``points[starts[l]:starts[l+1]]``, reduced to its corners. Outer loops run counter-clockwise,
    holes clockwise. The border cells of ``occ`` must be empty."""
    if occ[0].any() or occ[-1].any() or occ[:, 0].any() or occ[:, -1].any():
        raise ValueError("trace_loops: the grid's border cells must be empty")
    start, direction = _crack_edges(occ)
    if len(start) == 0:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    nxt = _next_edges(start, direction, occ.shape[1] + 1)
    loop_id, rank = _order_cycles(nxt)
    order = np.lexsort((rank, loop_id))
    start, direction, loop_id = start[order], direction[order], loop_id[order]
    first = np.flatnonzero(np.r_[True, loop_id[1:] != loop_id[:-1]])
    prev = np.arange(len(start)) - 1
    last = np.r_[first[1:], len(start)] - 1
    prev[first] = last
    corner = direction != direction[prev]  # keep a vertex only where the walk turns
    points = start[corner].astype(np.float64)
    starts = np.searchsorted(np.flatnonzero(corner), first)
    return points, starts


def _crack_edges(occ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges between set and unset cells: start corners (E,2) and directions (E,)."""
    o = occ.astype(np.int8)
    dv = o[1:, :] - o[:-1, :]  # vertical edge at x = i + 1 between cells i and i + 1
    dh = o[:, 1:] - o[:, :-1]  # horizontal edge at y = j + 1
    up_i, up_j = np.nonzero(dv < 0)  # left cell set: walk +y from (i+1, j)
    dn_i, dn_j = np.nonzero(dv > 0)  # right cell set: walk -y from (i+1, j+1)
    px_i, px_j = np.nonzero(dh > 0)  # upper cell set: walk +x from (i, j+1)
    mx_i, mx_j = np.nonzero(dh < 0)  # lower cell set: walk -x from (i+1, j+1)
    start = np.concatenate([np.stack([px_i, px_j + 1], 1), np.stack([up_i + 1, up_j], 1),
                            np.stack([mx_i + 1, mx_j + 1], 1), np.stack([dn_i + 1, dn_j + 1], 1)])
    direction = np.repeat(np.arange(4), [len(px_i), len(up_i), len(mx_i), len(dn_i)])
    return start.astype(np.int64), direction


def _next_edges(start: np.ndarray, direction: np.ndarray, ny: int) -> np.ndarray:
    """Successor of each edge: the edge leaving its end corner, preferring a left turn (which
    keeps diagonal set cells apart at a saddle), then straight on, then a right turn."""
    key = (start[:, 0] * ny + start[:, 1]) * 4 + direction
    order = np.argsort(key)
    skey = key[order]
    end = start + _STEP[direction]
    end_key = (end[:, 0] * ny + end[:, 1]) * 4
    nxt = np.full(len(start), -1, dtype=np.int64)
    for turn in (3, 0, 1):  # right, straight, left: later (preferred) turns overwrite
        want = end_key + (direction + turn) % 4
        pos = np.minimum(np.searchsorted(skey, want), len(skey) - 1)
        hit = skey[pos] == want
        nxt[hit] = order[pos[hit]]
    if (nxt < 0).any():
        raise AssertionError("trace_loops: an open crack chain (bug)")
    return nxt


def _order_cycles(nxt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the permutation ``nxt``: each element's cycle id (its smallest member) and its rank
    along the cycle from that member, by pointer jumping (log2 of the longest cycle rounds)."""
    n = len(nxt)
    label = np.arange(n)
    jump = nxt.copy()
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        label = np.minimum(label, label[jump])
        jump = jump[jump]
    # Break each cycle before its smallest member, then rank by distance to the list's end.
    terminal = nxt == label
    dist = np.where(terminal, 0, 1)
    succ = np.where(terminal, np.arange(n), nxt)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 1):
        dist = dist + dist[succ]
        succ = succ[succ]
    return label, -dist
