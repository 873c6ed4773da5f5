"""A quick picture of imported planes: a camera that frames them, a sun, Cycles on the CPU.

The camera looks down on the planes from outside; planes that stand between it and the middle of
the scene (near walls, a ceiling) are left out of the render only, a cut-away view of a room. The
test for "between" uses the plane equation, so it does not depend on which way normals point.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix, Vector

from .compat import set_world_color

CAMERA_NAME = "AirPlanes Camera"
SUN_NAME = "AirPlanes Sun"


def _bounds(objects: list[bpy.types.Object]) -> tuple[Vector, float]:
    corners = np.array([list(o.matrix_world @ Vector(c)) for o in objects for c in o.bound_box])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return Vector(((lo + hi) / 2).tolist()), float(np.linalg.norm(hi - lo) / 2) or 1.0


def world_plane(obj: bpy.types.Object) -> tuple[Vector, float]:
    """``(n, d)`` of the object's plane in world coordinates (its custom properties are in the
    capture's frame; the parent frame only rotates it, so the offset is unchanged)."""
    parent = obj.parent.matrix_world.to_3x3() if obj.parent is not None else Matrix.Identity(3)
    return (parent @ Vector(obj["normal"])).normalized(), float(obj["offset"])


def up_direction(objects: list[bpy.types.Object], centre: Vector) -> Vector:
    """The floor's normal turned towards the scene when a plane is labelled floor, else +Z."""
    for obj in objects:
        if obj.get("kind") == "floor" and "normal" in obj:
            n, d = world_plane(obj)
            return n if n.dot(centre) + d >= 0 else -n
    return Vector((0.0, 0.0, 1.0))


def viewing_side(objects: list[bpy.types.Object], up: Vector) -> Vector:
    """Horizontal direction to look from: where the walls face (the room's open, seen side),
    from their area-weighted normals; any horizontal direction when there are no walls."""
    total = Vector((0.0, 0.0, 0.0))
    for obj in objects:
        if "normal" in obj:
            n, _ = world_plane(obj)
            horizontal = n - up * n.dot(up)
            if horizontal.length > 0.9:  # a wall
                total += horizontal * float(obj.get("area", 1.0))
    if total.length < 1e-6:
        return up.orthogonal().normalized()
    return total.normalized()


def _look_at(location: Vector, target: Vector, up: Vector) -> Matrix:
    back = (location - target).normalized()  # the camera looks along its -Z
    right = up.cross(back).normalized()
    true_up = back.cross(right)
    rot = Matrix((right, true_up, back)).transposed()
    return Matrix.Translation(location) @ rot.to_4x4()


def _new_object(name: str, data, scene: bpy.types.Scene) -> bpy.types.Object:
    old = bpy.data.objects.get(name)
    if old is not None:
        bpy.data.objects.remove(old)
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    return obj


def frame_planes(scene: bpy.types.Scene, objects: list[bpy.types.Object],
                 elevation_deg: float = 50.0, resolution: tuple[int, int] = (960, 720)
                 ) -> bpy.types.Object:
    """Add (or replace) a camera that frames ``objects`` and a sun; make the camera active."""
    centre, radius = _bounds(objects)
    up = up_direction(objects, centre)
    side = viewing_side(objects, up)
    elev = math.radians(elevation_deg)
    direction = (side * math.cos(elev) + up * math.sin(elev)).normalized()

    scene.render.resolution_x, scene.render.resolution_y = resolution
    cam_data = bpy.data.cameras.new(CAMERA_NAME)
    cam_data.lens = 30.0
    cam_data.clip_end = max(100.0, 20 * radius)
    aspect = min(resolution) / max(resolution)
    half_fov = math.atan(math.tan(cam_data.angle / 2) * aspect)  # the narrower side
    distance = radius / math.sin(half_fov) * 1.02
    camera = _new_object(CAMERA_NAME, cam_data, scene)
    camera.matrix_world = _look_at(centre + direction * distance, centre, up)
    scene.camera = camera

    sun_data = bpy.data.lights.new(SUN_NAME, type="SUN")
    sun_data.energy = 3.0
    sun = _new_object(SUN_NAME, sun_data, scene)
    # From high up and to one side of the camera; ``side`` is perpendicular to that direction.
    sun.matrix_world = _look_at(centre + (up * 2 + side.cross(up)).normalized() * radius,
                                centre, side)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("AirPlanes World")
    set_world_color(scene.world, (0.8, 0.8, 0.82), 0.6)
    return camera


def occluders(objects: list[bpy.types.Object], camera: bpy.types.Object) -> list[bpy.types.Object]:
    """Planes whose plane separates the camera from the scene's centre (they would hide it).

    Upward-facing planes (floors, table tops) are never hidden: the camera looks down on them."""
    centre, _ = _bounds(objects)
    up = up_direction(objects, centre)
    eye = camera.matrix_world.translation
    hidden = []
    for obj in objects:
        if "normal" not in obj:
            continue
        n, d = world_plane(obj)
        if n.dot(up) > 0.7:  # plane normals face free space: this one is seen from above
            continue
        if (n.dot(eye) + d) * (n.dot(centre) + d) < 0:
            hidden.append(obj)
    return hidden if len(hidden) < len(objects) else []


def render_png(scene: bpy.types.Scene, objects: list[bpy.types.Object], path: str | os.PathLike,
               samples: int = 16, resolution: tuple[int, int] = (960, 720)) -> Path:
    """Render ``objects`` with Cycles on the CPU to ``path`` (written under a temporary name and
    renamed, so a failed render leaves no half-written PNG)."""
    path = Path(path).resolve()
    camera = frame_planes(scene, objects, resolution=resolution)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False  # low sample counts: plain colours need no denoiser
    scene.cycles.max_bounces = 4
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.use_file_extension = False
    hidden = occluders(objects, camera)
    was = {o.name: o.hide_render for o in hidden}
    partial = path.with_name(f".{path.stem}.partial.png")
    try:
        for obj in hidden:
            obj.hide_render = True
        scene.render.filepath = str(partial)
        bpy.ops.render.render(write_still=True, scene=scene.name)
        if not partial.is_file():
            raise RuntimeError(f"the render did not write {partial}")
        os.replace(partial, path)
    finally:
        for obj in hidden:
            obj.hide_render = was[obj.name]
        partial.unlink(missing_ok=True)
    return path
