"""The headless pieces: a Cycles render, an atomic .blend save, result folders and batches."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import bpy
import pytest
from mathutils import Vector

REPO = Path(__file__).resolve().parents[2]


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


def test_run_result_imports_a_result_folder(ext, room_result, tmp_path):
    batch = ext("airplanes_blender.batch")
    done = batch.run_result(room_result, tmp_path / "room.blend")
    assert done.planes == 3 and done.blend.is_file() and done.png is None
    assert {o.name for o in bpy.data.collections[done.collection].objects} == {
        "Floor", "Wall", "Plane.002"}
    with pytest.raises(RuntimeError, match="nowhere"):
        batch.run_result(tmp_path / "nowhere", None)


@pytest.mark.slow
def test_batch_blend_and_headless_collections(worker_python, box_room_capture, tmp_path):
    """``python -m core batch --blend`` writes one .blend per capture through tools/headless.py;
    headless on the batch folder with --collections writes one .blend with both."""
    second = tmp_path / "captures" / "other-room"
    shutil.copytree(box_room_capture, second)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"),
               AIRPLANES_PYTHON=worker_python)
    out = tmp_path / "batch"
    run = subprocess.run([worker_python, "-m", "core", "batch", str(box_room_capture),
                          str(second), "--out", str(out), "--method", "geometry", "--blend"],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    rows = json.loads((out / "batch.json").read_text())["captures"]
    names = [r["name"] for r in rows]
    assert [r["status"] for r in rows] == ["done", "done"]
    assert sorted(p.name for p in out.glob("*.blend")) == sorted(f"{n}.blend" for n in names)

    one = tmp_path / "all.blend"
    run = subprocess.run([sys.executable, str(REPO / "tools" / "headless.py"), str(out),
                          "--blend", str(one), "--collections"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    bpy.ops.wm.open_mainfile(filepath=str(one))
    results = [c for c in bpy.data.collections if "airplanes_result" in c]
    assert len(results) == 2
    assert all(any(o.type == "MESH" for o in c.all_objects) for c in results)
