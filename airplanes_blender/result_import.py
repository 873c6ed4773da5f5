"""Building a result in the scene: a new collection named after the capture holding one mesh
object per plane, each with its own material and the plane's parameters as custom properties
(or, as an option, one mesh object with a material slot per plane, the materials holding them).

All or nothing: if any step fails, every datablock created so far is removed again, so the
scene is as it was.
"""

from __future__ import annotations

import colorsys
import os
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..core.planes.kinds import kind_name
from .compat import set_base_color
from .plane_texture import TextureError, has_textures, read_charts, texture_planes
from .result_data import PlaneRecord, ResultData, ResultError, read_result

__all__ = ["ImportedPlanes", "ResultError", "build_planes", "import_result", "plane_name"]


@dataclass
class ImportedPlanes:
    collection: bpy.types.Collection
    objects: list[bpy.types.Object]


def plane_name(plane: PlaneRecord) -> str:
    """"Floor", "Wall", "Table top" from the plane's kind, else "Plane.007" from its id.

    Blender numbers repeats itself (Wall, Wall.001...)."""
    return kind_name(plane.kind, plane.id)


def _fallback_color(plane_id: int) -> tuple[float, float, float]:
    # Golden-ratio hue steps, as the worker colours planes, for results without colours.
    hue = (0.11 + plane_id * 0.618033988749895) % 1.0
    return colorsys.hsv_to_rgb(hue, 0.65, 0.9)


def fill_mesh(mesh: bpy.types.Mesh, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Set the geometry with foreach_set: whole arrays at once, no loop over vertices."""
    mesh.vertices.add(len(vertices))
    mesh.vertices.foreach_set("co", np.ascontiguousarray(vertices, np.float32).ravel())
    mesh.loops.add(3 * len(faces))
    mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, np.int32).ravel())
    mesh.polygons.add(len(faces))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(faces), 3, dtype=np.int32))
    mesh.update(calc_edges=True)
    mesh.validate(verbose=False)


EMBEDDING_ATTRIBUTE = "AirPlanes embedding"


def add_embedding_colors(mesh: bpy.types.Mesh, rgb: np.ndarray) -> None:
    """The per-vertex plane embedding as a colour attribute (Solid view > Attribute shows it)."""
    attr = mesh.color_attributes.new(EMBEDDING_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    rgba = np.concatenate([rgb, np.ones((len(rgb), 1), np.float32)], axis=1)
    attr.data.foreach_set("color", np.ascontiguousarray(rgba, np.float32).ravel())


def _plane_material(plane: PlaneRecord, created: list) -> bpy.types.Material:
    material = bpy.data.materials.new(plane_name(plane))
    created.append((bpy.data.materials, material))
    set_base_color(material, plane_rgba(plane))
    return material


def plane_rgba(plane: PlaneRecord) -> tuple[float, float, float, float]:
    return (*(plane.color or _fallback_color(plane.id)), 1.0)


def set_plane_properties(block: bpy.types.ID, plane: PlaneRecord) -> None:
    """The plane's record as custom properties of ``block`` (its object, or with one mesh its
    material). normal and offset are in the capture frame (planes.json's, the frame empty's
    space): n . x + offset = 0."""
    block["plane_id"] = plane.id
    block["normal"] = list(plane.normal)
    block["offset"] = plane.offset
    block["area"] = plane.area
    block["vertex_count"] = plane.vertex_count
    block["kind"] = plane.kind


def new_plane_object(plane: PlaneRecord, created: list) -> bpy.types.Object:
    name = plane_name(plane)
    mesh = bpy.data.meshes.new(name)
    created.append((bpy.data.meshes, mesh))
    fill_mesh(mesh, plane.vertices, plane.faces)
    if plane.embedding_rgb is not None:
        add_embedding_colors(mesh, plane.embedding_rgb)
    mesh.materials.append(_plane_material(plane, created))

    obj = bpy.data.objects.new(name, mesh)
    created.append((bpy.data.objects, obj))
    obj.location = plane.centroid
    obj.color = plane_rgba(plane)  # the colour in Solid view's "Object" colour mode too
    set_plane_properties(obj, plane)
    return obj


PLANE_ID_ATTRIBUTE = "plane_id"


def _new_single_mesh_object(data: ResultData, created: list) -> bpy.types.Object:
    """All planes in one mesh in capture coordinates: a material slot per plane (holding the
    plane's custom properties), a per-face ``plane_id`` attribute."""
    planes = data.planes
    counts = np.array([len(p.vertices) for p in planes])
    base = np.concatenate([[0], np.cumsum(counts)[:-1]])
    vertices = np.concatenate([p.vertices + np.asarray(p.centroid, np.float32) for p in planes])
    faces = np.concatenate([p.faces + b for p, b in zip(planes, base)]).reshape(-1, 3)
    slot = np.repeat(np.arange(len(planes)), [len(p.faces) for p in planes]).astype(np.int32)
    name = f"{data.capture_name} planes"
    mesh = bpy.data.meshes.new(name)
    created.append((bpy.data.meshes, mesh))
    fill_mesh(mesh, vertices, faces)
    for plane in planes:
        material = _plane_material(plane, created)
        set_plane_properties(material, plane)
        mesh.materials.append(material)
    mesh.polygons.foreach_set("material_index", slot)
    ids = np.array([p.id for p in planes], np.int32)[slot]
    mesh.attributes.new(PLANE_ID_ATTRIBUTE, "INT", "FACE").data.foreach_set("value", ids)
    if all(p.embedding_rgb is not None for p in planes):
        add_embedding_colors(mesh, np.concatenate([p.embedding_rgb for p in planes]))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    created.append((bpy.data.objects, obj))
    obj["airplanes_planes"] = len(planes)
    return obj


def _imported_capture_frame(capture: str) -> bpy.types.Object | None:
    """The frame empty of this capture's imported cameras (File > Import > Posed Capture), so
    that planes and cameras share one world frame whatever up vector each estimated."""
    if not capture:
        return None
    target = os.path.realpath(capture)
    for collection in bpy.data.collections:
        root = collection.get("airplanes_capture")
        if root and os.path.realpath(str(root)) == target:
            for obj in collection.objects:
                if obj.type == "EMPTY" and obj.name.endswith(" frame"):
                    return obj
    return None


def capture_frame(data: ResultData, collection: bpy.types.Collection, created: list
                   ) -> bpy.types.Object | None:
    """An empty holding the capture's Z-up alignment; the planes are its children.

    Mesh data and custom properties stay in the capture's own coordinates (what planes.json
    says); the empty's transform stands the room upright in Blender, and moving it moves all."""
    cameras_frame = _imported_capture_frame(data.capture_path)
    if cameras_frame is not None:
        return cameras_frame
    if data.z_up_alignment is None:
        return None
    frame = bpy.data.objects.new(f"{data.capture_name} frame", None)
    created.append((bpy.data.objects, frame))
    frame.empty_display_type = "ARROWS"
    frame.matrix_basis = Matrix([list(row) for row in data.z_up_alignment])
    collection.objects.link(frame)
    return frame


def build_planes(data: ResultData, scene: bpy.types.Scene, one_mesh: bool = False,
                 charts: dict | None = None, pack: bool = False) -> ImportedPlanes:
    """Create the collection and objects for ``data`` in ``scene``: one object per plane, or
    with ``one_mesh`` a single object with a material slot per plane; with ``charts``
    (plane_texture.read_charts) photo-textured, the images packed with ``pack``. On failure
    create nothing."""
    created: list = []
    try:
        collection = bpy.data.collections.new(data.capture_name)
        created.append((bpy.data.collections, collection))
        collection["airplanes_result"] = str(data.directory)
        collection["airplanes_method"] = data.method
        scene.collection.children.link(collection)
        frame = capture_frame(data, collection, created)
        objects = ([_new_single_mesh_object(data, created)] if one_mesh
                   else [new_plane_object(p, created) for p in data.planes])  # not per vertex
        if charts:
            texture_planes(objects, data.planes, charts, one_mesh, pack, created)
        for obj in objects:
            collection.objects.link(obj)
            obj.parent = frame
        return ImportedPlanes(collection, objects)
    except BaseException:
        for blocks, block in reversed(created):  # objects before their meshes and materials
            blocks.remove(block)
        raise


def import_result(directory: str | os.PathLike, scene: bpy.types.Scene | None = None,
                  one_mesh: bool = False, texture: bool | None = None,
                  pack: bool = False) -> ImportedPlanes:
    """Read the result folder ``directory`` and build its planes in ``scene`` (one object per
    plane, or with ``one_mesh`` one mesh with a material slot per plane). ``texture``: photo
    textures (True: required, None: when the folder has them); ``pack``: images into the .blend.

    Raises :class:`ResultError` for a malformed folder or missing textures; the scene is then
    unchanged.
    """
    data = read_result(directory)
    if not data.planes:
        raise ResultError(f"{directory}: the result has no planes")
    charts = None
    if texture or (texture is None and has_textures(str(directory))):
        try:
            charts = read_charts(str(directory))
        except TextureError as exc:
            raise ResultError(str(exc)) from None
    return build_planes(data, scene or bpy.context.scene, one_mesh, charts, pack)
