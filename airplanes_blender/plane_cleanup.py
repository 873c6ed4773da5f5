"""Clean plane geometry: clean polygons instead of jagged triangles, and no gaps where planes meet.

The polygons come from the engine (``core.plane_polygons.mesh_polygons``, ``core.plane_gaps``);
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

from ..core.plane_polygons import PlanePolygon, lift_to_plane, mesh_polygons
from .plane_objects import (capture_vertices, frame_matrix, plane_of, store_plane, triangles,
                            world_plane, world_vertices)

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


def simplify_plane(obj: bpy.types.Object, tolerance: float = 0.02) -> list[PlanePolygon]:
    """Replace ``obj``'s faces by its clean polygons (capture frame), on its stored plane."""
    normal, offset = plane_of(obj)
    polys = _mesh_polygons(obj.name, capture_vertices(obj), triangles(obj.data), normal, offset,
                           tolerance)
    store_plane(obj, *polygons_to_mesh(polys), normal, offset)
    return polys


def simplify_planes(objects: list[bpy.types.Object], tolerance: float = 0.02) -> int:
    for obj in objects:
        simplify_plane(obj, tolerance)
    return len(objects)


def _mesh_polygons(name: str, points: np.ndarray, tris: np.ndarray, normal: np.ndarray,
                   offset: float, tolerance: float) -> list[PlanePolygon]:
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
    return _mesh_polygons(obj.name, world_vertices(obj), triangles(obj.data), normal, offset,
                          tolerance)


def _to_capture(obj: bpy.types.Object, polygon: PlanePolygon) -> PlanePolygon:
    """A world-frame polygon of ``obj`` carried into its capture frame, on its stored plane."""
    inv = np.array(frame_matrix(obj).inverted(), np.float64)
    normal, offset = plane_of(obj)

    def carry(loop: np.ndarray) -> np.ndarray:
        return loop @ inv[:3, :3].T + inv[:3, 3]

    return PlanePolygon(normal, offset, carry(polygon.outer), [carry(h) for h in polygon.holes])


def close_plane_gaps(objects: list[bpy.types.Object], max_gap: float = 0.15,
                     min_angle_deg: float = 30.0, tolerance: float = 0.02) -> int:
    """Extend ``objects``' clean polygons to the lines where neighbouring planes meet
    (``core.plane_gaps.close_gaps``) and give each plane those polygons as its faces."""
    from ..core.plane_gaps import close_gaps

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
    return len(objects)
