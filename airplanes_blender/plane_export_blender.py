"""Planes as a JSON document for AR and robotics (``core.polygons.export``), from plane objects.

Coordinates: the document's polygons and plane equations are in **world coordinates of the
Blender scene** (metres, Z up, ``frame: "world"``, ``up: [0, 0, 1]``), so they include whatever
the frame empty and the objects' transforms do. Each plane's record also keeps its equation in
the capture frame (``capture_normal``, ``capture_offset``: the worker's planes.json frame, see
``plane_objects``) and ``capture_to_world`` (4x4, row-major), to relate the planes to the
capture's own camera poses. core.polygons.export's reader keeps these extra keys.

A result imported as one mesh exports one plane per material slot; its planes' equations are in
the mesh's coordinates, so there ``capture_to_world`` is the object's world matrix.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.polygons.export import planes_document, write_planes_document
from ..core.polygons.outline import PlanePolygon
from .plane_cleanup import mesh_part_polygons, world_polygons
from .plane_objects import (
    carry_plane,
    frame_matrix,
    is_plane_mesh,
    plane_of,
    triangle_slots,
    triangles,
    world_vertices,
)

WORLD_UP = [0.0, 0.0, 1.0]


def _record(block: bpy.types.ID, name: str, color) -> dict:
    """A plane's record beside its polygons: id, name, kind, colour (from an object or, for a
    one-mesh import, a material)."""
    return {"id": int(block["plane_id"]), "name": name, "kind": str(block.get("kind", "")),
            "color": [min(1.0, max(0.0, float(c))) for c in color[:3]]}


def _capture_keys(normal, offset, to_world) -> dict:
    return {"capture_normal": [float(x) for x in normal], "capture_offset": float(offset),
            "capture_to_world": np.array(to_world, np.float64).tolist()}


Entry = tuple[list[PlanePolygon], dict, dict]  # polygons, record, extra keys


def plane_entry(obj: bpy.types.Object, tolerance: float) -> Entry:
    """One plane object's polygons (world) and record."""
    color = obj.active_material.diffuse_color if obj.active_material else obj.color
    return (world_polygons(obj, tolerance), _record(obj, obj.name, color),
            _capture_keys(*plane_of(obj), frame_matrix(obj)))


def mesh_entries(obj: bpy.types.Object, tolerance: float) -> list[Entry]:
    """A one-mesh import's planes, one per material slot (one step per plane)."""
    world, tris = world_vertices(obj), triangles(obj.data)
    slots, to_world = triangle_slots(obj.data), np.array(obj.matrix_world, np.float64)
    entries = []
    for k, material in enumerate(obj.data.materials):
        if material is None or "plane_id" not in material:
            continue
        local = (np.asarray(material["normal"], np.float64), float(material["offset"]))
        normal, offset = carry_plane(*local, to_world)
        polys = mesh_part_polygons(f"{obj.name}: {material.name}", world, tris[slots == k],
                                   normal, offset, tolerance)
        entries.append((polys, _record(material, material.name, material.diffuse_color),
                        _capture_keys(*local, to_world)))
    return entries


def planes_json(objects: list[bpy.types.Object], tolerance: float = 0.02) -> dict:
    """The document for ``objects``: plane objects and one-mesh imports."""
    entries = [e for obj in objects
               for e in (mesh_entries(obj, tolerance) if is_plane_mesh(obj)
                         else [plane_entry(obj, tolerance)])]
    doc = planes_document([e[0] for e in entries], [e[1] for e in entries], up=WORLD_UP,
                          frame="world")
    for plane, entry in zip(doc["planes"], entries):
        plane.update(entry[2])
    return doc


def export_planes(objects: list[bpy.types.Object], path: str | os.PathLike,
                  tolerance: float = 0.02) -> dict:
    """Write ``objects``' planes to ``path`` (atomically); returns the document."""
    doc = planes_json(objects, tolerance)
    write_planes_document(path, doc)
    return doc
