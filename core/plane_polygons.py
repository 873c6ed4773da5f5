"""Clean boundary polygons of planarized plane meshes (issue #7).

A plane of the planarized mesh (core/planarize.py) is a patch of marching-cubes triangles with
jagged borders, slivers and possibly bow-tie vertices. :func:`mesh_polygons` turns it into one
:class:`PlanePolygon` per connected part: an outer boundary and its holes, simplified within a
tolerance, every vertex exactly on the plane. How:

1. project the triangles to the plane basis (:func:`plane_basis`) and rasterize them into an
   occupancy grid of cells ``tolerance / 4`` wide (coarser if the grid would exceed ``max_cells``);
   sampling cell centres makes the occupied area an unbiased estimate of the mesh's area and is
   blind to overlapping, folded or degenerate triangles; a box filter and a threshold at one
   half then straighten voxel-scale sawtooth borders (:func:`smooth_occupancy`);
2. trace the grid's crack edges (between occupied and empty cells) into closed loops with the
   occupied side on the left, so outer boundaries run counter-clockwise and holes clockwise seen
   from +normal; at a saddle corner the walk turns left, keeping diagonal cells apart (loops
   may touch at a point, never cross);
3. simplify all loops at once with Douglas-Peucker (:func:`simplify_loops`), move each kept
   vertex to the meeting point of the least-squares lines of the traced runs on either side
   (:func:`fit_loop_edges`; DP vertices sit on the traced contour, which cuts corners), and lift
   the loops back to 3-D on the plane.

NUMPY ONLY: this module also runs inside Blender's Python. Loops run over planes, polygon loops
and simplification levels, never over vertices, cells or triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Rasterization works through triangles in chunks of at most this many candidate cells.
_CHUNK_CELLS = 1 << 22
# Relative area error above which mesh_polygons retries with less smoothing.
_AREA_RTOL = 0.01


@dataclass
class PlanePolygon:
    """One connected part of a plane: ``n . x + d = 0`` (docs/CONTRACTS.md).

    ``outer`` (N,3) float64 counter-clockwise seen from +normal; ``holes`` each (M,3) clockwise.
    All vertices lie on the plane."""

    normal: np.ndarray
    offset: float
    outer: np.ndarray
    holes: list[np.ndarray] = field(default_factory=list)

    def loops_2d(self) -> list[np.ndarray]:
        """Outer then holes as (K,2) coordinates in :func:`plane_basis` of the normal."""
        u, v = plane_basis(self.normal)
        return [np.stack([loop @ u, loop @ v], axis=1) for loop in [self.outer, *self.holes]]

    def area(self) -> float:
        """Area of the outer boundary minus the holes (m^2)."""
        loops = self.loops_2d()
        return abs(signed_area(loops[0])) - sum(abs(signed_area(h)) for h in loops[1:])

    @property
    def vertex_count(self) -> int:
        return len(self.outer) + sum(len(h) for h in self.holes)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``u, v`` spanning the plane with ``u x v = normal``.

    Chosen so that walls get a horizontal ``u`` and an upward ``v`` when z is up, and a floor
    (``+z``) gets ``u = x``, ``v = y``."""
    n = _unit(normal, "normal")
    helper = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def fit_plane(points: np.ndarray, normal_hint: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """Least-squares plane through ``points`` (N,3): ``(unit normal, d)`` with ``n . x + d = 0``.

    The normal is the smallest singular direction of the centred points, flipped to agree with
    ``normal_hint`` when given (otherwise its largest component is made positive). Raises
    ``ValueError`` for fewer than 3 points, non-finite values, or collinear/coincident points."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        raise ValueError(f"fit_plane needs at least 3 points, got {len(p)}")
    if not np.isfinite(p).all():
        raise ValueError("fit_plane: points contain NaN or infinite values")
    centre = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - centre, full_matrices=False)
    if s[0] <= 1e-12 or s[1] <= 1e-9 * s[0]:
        raise ValueError(f"fit_plane: the {len(p)} points are collinear or coincident; "
                         "they do not define a plane")
    n = vt[2]
    if normal_hint is not None:
        if float(n @ np.asarray(normal_hint, dtype=np.float64).reshape(3)) < 0:
            n = -n
    elif n[np.argmax(np.abs(n))] < 0:
        n = -n
    return n, float(-(n @ centre))


def signed_area(loop: np.ndarray) -> float:
    """Shoelace area of a closed (K,2) loop: positive when counter-clockwise."""
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def lift_to_plane(uv: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """3-D points (K,3) on the plane ``n . x + d = 0`` at plane coordinates ``uv`` (K,2)."""
    n = _unit(normal, "normal")
    u, v = plane_basis(n)
    return (-offset * n) + uv[:, :1] * u + uv[:, 1:2] * v


def mesh_polygons(vertices: np.ndarray, faces: np.ndarray, normal: np.ndarray, offset: float,
                  tolerance: float = 0.02, min_hole_area: float | None = None, *,
                  min_part_area: float | None = None, cell_size: float | None = None,
                  smooth_radius: float | None = None, max_cells: int = 1 << 22
                  ) -> list[PlanePolygon]:
    """One :class:`PlanePolygon` per connected part of the triangles ``faces`` (F,3) over
    ``vertices`` (V,3) on the plane ``normal . x + offset = 0``, largest first.

    - ``tolerance`` (m): the largest distance of a simplified boundary from the traced one.
    - ``min_hole_area`` (m^2, default ``(4 * tolerance)^2``): smaller holes are noise, dropped;
      ``min_part_area`` (default the same) does the same for parts.
    - ``smooth_radius`` (m, default ``2 * tolerance``): the occupancy is smoothed over about
      this distance before tracing (:func:`smooth_occupancy`), so spikes, notches and sawtooth
      of a TSDF mesh's voxel scale vanish (at 2 cm, those of a 4 cm TSDF); 0 turns it off.
      Where that changes the area by more than 1% (a narrow plane), the radius is halved
      until it does not (down to 0), keeping the closest result.
    - ``cell_size`` (m, default ``tolerance / 4``): raster cell; coarsened when the plane's
      extent would need more than ``max_cells`` cells (the peak is about 40 bytes a cell).
    Vertices off the plane are projected onto it."""
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0 m, got {tolerance}")
    normal = _unit(normal, "normal")
    min_hole_area = (4 * tolerance) ** 2 if min_hole_area is None else float(min_hole_area)
    min_part_area = min_hole_area if min_part_area is None else float(min_part_area)
    tri = _plane_triangles(vertices, faces, normal)
    if len(tri) == 0:
        return []
    lo = tri.reshape(-1, 2).min(axis=0)
    extent = tri.reshape(-1, 2).max(axis=0) - lo
    cell = _cell_size(extent, tolerance / 4 if cell_size is None else float(cell_size), max_cells)
    radius = int(round((2 * tolerance if smooth_radius is None else smooth_radius) / cell))
    margin = 1 + 2 * radius  # empty cells all round, also after smoothing
    origin = lo - margin * cell
    shape = tuple((np.ceil(extent / cell).astype(np.int64) + 2 * margin + 1).tolist())
    raw = rasterize_triangles((tri - origin) / cell, shape)
    raw_area = float(raw.sum()) * cell * cell
    best, best_err = [], np.inf
    # Smoothing eats planes narrower than its radius: halve it until the area is within 1%
    # of the traced mesh's, and keep the closest try.
    for r in _halvings(radius):
        points, starts = trace_loops(smooth_occupancy(raw, r))
        polys = (_assemble(points * cell + origin, starts, tolerance, min_hole_area,
                           min_part_area, normal, offset) if len(starts) else [])
        err = abs(sum(p.area() for p in polys) - raw_area) / max(raw_area, 1e-300)
        if err < best_err:
            best, best_err = polys, err
        if err <= _AREA_RTOL:
            break
    return best


def _halvings(radius: int) -> list[int]:
    out = [radius]
    while out[-1] > 0:
        out.append(out[-1] // 2)
    return out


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


def _unit(vector, name: str) -> np.ndarray:
    v = np.asarray(vector, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"{name} must be a non-zero finite 3-vector, got {v.tolist()}")
    return v / norm


def _plane_triangles(vertices, faces, normal) -> np.ndarray:
    """Triangles (F,3,2) in plane coordinates."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError(f"faces index vertices 0..{len(v) - 1}, found {f.min()}..{f.max()}")
    if not np.isfinite(v).all():
        raise ValueError("vertices contain NaN or infinite values")
    u, w = plane_basis(normal)
    uv = np.stack([v @ u, v @ w], axis=1)
    return uv[f]


def _cell_size(extent: np.ndarray, cell: float, max_cells: int) -> float:
    if not cell > 0:
        raise ValueError(f"cell_size must be > 0 m, got {cell}")
    cells = float(np.prod(extent / cell + 12))
    if cells > max_cells:  # coarsen: a huge plane gets a coarser trace, not a refused one
        cell *= float(np.sqrt(cells / max_cells)) * 1.01
    return cell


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


def _cross2(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]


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
    far = _segment_argmax(d0, starts, ends)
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
        best = _segment_argmax(dist, bounds, bounds + cnt)
        split = dist[best] > tolerance
        mid = idx[best[split]]
        keep[mid] = True
        s, e, loop_s = (np.concatenate([s[split], mid]), np.concatenate([mid, e[split]]),
                        np.concatenate([loop_s[split]] * 2))
    return keep


def _segment_argmax(values: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Index of the largest value within each range [starts, ends) (first one on ties)."""
    seg = np.repeat(np.arange(len(starts)), ends - starts)
    order = np.lexsort((-values, seg))
    return order[np.searchsorted(seg[order], np.arange(len(starts)))]


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                              1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _assemble(points, starts, tolerance, min_hole_area, min_part_area, normal, offset
              ) -> list[PlanePolygon]:
    """Raw loops -> simplified polygons: holes go to the smallest outer loop containing them."""
    ends = np.r_[starts[1:], len(points)]
    points = points[_far_start_order(points, starts)]
    areas = loop_areas(points, starts)
    keep = simplify_loops(points, starts, tolerance)
    fitted = fit_loop_edges(points, starts, keep, max_shift=2 * tolerance)
    kept_starts = np.searchsorted(np.flatnonzero(keep), starts)
    kept_ends = np.r_[kept_starts[1:], len(fitted)]
    simple = []
    for s, e, ks, ke in zip(starts, ends, kept_starts, kept_ends):
        loop = fitted[ks:ke]
        simple.append(loop if loops_are_simple([loop]) else points[s:e][keep[s:e]])
    outers = [i for i in np.argsort(-areas) if areas[i] >= min_part_area and len(simple[i]) >= 3]
    holes: dict[int, list[np.ndarray]] = {i: [] for i in outers}
    for h in np.flatnonzero((areas < 0) & (-areas >= min_hole_area)):
        if len(simple[h]) < 3:
            continue
        probe = _inside_probe(points[starts[h]:ends[h]])
        inside = [i for i in outers if point_in_loop(probe, points[starts[i]:ends[i]])]
        if inside:
            holes[min(inside, key=lambda i: areas[i])].append(simple[h])
    return [PlanePolygon(normal=normal.copy(), offset=float(offset),
                         outer=lift_to_plane(simple[i], normal, offset),
                         holes=[lift_to_plane(h, normal, offset) for h in holes[i]])
            for i in outers]


def _far_start_order(points: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Index order that rotates each loop to begin at its point farthest from its first one:
    an extreme point, so the loop's forced first Douglas-Peucker vertex is a real corner rather
    than wherever the trace began."""
    ends = np.r_[starts[1:], len(points)]
    size = ends - starts
    loop_of = np.repeat(np.arange(len(starts)), size)
    far = _segment_argmax(np.linalg.norm(points - points[starts][loop_of], axis=1), starts, ends)
    local = np.arange(len(points)) - starts[loop_of]
    return starts[loop_of] + (local + (far - starts)[loop_of]) % size[loop_of]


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
    idx = np.repeat(kept, count) + np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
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
    x = np.stack([(ha * nb[:, 1] - hb * na[:, 1]) / safe, (na[:, 0] * hb - nb[:, 0] * ha) / safe], 1)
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
    d1, d2 = _cross2(q2 - q1, p1 - q1), _cross2(q2 - q1, p2 - q1)
    d3, d4 = _cross2(p2 - p1, q1 - p1), _cross2(p2 - p1, q2 - p1)
    proper = (d1 * d2 < -eps) & (d3 * d4 < -eps)
    near = ((np.abs(d1) <= eps) & _on_segment(q1, q2, p1)) | ((np.abs(d2) <= eps) & _on_segment(q1, q2, p2))
    near |= ((np.abs(d3) <= eps) & _on_segment(p1, p2, q1)) | ((np.abs(d4) <= eps) & _on_segment(p1, p2, q2))
    return proper | near


def _on_segment(a, b, p) -> np.ndarray:
    return ((np.minimum(a[..., 0], b[..., 0]) <= p[..., 0]) & (p[..., 0] <= np.maximum(a[..., 0], b[..., 0]))
            & (np.minimum(a[..., 1], b[..., 1]) <= p[..., 1]) & (p[..., 1] <= np.maximum(a[..., 1], b[..., 1])))


def _inside_probe(loop: np.ndarray) -> np.ndarray:
    """A point just to the right of the loop's first edge: inside the empty cell of a hole."""
    d = loop[1] - loop[0]
    d = d / np.linalg.norm(d)
    return (loop[0] + loop[1]) / 2 + 1e-3 * np.linalg.norm(loop[1] - loop[0]) * np.array([d[1], -d[0]])


def point_in_loop(p: np.ndarray, loop: np.ndarray) -> bool:
    """Crossing-number test of the point ``p`` (2,) against the closed loop (K,2)."""
    a, b = loop, np.roll(loop, -1, axis=0)
    straddle = (a[:, 1] > p[1]) != (b[:, 1] > p[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a[:, 0] + (p[1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return bool(np.count_nonzero(straddle & (x > p[0])) % 2)
