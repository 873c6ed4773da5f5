"""Plane objects in the scene: which objects are planes, and their geometry as numpy arrays.

Frames. An imported plane object is a child of its result's frame empty (the capture's Z-up
alignment); its mesh is centred on the plane's centroid, the object's location. Three frames:

- *local*: the mesh's own coordinates;
- *capture*: the frame empty's space (``frame.matrix_world`` takes it to world), i.e. the
  coordinates of the worker's planes.json. The custom properties ``normal`` and ``offset``
  (``n . x + offset = 0``) are in this frame. An object without a parent has capture = world;
- *world*: Blender's scene coordinates (Z up).

Edits write geometry back in the canonical form the importer makes: the object sits at its
centroid relative to the frame, without rotation or scale, so moving or rotating a plane by hand
and then refitting it "applies" that transform.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

PLANE_ID = "plane_id"
# True on planes whose faces are clean polygons (simplified, gaps closed): their outline is then
# read from the faces exactly instead of traced again from triangles.
CLEAN = "clean_outline"


def is_plane(obj: bpy.types.Object | None) -> bool:
    """An object the importer made for one plane (it carries the plane's custom properties)."""
    return (obj is not None and obj.type == "MESH" and PLANE_ID in obj and "normal" in obj
            and "offset" in obj)


def selected_planes(context: bpy.types.Context) -> list[bpy.types.Object]:
    """The selected plane objects, the active one first when it is selected."""
    planes = [o for o in context.selected_objects if is_plane(o)]
    active = context.active_object
    if active in planes:
        planes.remove(active)
        planes.insert(0, active)
    return planes


def frame_matrix(obj: bpy.types.Object) -> Matrix:
    """Capture frame -> world: the parent frame empty's world matrix (identity without one)."""
    return obj.parent.matrix_world.copy() if obj.parent is not None else Matrix.Identity(4)


def capture_from_local(obj: bpy.types.Object) -> np.ndarray:
    """4x4 taking the object's mesh coordinates to the capture frame."""
    return np.array(frame_matrix(obj).inverted() @ obj.matrix_world, dtype=np.float64)


def transform_points(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` (N,3) through the 4x4 affine ``m``."""
    return points @ m[:3, :3].T + m[:3, 3]


def face_starts(sizes: np.ndarray) -> np.ndarray:
    """Index of each face's first corner, for faces of ``sizes`` corners stored one after
    another (as ``polygons`` returns them)."""
    return (np.cumsum(sizes) - sizes).astype(np.int64)


def local_vertices(mesh: bpy.types.Mesh) -> np.ndarray:
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3).astype(np.float64)


def capture_vertices(obj: bpy.types.Object) -> np.ndarray:
    """(V, 3) float64: the plane's vertices in the capture frame."""
    return transform_points(capture_from_local(obj), local_vertices(obj.data))


def world_vertices(obj: bpy.types.Object) -> np.ndarray:
    """(V, 3) float64: the plane's vertices in world coordinates."""
    return transform_points(np.array(obj.matrix_world, np.float64), local_vertices(obj.data))


def triangles(mesh: bpy.types.Mesh) -> np.ndarray:
    """(T, 3) int32: the mesh's faces (triangles or n-gons) as triangles."""
    mesh.calc_loop_triangles()
    tris = np.empty(3 * len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return tris.reshape(-1, 3)


def polygons(mesh: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """``(sizes (F,), vertex indices (sum sizes,))``: the faces as they are, n-gons included."""
    sizes = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    loops = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    return sizes, loops


def triangle_area(points: np.ndarray, tris: np.ndarray) -> float:
    """Total area of triangles ``tris`` over ``points`` (units of ``points`` squared)."""
    if len(tris) == 0:
        return 0.0
    a, b, c = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def set_geometry(mesh: bpy.types.Mesh, vertices: np.ndarray, sizes: np.ndarray,
                 loops: np.ndarray) -> None:
    """Replace ``mesh``'s geometry (vertices (V,3), faces as ``polygons`` returns them); the
    material slots and each face's material index 0 remain."""
    mesh.clear_geometry()
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(vertices, np.float32).ravel())
    mesh.loops.add(len(loops))
    mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(loops, np.int32).ravel())
    mesh.polygons.add(len(sizes))
    mesh.polygons.foreach_set("loop_start", face_starts(sizes).astype(np.int32))
    mesh.update(calc_edges=True)
    mesh.validate(verbose=False)


def store_plane(obj: bpy.types.Object, points: np.ndarray, sizes: np.ndarray, loops: np.ndarray,
                normal: np.ndarray, offset: float) -> None:
    """Write a plane in canonical form: ``points`` (capture frame) centred on their centroid,
    the object at that centroid in its frame, custom properties recomputed."""
    centroid = points.mean(axis=0) if len(points) else np.zeros(3)
    set_geometry(obj.data, points - centroid, sizes, loops)
    obj.matrix_world = frame_matrix(obj) @ Matrix.Translation(centroid.tolist())
    write_properties(obj, points, normal, offset)


def write_properties(obj: bpy.types.Object, points: np.ndarray, normal: np.ndarray,
                     offset: float) -> None:
    """normal, offset (capture frame), area (m^2, from the faces) and vertex count."""
    obj["normal"] = [float(x) for x in normal]
    obj["offset"] = float(offset)
    obj["area"] = triangle_area(points, triangles(obj.data))
    obj["vertex_count"] = len(points)


def project_onto_plane(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """``points`` moved along ``normal`` onto ``n . x + offset = 0``."""
    normal = np.asarray(normal, np.float64)
    return points - np.outer(points @ normal + offset, normal)


def plane_of(obj: bpy.types.Object) -> tuple[np.ndarray, float]:
    """The plane's stored ``(normal, offset)`` in the capture frame."""
    return np.asarray(obj["normal"], np.float64), float(obj["offset"])


def carry_plane(normal: np.ndarray, offset: float, m: np.ndarray) -> tuple[np.ndarray, float]:
    """The plane ``n . x + offset = 0`` carried through the 4x4 affine ``m``."""
    # A plane transforms with the inverse transpose: [n', d'] = inv(m)^T [n, d].
    h = np.linalg.inv(m).T @ np.append(np.asarray(normal, np.float64), offset)
    scale = np.linalg.norm(h[:3])
    return h[:3] / scale, float(h[3] / scale)


def world_plane(obj: bpy.types.Object) -> tuple[np.ndarray, float]:
    """The stored plane equation carried to world coordinates (``n_w . x_w + d_w = 0``)."""
    return carry_plane(*plane_of(obj), np.array(frame_matrix(obj), np.float64))


def is_plane_mesh(obj: bpy.types.Object | None) -> bool:
    """An object imported as one mesh for all planes (a material slot per plane, the material
    holding the plane's properties in the mesh's own coordinates)."""
    return obj is not None and obj.type == "MESH" and "airplanes_planes" in obj


def triangle_slots(mesh: bpy.types.Mesh) -> np.ndarray:
    """(T,) material slot of each of ``triangles(mesh)``."""
    slots = np.empty(len(mesh.loop_triangles), np.int32)
    mesh.loop_triangles.foreach_get("material_index", slots)
    return slots


def remove_plane_object(obj: bpy.types.Object) -> None:
    """Delete a plane object with its mesh and materials once nothing else uses them; an object
    that is already gone (the user deleted it) is skipped."""
    try:
        mesh = obj.data
        materials = list(mesh.materials) if mesh is not None else []
        bpy.data.objects.remove(obj)
    except (ReferenceError, RuntimeError):
        return
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    for material in materials:
        if material is not None and material.users == 0:
            bpy.data.materials.remove(material)
