"""Editing plane objects: merge, split, refit, snap vertices, select, delete, recolour.

Every function works on plane objects (``plane_objects.is_plane``) and keeps them in the
importer's canonical form; plane equations are fitted and stored in the capture frame (see
``plane_objects``). The operators in ``operators/edit_planes.py`` call these; Blender's undo
covers them because they only change datablocks.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..core.planes.colors import plane_colors
from ..core.polygons.outline import fit_plane
from .compat import set_base_color
from .plane_objects import (
    CLEAN,
    capture_from_local,
    capture_vertices,
    face_starts,
    is_plane,
    plane_of,
    polygons,
    project_onto_plane,
    remove_plane_object,
    store_plane,
    transform_points,
    world_plane,
)
from .plane_texture import keep_merged_textures, material_indices, refresh_uvs


class PlaneEditError(ValueError):
    """The edit cannot be made on these planes; the message says why."""


def _fit(points: np.ndarray, hint: np.ndarray, what: str) -> tuple[np.ndarray, float]:
    try:
        normal, offset = fit_plane(points, normal_hint=hint)
    except ValueError as exc:
        raise PlaneEditError(f"{what}: {exc}") from None
    return np.asarray(normal, np.float64), float(offset)


def merge_planes(objects: list[bpy.types.Object]) -> bpy.types.Object:
    """Merge ``objects`` into the first: one plane least-squares fitted to all their vertices,
    every vertex projected onto it; the others are removed. Returns the merged object."""
    if len(objects) < 2:
        raise PlaneEditError("merging needs at least two planes")
    target = objects[0]
    if any(o.parent != target.parent for o in objects):
        raise PlaneEditError("the planes belong to different frames (results); merge planes of "
                             "one result")
    points, sizes, loops, base = [], [], [], 0
    for obj in objects:  # one step per plane
        pts = capture_vertices(obj)
        s, corners = polygons(obj.data)
        points.append(pts)
        sizes.append(s)
        loops.append(corners + base)
        base += len(pts)
    points = np.concatenate(points)
    normal, offset = _fit(points, plane_of(target)[0], f"merging into '{target.name}'")
    store_plane(target, project_onto_plane(points, normal, offset), np.concatenate(sizes),
                np.concatenate(loops), normal, offset)
    keep_merged_textures(target, objects, [len(s) for s in sizes])
    target[CLEAN] = False  # clean parts side by side: trace the union's outline again
    for obj in objects[1:]:
        remove_plane_object(obj)
    return target


def refit_planes(objects: list[bpy.types.Object], project: bool = True) -> None:
    """Fit each plane again to its object's vertices (after edits by hand); with ``project``
    the vertices are moved onto the new plane so the mesh is exactly planar again. All are
    fitted before any is changed: one that fails leaves every plane as it was."""
    points = [capture_vertices(o) for o in objects]
    fits = [_fit(p, plane_of(o)[0], f"refitting '{o.name}'") for o, p in zip(objects, points)]
    for obj, pts, (normal, offset) in zip(objects, points, fits):
        if project:
            pts = project_onto_plane(pts, normal, offset)
        index = material_indices(obj)
        store_plane(obj, pts, *polygons(obj.data), normal, offset)
        refresh_uvs(obj, index)


def snap_vertices(obj: bpy.types.Object, selected: np.ndarray) -> int:
    """Move the vertices where ``selected`` (V,) bool is true onto the object's stored plane
    (Object Mode data); returns how many moved."""
    mesh = obj.data
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    local = co.reshape(-1, 3).astype(np.float64)
    m = capture_from_local(obj)
    snapped = project_onto_plane(transform_points(m, local[selected]), *plane_of(obj))
    local[selected] = transform_points(np.linalg.inv(m), snapped)
    mesh.vertices.foreach_set("co", local.astype(np.float32).ravel())
    mesh.update()
    return int(selected.sum())


def snap_selected_in_edit_mode(objects: list[bpy.types.Object]) -> int:
    """Snap the selected vertices of ``objects`` (in Edit Mode) onto their planes. Edit Mode
    keeps its own copy of the mesh, so this leaves it, snaps the mesh arrays, and comes back."""
    bpy.ops.object.mode_set(mode="OBJECT")
    moved = 0
    for obj in objects:
        selected = np.zeros(len(obj.data.vertices), bool)
        obj.data.vertices.foreach_get("select", selected)
        moved += snap_vertices(obj, selected)
    bpy.ops.object.mode_set(mode="EDIT")
    return moved


def _vertex_components(n_vertices: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(V,) root vertex per vertex over edges ``a[i] - b[i]``: hook each root onto the smallest
    root it touches, then compress; a few vectorised rounds (Blender's Python has no scipy)."""
    labels = np.arange(n_vertices)
    while True:
        ra, rb = labels[a], labels[b]
        if np.array_equal(ra, rb):
            return labels
        lo = np.minimum(ra, rb)
        np.minimum.at(labels, ra, lo)
        np.minimum.at(labels, rb, lo)
        while True:
            nxt = labels[labels]
            if np.array_equal(nxt, labels):
                break
            labels = nxt


def connected_parts(n_vertices: int, sizes: np.ndarray, loops: np.ndarray) -> np.ndarray:
    """(F,) part index per face (faces as ``plane_objects.polygons`` gives them): faces that
    share a vertex are in one part; part 0 has the most faces."""
    if len(sizes) == 0:
        return np.zeros(0, np.int64)
    starts = face_starts(sizes)
    first = np.repeat(loops[starts], sizes)  # every corner joined to its face's first corner
    roots = _vertex_components(n_vertices, first, loops)
    _, part = np.unique(roots[loops[starts]], return_inverse=True)
    by_size = np.argsort(-np.bincount(part.reshape(-1)), kind="stable")
    rank = np.empty_like(by_size)
    rank[by_size] = np.arange(len(by_size))
    return rank[part.reshape(-1)]


def split_plane(obj: bpy.types.Object) -> list[bpy.types.Object]:
    """Split ``obj`` into its connected parts (faces sharing a vertex); the largest stays in
    ``obj``, each other becomes a new plane object with its own id and colour. The plane
    equation is kept; area and vertex count are recomputed. Returns all parts' objects."""
    points = capture_vertices(obj)
    sizes, loops = polygons(obj.data)
    part = connected_parts(len(points), sizes, loops)
    n_parts = int(part.max()) + 1 if len(part) else 0
    if n_parts < 2:
        return [obj]
    normal, offset = plane_of(obj)
    loop_part = np.repeat(part, sizes)
    next_id = _next_plane_id()
    out = []
    for k in range(n_parts):  # one step per part
        target = obj if k == 0 else _copy_plane(obj, next_id + k - 1)
        keep_loops = loops[loop_part == k]
        used, local = np.unique(keep_loops, return_inverse=True)
        store_plane(target, points[used], sizes[part == k], local.reshape(-1), normal, offset)
        out.append(target)
    return out


def _next_plane_id() -> int:
    ids = [int(o["plane_id"]) for o in bpy.data.objects if is_plane(o)]
    return max(ids, default=-1) + 1


def _copy_plane(obj: bpy.types.Object, plane_id: int) -> bpy.types.Object:
    """A new plane object beside ``obj`` (same frame, collections, properties) with its own
    mesh, material and colour."""
    new = obj.copy()
    new.data = obj.data.copy()
    for collection in obj.users_collection:
        collection.objects.link(new)
    new["plane_id"] = plane_id
    material = obj.active_material.copy() if obj.active_material else bpy.data.materials.new(
        obj.name)
    new.data.materials.clear()
    new.data.materials.append(material)
    set_color(new, tuple(plane_colors(plane_id + 1)[plane_id]))
    return new


def set_color(obj: bpy.types.Object, rgb: tuple[float, float, float]) -> None:
    """The plane's colour in Solid view (object colour) and renders (its own material)."""
    rgba = (*[float(c) for c in rgb[:3]], 1.0)
    material = obj.active_material
    if material is None:
        material = bpy.data.materials.new(obj.name)
        obj.data.materials.append(material)
    elif material.users > 1:  # never recolour planes that merely share this material
        material = material.copy()
        obj.active_material = material
    set_base_color(material, rgba)
    obj.color = rgba


def recolor(objects: list[bpy.types.Object], single: tuple[float, float, float] | None = None,
            shift: int = 0) -> None:
    """One colour for all of ``objects``, or (``single`` None) distinct golden-ratio colours,
    the ``shift``-th set (so repeating with another shift gives new ones)."""
    colors = plane_colors(len(objects) * (shift + 1))[len(objects) * shift:]
    for obj, rgb in zip(objects, colors):
        set_color(obj, single if single is not None else tuple(rgb))


def _world_planes(objects: list[bpy.types.Object]) -> tuple[np.ndarray, np.ndarray]:
    """World normals (P,3) and centroids (P,3) of ``objects``."""
    normals = np.array([world_plane(o)[0] for o in objects]).reshape(-1, 3)
    centroids = np.array([o.matrix_world.translation[:] for o in objects]).reshape(-1, 3)
    return normals, centroids


def coplanar_mask(references: list[bpy.types.Object], candidates: list[bpy.types.Object],
                  max_angle_deg: float, max_distance: float) -> np.ndarray:
    """(C,) bool: candidates whose plane is within ``max_angle_deg`` of a reference plane's
    (either facing) and whose centroid lies within ``max_distance`` of it (world frame)."""
    n_ref, c_ref = _world_planes(references)
    n_cand, c_cand = _world_planes(candidates)
    cos = np.abs(n_cand @ n_ref.T)  # (C, R)
    d_ref = -np.sum(n_ref * c_ref, axis=1)
    distance = np.abs(c_cand @ n_ref.T + d_ref)  # candidate centroid to each reference plane
    ok = (cos >= np.cos(np.deg2rad(max_angle_deg))) & (distance <= max_distance)
    return ok.any(axis=1)


def similar_mask(references: list[bpy.types.Object], candidates: list[bpy.types.Object],
                 area_tolerance: float) -> np.ndarray:
    """(C,) bool: candidates of a reference's kind whose area is within ``area_tolerance``
    (a fraction) of that reference's."""
    kinds_ref = np.array([str(o.get("kind", "")) for o in references])
    kinds_cand = np.array([str(o.get("kind", "")) for o in candidates])
    a_ref = np.array([float(o.get("area", 0.0)) for o in references])
    a_cand = np.array([float(o.get("area", 0.0)) for o in candidates])
    same_kind = kinds_cand[:, None] == kinds_ref[None, :]
    close = np.abs(a_cand[:, None] - a_ref[None, :]) <= area_tolerance * a_ref[None, :]
    return (same_kind & close).any(axis=1)


def planes_in(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    """Every plane object in ``scene``."""
    return [o for o in scene.objects if is_plane(o)]


def delete_small(objects: list[bpy.types.Object], min_area: float) -> int:
    """Remove the planes of ``objects`` whose area is under ``min_area``; returns how many."""
    small = [o for o in objects if float(o.get("area", 0.0)) < min_area]
    for obj in small:
        remove_plane_object(obj)
    return len(small)

