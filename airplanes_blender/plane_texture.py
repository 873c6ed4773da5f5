"""Photo textures in Blender: a plane's UV layer from its chart, an Image Texture node on its
material's Principled BSDF, and packing the images into the .blend.

A chart (``textures.json``, docs/CONTRACTS.md) maps any point of its plane to UVs, so the UVs
are recomputed from the vertices whenever a tool rebuilds a plane's faces (Simplify, Close Gaps,
Refit): they stay aligned with the image. Merge gives the merged plane one image of its own,
resampled from the parts' images (core/texture/resample.py), packed into the .blend. The chart
is kept on the object (or, with One Mesh, on the plane's material) as the custom property
``airplanes_texture``.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.texture.files import plane_uv, read_textures

UV_LAYER = "AirPlanes UV"
CHART = "airplanes_texture"
NODE = "AirPlanes Photo Texture"
_CHART_KEYS = ("origin", "u_axis", "v_axis", "size", "texel", "image")


class TextureError(ValueError):
    """A result's textures are missing or malformed; the message names the file."""


def read_charts(directory: str) -> dict[int, dict]:
    """The charts of a result folder by plane id (TextureError naming the file at fault)."""
    try:
        doc = read_textures(directory)
    except ValueError as exc:
        raise TextureError(str(exc)) from None
    return {p["id"]: p for p in doc["planes"]}


def has_textures(directory: str) -> bool:
    import os

    return os.path.isfile(os.path.join(directory, "textures.json"))


def chart_property(chart: dict) -> dict:
    """What an object keeps of its chart (plain lists and numbers, for an ID property)."""
    return {k: chart[k] for k in _CHART_KEYS} | {"path": chart["path"]}


def set_uvs(mesh: bpy.types.Mesh, points: np.ndarray, chart: dict,
            faces_mask: np.ndarray | None = None) -> None:
    """Set the UV layer of ``mesh`` from ``points`` (its vertices in the capture frame) through
    ``chart``; with ``faces_mask`` (per polygon) only those faces' corners."""
    layer = mesh.uv_layers.get(UV_LAYER) or mesh.uv_layers.new(name=UV_LAYER)
    mesh.uv_layers.active = layer
    corners = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    uv = np.empty(2 * len(mesh.loops), np.float32)
    layer.data.foreach_get("uv", uv)
    uv = uv.reshape(-1, 2)
    mine = np.ones(len(mesh.loops), bool)
    if faces_mask is not None:
        starts = np.empty(len(mesh.polygons), np.int32)
        totals = np.empty(len(mesh.polygons), np.int32)
        mesh.polygons.foreach_get("loop_start", starts)
        mesh.polygons.foreach_get("loop_total", totals)
        mine = np.repeat(np.asarray(faces_mask, bool), totals)
    uv[mine] = plane_uv(_as_dict(chart), points[corners[mine]])
    layer.data.foreach_set("uv", uv.ravel())


def texture_material(material: bpy.types.Material, chart: dict, pack: bool = False) -> None:
    """An Image Texture node with the chart's image feeding Base Color and Alpha of the
    material's Principled BSDF (its flat colour stays as the viewport colour)."""
    path = chart["path"]
    try:
        image = bpy.data.images.load(path, check_existing=True)
    except RuntimeError as exc:
        raise TextureError(f"{path}: cannot load the plane's texture ({exc})") from None
    if pack and not image.packed_file:
        image.pack()
    tree = material.node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    node = tree.nodes.get(NODE) or tree.nodes.new("ShaderNodeTexImage")
    node.name = node.label = NODE
    node.image = image
    node.interpolation = "Linear"
    node.extension = "EXTEND"
    node.location = (bsdf.location.x - 320, bsdf.location.y)
    uvmap = tree.nodes.get(UV_LAYER) or tree.nodes.new("ShaderNodeUVMap")
    uvmap.name = UV_LAYER
    uvmap.uv_map = UV_LAYER
    uvmap.location = (node.location.x - 220, node.location.y)
    tree.links.new(uvmap.outputs["UV"], node.inputs["Vector"])
    tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    tree.links.new(node.outputs["Alpha"], bsdf.inputs["Alpha"])
    material[CHART] = chart_property(chart)


def texture_object(obj: bpy.types.Object, points: np.ndarray, chart: dict,
                   pack: bool = False) -> None:
    """UVs and textured material for one plane object (``points``: its vertices in the
    capture frame)."""
    set_uvs(obj.data, points, chart)
    texture_material(obj.data.materials[0], chart, pack)
    obj[CHART] = chart_property(chart)


def refresh_uvs(obj: bpy.types.Object, material_index: np.ndarray | None = None) -> None:
    """Recompute ``obj``'s UVs from the charts of its materials after its faces were rebuilt
    (no-op for an untextured plane); ``material_index`` (per face) restores the faces' material
    slots first (rebuilding resets them)."""
    mesh = obj.data
    slots = [(i, m[CHART]) for i, m in enumerate(mesh.materials)
             if m is not None and CHART in m]
    if not slots:
        return
    from .plane_objects import capture_vertices

    index = np.zeros(len(mesh.polygons), np.int32)
    if material_index is not None and len(material_index) == len(index):
        index = np.asarray(material_index, np.int32)
        mesh.polygons.foreach_set("material_index", index)
    else:
        mesh.polygons.foreach_get("material_index", index)
    points = capture_vertices(obj)
    for i, chart in slots:
        set_uvs(mesh, points, chart, index == i)


def material_indices(obj: bpy.types.Object) -> np.ndarray:
    index = np.zeros(len(obj.data.polygons), np.int32)
    obj.data.polygons.foreach_get("material_index", index)
    return index


def keep_merged_textures(target: bpy.types.Object, sources: list[bpy.types.Object],
                         face_counts: list[int]) -> None:
    """After Merge Planes (``sources[0]`` is ``target``, its faces the sources' in order): when
    every source is textured, the merged plane gets one image on a chart in its own plane basis,
    resampled from the sources' images (:func:`rebake_merged`); else the faces of each textured
    source keep its material and image, their UVs from its chart."""
    parts = [_texture_parts(o) for o in sources]
    if not any(parts):
        return
    if all(parts) and rebake_merged(target, [p for ps in parts for p in ps]):
        return
    mats = [o.data.materials[0] if len(o.data.materials) else None for o in sources]
    mesh = target.data
    slot_of = []
    for mat in mats:
        if mat is not None and mat.name not in mesh.materials:
            mesh.materials.append(mat)
        slot_of.append(0 if mat is None else list(mesh.materials).index(mat))
    refresh_uvs(target, np.repeat(slot_of, face_counts).astype(np.int32))


MERGED_MAX_TEXELS = 16_000_000  # a merged image's texels (float RGBA scratch: 256 MB)


def rebake_merged(target: bpy.types.Object, parts: list[tuple[dict, np.ndarray]]) -> bool:
    """Give the merged ``target`` one image in its own plane basis, resampled from ``parts``
    ((chart, pixels in UV-row order) of the merged planes' images) at their finest texel; the
    image is packed into the .blend (it has no file). False (nothing changed) when the target
    has no textured material to hold it."""
    from ..core.texture.resample import merged_chart, resample_parts
    from .plane_objects import capture_vertices, plane_of

    mesh = target.data
    material = mesh.materials[0] if len(mesh.materials) else None
    tree = material.node_tree if material is not None else None
    node = tree.nodes.get(NODE) if tree is not None else None
    if node is None:
        return False
    normal, offset = plane_of(target)
    points = capture_vertices(target)
    chart = merged_chart(normal, offset, points, min(c["texel"] for c, _ in parts))
    while chart["size"][0] * chart["size"][1] > MERGED_MAX_TEXELS:
        chart = merged_chart(normal, offset, points, chart["texel"] * 1.1)
    rgba = resample_parts(parts, chart)
    image = bpy.data.images.new(f"{target.name} photo texture", *chart["size"], alpha=True)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    node.image = image
    prop = {k: chart[k] for k in ("origin", "u_axis", "v_axis", "size", "texel")}
    prop |= {"image": image.name, "path": ""}  # packed: no file of its own
    material[CHART] = prop
    target[CHART] = prop
    while len(mesh.materials) > 1:
        mesh.materials.pop()
    mesh.polygons.foreach_set("material_index", np.zeros(len(mesh.polygons), np.int32))
    set_uvs(mesh, points, chart)
    return True


def _texture_parts(obj: bpy.types.Object) -> list[tuple[dict, np.ndarray]]:
    """(chart, pixels (h, w, 4) in UV-row order) of every textured material of ``obj`` whose
    image has pixels (an image whose file is gone has none)."""
    out = []
    for material in obj.data.materials:
        if material is None or CHART not in material or material.node_tree is None:
            continue
        node = material.node_tree.nodes.get(NODE)
        image = node.image if node is not None else None
        if image is None or 0 in tuple(image.size):
            continue
        w, h = image.size
        pixels = np.empty(w * h * image.channels, np.float32)
        image.pixels.foreach_get(pixels)
        pixels = pixels.reshape(h, w, image.channels)
        if image.channels != 4:
            pixels = np.concatenate([pixels[..., :3], np.ones((h, w, 1), np.float32)], axis=2)
        out.append((_as_dict(material[CHART]), pixels))
    return out


def pack_images(objects: list[bpy.types.Object]) -> int:
    """Pack the photo textures of ``objects`` into the .blend; returns how many were packed."""
    packed = 0
    for obj in objects:
        for slot in obj.material_slots:
            node = slot.material.node_tree.nodes.get(NODE) if slot.material else None
            if node is not None and node.image is not None and not node.image.packed_file:
                node.image.pack()
                packed += 1
    return packed


def _as_dict(chart) -> dict:
    """A chart from textures.json or from an ID property, as plain Python values."""
    get = chart.to_dict() if hasattr(chart, "to_dict") else chart
    return {"origin": list(get["origin"]), "u_axis": list(get["u_axis"]),
            "v_axis": list(get["v_axis"]), "size": list(get["size"]),
            "texel": float(get["texel"])}


def texture_planes(objects: list[bpy.types.Object], planes: list, charts: dict[int, dict],
                   one_mesh: bool, pack: bool, created: list) -> None:
    """Texture freshly imported planes (result_import.build_planes): ``planes`` are the
    result's PlaneRecords (vertices relative to their centroid); images loaded are appended to
    ``created`` so a failed import removes them again."""
    before = set(bpy.data.images)
    try:
        if one_mesh:
            mesh = objects[0].data
            points = np.concatenate([p.vertices + np.asarray(p.centroid, np.float64)
                                     for p in planes])  # float64: a far result's charts
            slot = np.empty(len(mesh.polygons), np.int32)
            mesh.polygons.foreach_get("material_index", slot)
            for i, plane in enumerate(planes):
                if plane.id in charts:
                    set_uvs(mesh, points, charts[plane.id], slot == i)
                    texture_material(mesh.materials[i], charts[plane.id], pack)
            return
        for obj, plane in zip(objects, planes):
            if plane.id in charts:
                points = plane.vertices + np.asarray(plane.centroid, np.float64)
                texture_object(obj, points, charts[plane.id], pack)
    finally:
        created.extend((bpy.data.images, im) for im in set(bpy.data.images) - before)
