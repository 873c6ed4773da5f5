"""Clean boundary polygons of planarized plane meshes (docs/METHOD.md, Polygons).

A plane of the planarized mesh (core/planes/planarize.py) is a patch of marching-cubes triangles
with jagged borders, slivers and possibly bow-tie vertices. :func:`mesh_polygons` turns it into one
:class:`PlanePolygon` per connected part: an outer boundary and its holes, simplified within a
tolerance, every vertex exactly on the plane. How:

1. project the triangles to the plane basis (:func:`plane_basis`) and rasterize them into an
   occupancy grid of cells ``tolerance / 4`` wide (coarser if the grid would exceed ``max_cells``);
   sampling cell centres makes the occupied area an unbiased estimate of the mesh's area and is
   blind to overlapping, folded or degenerate triangles; morphological opening and closing and
   a box filter then remove voxel-scale spikes, notches and sawtooth (core/polygons/occupancy.py);
2. trace the grid's crack edges (between occupied and empty cells) into closed loops with the
   occupied side on the left, so outer boundaries run counter-clockwise and holes clockwise seen
   from +normal; at a saddle corner the walk turns left, keeping diagonal cells apart (loops
   may touch at a point, never cross);
3. simplify all loops at once with Douglas-Peucker (core/polygons/loops.py), move each kept
   vertex to the meeting point of the least-squares lines of the traced runs on either side
   (DP vertices sit on the traced contour, which cuts corners), and lift the loops back to 3-D
   on the plane.

NUMPY ONLY: this module also runs inside Blender's Python. Loops run over planes, polygon loops
and simplification levels, never over vertices, cells or triangles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# signed_area and point_in_loop are also used from here (airplanes_blender/plane_cleanup.py).
from .loops import (
    fit_loop_edges,
    loop_areas,
    loops_are_simple,
    point_in_loop,
    segment_argmax,
    signed_area,
    simplify_loops,
)
from .occupancy import rasterize_triangles, smooth_occupancy, trace_loops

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
      extent would need more than ``max_cells`` cells (the peak is about 20 bytes a cell).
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
    far = segment_argmax(np.linalg.norm(points - points[starts][loop_of], axis=1), starts, ends)
    local = np.arange(len(points)) - starts[loop_of]
    return starts[loop_of] + (local + (far - starts)[loop_of]) % size[loop_of]


def _inside_probe(loop: np.ndarray) -> np.ndarray:
    """A point just to the right of the loop's first edge: inside the empty cell of a hole."""
    d = loop[1] - loop[0]
    d = d / np.linalg.norm(d)
    return ((loop[0] + loop[1]) / 2
            + 1e-3 * np.linalg.norm(loop[1] - loop[0]) * np.array([d[1], -d[0]]))
