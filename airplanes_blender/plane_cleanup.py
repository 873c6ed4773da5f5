"""Clean plane geometry: clean polygons instead of jagged triangles, and no gaps where planes meet.

The polygons come from the engine (``core.polygons.outline.mesh_polygons``, ``core.polygons.gaps``);
here they become Blender faces. A polygon with holes is cut into n-gons by Blender's constrained
Delaunay triangulation (``delaunay_2d_cdt``, output type 5: n-gons that are valid BMesh faces,
holes left out), in the plane's 2-D basis, then lifted back onto the plane exactly.

Simplifying works in each plane's capture frame (``plane_objects``); closing gaps needs all the
planes in one frame, so it works in world coordinates and stores the result back in each plane's
capture frame.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Vector
from mathutils.geometry import delaunay_2d_cdt

from ..core.polygons.gaps import close_gaps
from ..core.polygons.outline import (
    PlanePolygon,
    lift_to_plane,
    mesh_polygons,
    plane_basis,
    point_in_loop,
    signed_area,
)
from .plane_objects import (
    CLEAN,
    capture_vertices,
    face_starts,
    frame_matrix,
    plane_of,
    polygons,
    store_plane,
    transform_points,
    triangles,
    world_plane,
    world_vertices,
)
from .plane_texture import refresh_uvs

_CDT_NGONS_NO_HOLES = 5
_CDT_EPSILON = 1e-6  # metres: CDT merges vertices closer than this


class PlaneCleanupError(ValueError):
    """A plane could not be cleaned up; the message names it."""


def polygon_faces(polygon: PlanePolygon) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(points (V,3) on the plane, face sizes (F,), vertex indices)`` covering ``polygon``:
    its outline minus its holes as a few n-gons."""
    loops = polygon.loops_2d()
    coords = [Vector(p) for p in np.concatenate(loops).tolist()]
    bounds = np.cumsum([0] + [len(loop) for loop in loops])
    faces = [list(range(s, e)) for s, e in zip(bounds[:-1], bounds[1:])]
    verts, _edges, out_faces, *_ = delaunay_2d_cdt(coords, [], faces, _CDT_NGONS_NO_HOLES,
                                                   _CDT_EPSILON)
    # CDT takes and gives Python sequences; a clean polygon has tens of vertices, not thousands.
    uv = np.array([v[:] for v in verts], np.float64).reshape(-1, 2)
    sizes = np.array([len(f) for f in out_faces], np.int32)
    index = np.array([i for f in out_faces for i in f], np.int32)
    return lift_to_plane(uv, polygon.normal, polygon.offset), sizes, index


def polygons_to_mesh(polys: list[PlanePolygon]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All of ``polys`` as one face set (one step per polygon; a plane has a few)."""
    points, sizes, index, base = [], [], [], 0
    for polygon in polys:
        p, s, i = polygon_faces(polygon)
        points.append(p)
        sizes.append(s)
        index.append(i + base)
        base += len(p)
    if not points:
        return np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros(0, np.int32)
    return np.concatenate(points), np.concatenate(sizes), np.concatenate(index)


def _cycles(succ: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the permutation ``succ``: each element's cycle id (its smallest member) and an
    ordering key along the cycle, by pointer doubling (log2 of the longest cycle rounds)."""
    n = len(succ)
    rounds = int(np.ceil(np.log2(max(n, 2)))) + 1
    label, jump = np.arange(n), succ.copy()
    for _ in range(rounds):
        label, jump = np.minimum(label, label[jump]), jump[jump]
    last = succ == label  # cut each cycle before its smallest member; count steps to the cut
    dist, step = np.where(last, 0, 1), np.where(last, np.arange(n), succ)
    for _ in range(rounds):
        dist, step = dist + dist[step], step[step]
    return label, -dist


def face_outline(points: np.ndarray, sizes: np.ndarray, loops: np.ndarray, normal: np.ndarray,
                 offset: float) -> list[PlanePolygon]:
    """The exact outline of faces wound counter-clockwise seen from +``normal`` (as
    :func:`polygon_faces` makes them): edges used by one face, chained into loops; loops that
    run counter-clockwise are outer boundaries, clockwise ones holes of the smallest outer
    boundary around them."""
    if len(sizes) == 0:
        return []
    starts = face_starts(sizes)
    following = np.arange(len(loops)) + 1
    following[starts + sizes - 1] = starts
    a, b = loops, loops[following]
    key = np.minimum(a, b) * len(points) + np.maximum(a, b)
    _, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    boundary = count[inverse.reshape(-1)] == 1
    a, b = a[boundary], b[boundary]
    by_start = np.argsort(a, kind="stable")
    succ = by_start[np.searchsorted(a[by_start], b)]  # the boundary edge leaving each end
    label, rank = _cycles(succ)
    order = np.lexsort((rank, label))
    cut = np.flatnonzero(np.r_[True, label[order][1:] != label[order][:-1]])
    u, v = plane_basis(normal)
    rings = [points[a[idx]] for idx in np.split(order, cut[1:])]
    flat = [np.stack([r @ u, r @ v], axis=1) for r in rings]
    area = np.array([signed_area(f) for f in flat])
    outers = [i for i in np.argsort(area) if area[i] > 0]  # smallest outer first
    holes: dict[int, list[np.ndarray]] = {i: [] for i in outers}
    for h in np.flatnonzero(area < 0):  # one step per loop, a plane has a few
        probe = flat[h][:2].mean(axis=0)
        around = [i for i in outers if point_in_loop(probe, flat[i])]
        if around:
            holes[around[0]].append(rings[h])
    return [PlanePolygon(np.asarray(normal, np.float64), float(offset), rings[i], holes[i])
            for i in outers[::-1]]


def plane_polygons(obj: bpy.types.Object, points: np.ndarray, normal: np.ndarray,
                   offset: float, tolerance: float) -> list[PlanePolygon]:
    """``obj``'s polygons from ``points`` (its vertices in some frame) on ``normal, offset``
    (the same frame): read exactly from clean faces, else traced from its triangles."""
    if obj.get(CLEAN):
        polys = face_outline(points, *polygons(obj.data), normal, offset)
        if polys:
            return polys
    return mesh_part_polygons(obj.name, points, triangles(obj.data), normal, offset, tolerance)


def simplify_planes(objects: list[bpy.types.Object], tolerance: float = 0.02) -> int:
    """Replace each plane's faces by its clean polygons (capture frame, on its stored plane).
    All are computed before any is changed: one that fails leaves every plane as it was."""
    polys = [mesh_part_polygons(o.name, capture_vertices(o), triangles(o.data), *plane_of(o),
                            tolerance) for o in objects]
    for obj, mine in zip(objects, polys):
        store_plane(obj, *polygons_to_mesh(mine), *plane_of(obj))
        refresh_uvs(obj)
        obj[CLEAN] = True
    return len(objects)


def mesh_part_polygons(name: str, points: np.ndarray, tris: np.ndarray, normal: np.ndarray,
                       offset: float, tolerance: float) -> list[PlanePolygon]:
    """``mesh_polygons`` of one plane's triangles; PlaneCleanupError naming ``name`` when it
    fails or leaves nothing."""
    try:
        polys = mesh_polygons(points, tris, normal, offset, tolerance)
    except ValueError as exc:
        raise PlaneCleanupError(f"'{name}': {exc}") from None
    if not polys:
        raise PlaneCleanupError(f"'{name}': no polygon left at a tolerance of {tolerance:g} m "
                                "(the plane is smaller than that)")
    return polys


def world_polygons(obj: bpy.types.Object, tolerance: float = 0.02) -> list[PlanePolygon]:
    """``obj``'s clean polygons in world coordinates."""
    normal, offset = world_plane(obj)
    return plane_polygons(obj, world_vertices(obj), normal, offset, tolerance)


def _to_capture(obj: bpy.types.Object, polygon: PlanePolygon) -> PlanePolygon:
    """A world-frame polygon of ``obj`` carried into its capture frame, on its stored plane."""
    inv = np.array(frame_matrix(obj).inverted(), np.float64)
    normal, offset = plane_of(obj)
    return PlanePolygon(normal, offset, transform_points(inv, polygon.outer),
                        [transform_points(inv, h) for h in polygon.holes])


def close_plane_gaps(objects: list[bpy.types.Object], max_gap: float = 0.15,
                     min_angle_deg: float = 30.0, tolerance: float = 0.02) -> int:
    """Extend ``objects``' clean polygons to the lines where neighbouring planes meet
    (``core.polygons.gaps.close_gaps``) and give each plane those polygons as its faces."""
    owner, polys = [], []
    for k, obj in enumerate(objects):
        parts = world_polygons(obj, tolerance)
        owner += [k] * len(parts)
        polys += parts
    closed = close_gaps(polys, max_gap=max_gap, min_angle_deg=min_angle_deg)
    if len(closed) != len(polys):
        raise PlaneCleanupError("closing gaps changed the number of polygons; cannot tell which "
                                "plane each belongs to")
    owner = np.asarray(owner)
    for k, obj in enumerate(objects):
        mine = [_to_capture(obj, closed[i]) for i in np.flatnonzero(owner == k)]
        store_plane(obj, *polygons_to_mesh(mine), *plane_of(obj))
        refresh_uvs(obj)
        obj[CLEAN] = True
    return len(objects)
