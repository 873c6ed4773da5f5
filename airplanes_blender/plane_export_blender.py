"""Planes as a JSON document for AR and robotics (``core.plane_export``), from plane objects.

Coordinates: the document's polygons and plane equations are in **world coordinates of the
Blender scene** (metres, Z up, ``frame: "world"``, ``up: [0, 0, 1]``), so they include whatever
the frame empty and the objects' transforms do. Each plane's record also keeps its equation in
the capture frame (``capture_normal``, ``capture_offset``: the worker's planes.json frame, see
``plane_objects``) and ``capture_to_world`` (4x4, row-major), to relate the planes to the
capture's own camera poses. core.plane_export's reader keeps these extra keys.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from ..core.plane_export import planes_document, write_planes_document
from .plane_cleanup import world_polygons
from .plane_objects import frame_matrix, plane_of

WORLD_UP = [0.0, 0.0, 1.0]


def plane_record(obj: bpy.types.Object) -> dict:
    """The per-plane record beside its polygons: id, name, kind, colour."""
    color = obj.active_material.diffuse_color[:3] if obj.active_material else obj.color[:3]
    return {"id": int(obj["plane_id"]), "name": obj.name, "kind": str(obj.get("kind", "")),
            "color": [min(1.0, max(0.0, float(c))) for c in color]}


def capture_keys(obj: bpy.types.Object) -> dict:
    """The plane in its capture frame, and that frame's place in the world."""
    normal, offset = plane_of(obj)
    return {"capture_normal": normal.tolist(), "capture_offset": float(offset),
            "capture_to_world": np.array(frame_matrix(obj), np.float64).tolist()}


def planes_json(objects: list[bpy.types.Object], tolerance: float = 0.02) -> dict:
    """The document for ``objects`` (one step per plane)."""
    polygons = [world_polygons(obj, tolerance) for obj in objects]
    doc = planes_document(polygons, [plane_record(o) for o in objects], up=WORLD_UP,
                          frame="world")
    for plane, obj in zip(doc["planes"], objects):
        plane.update(capture_keys(obj))
    return doc


def export_planes(objects: list[bpy.types.Object], path: str | os.PathLike,
                  tolerance: float = 0.02) -> dict:
    """Write ``objects``' planes to ``path`` (atomically); returns the document."""
    doc = planes_json(objects, tolerance)
    write_planes_document(path, doc)
    return doc
