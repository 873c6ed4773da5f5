"""The headless pieces on an imported result: a Cycles render and an atomic .blend save."""

from __future__ import annotations

import struct

import bpy
from mathutils import Vector


def _png_size(path) -> tuple[int, int]:
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_render_and_save(ext, room_result, tmp_path):
    render, batch = ext("airplanes_blender.render"), ext("airplanes_blender.batch")
    bpy.ops.airplanes.import_result(directory=str(room_result))
    objects = list(bpy.data.collections["test-room"].objects)

    png = render.render_png(bpy.context.scene, objects, tmp_path / "planes.png", samples=2,
                            resolution=(64, 48))
    assert _png_size(png) == (64, 48)
    assert bpy.context.scene.camera is not None
    assert not any(o.hide_render for o in objects)  # the cut-away was for the render only

    blend = batch.save_blend_atomic(tmp_path / "sub" / "planes.blend")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["planes.png", "result", "sub"]
    assert [p.name for p in blend.parent.iterdir()] == ["planes.blend"]  # no partial file left
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    names = {o.name for o in bpy.data.collections["test-room"].objects}
    assert names == {"Floor", "Wall", "Plane.002"}
    assert bpy.data.objects["Floor"]["plane_id"] == 0


def test_camera_sees_the_room_from_above_its_floor(ext, room_result):
    render = ext("airplanes_blender.render")
    bpy.ops.airplanes.import_result(directory=str(room_result))
    objects = list(bpy.data.collections["test-room"].objects)
    camera = render.frame_planes(bpy.context.scene, objects, resolution=(64, 48))
    assert camera.matrix_world.translation.z > 1.0  # up is the floor's normal (+Z here)
    # The floor is never cut away; the wall x=0 and the plane y=2 are cut only if they stand
    # between the camera and the middle of the scene.
    hidden = {o.name for o in render.occluders(objects, camera)}
    assert "Floor" not in hidden
    assert all(o["normal"][2] <= 0.7 for o in objects if o.name in hidden)  # none faces up
    # The camera looks from the side the walls face (the room's open side).
    side = render.viewing_side(objects, Vector((0.0, 0.0, 1.0)))
    for o in objects:
        n, _ = render.world_plane(o)
        if abs(n.z) < 0.1:
            assert n.dot(side) > 0
