"""The artist's flow end to end in real bpy with the real worker: Import Posed Capture (a folder
or a JSON capture file, dropped or from the menu), Reconstruct, Undo; cameras and planes of one
capture line up whatever Scale and Up the panel says."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

GL = np.diag([1.0, -1.0, -1.0, 1.0])


def _box_k(capture: Path) -> np.ndarray:
    """The box room's K, from its own file (tests/box_room.py needs OpenCV to import)."""
    return np.loadtxt(capture / "camera-intrinsics.txt")


@pytest.fixture(scope="module")
def ns_capture(box_room_capture, tmp_path_factory) -> Path:
    """The box room as a nerfstudio transforms.json with 16-bit depth (pixel-corner K, OpenGL
    camera axes), in a folder of its own."""
    root = tmp_path_factory.mktemp("ns") / "ns-box"
    root.mkdir()
    frames, k = [], _box_k(box_room_capture)
    for pose_file in sorted(box_room_capture.glob("frame-*.pose.txt")):
        name = pose_file.name.removesuffix(".pose.txt")
        for kind in ("color", "depth"):
            shutil.copy(box_room_capture / f"{name}.{kind}.png", root / f"{name}.{kind}.png")
        pose = np.loadtxt(pose_file)
        frames.append({"file_path": f"{name}.color.png", "depth_file_path": f"{name}.depth.png",
                       "transform_matrix": (pose @ GL).tolist()})
    (root / "transforms.json").write_text(json.dumps(
        {"fl_x": k[0, 0], "fl_y": k[1, 1], "cx": k[0, 2] + 0.5, "cy": k[1, 2] + 0.5,
         "w": 160, "h": 120, "frames": frames}))
    return root


def _reconstruct(tmp_path: Path, **settings) -> None:
    s = bpy.context.scene.airplanes
    s.method, s.output_dir, s.voxel_size = "geometry", str(tmp_path / "result"), 0.08
    for key, value in settings.items():
        setattr(s, key, value)
    assert bpy.ops.airplanes.reconstruct() == {"FINISHED"}


def _objects(kind: str) -> list:
    return [o for o in bpy.data.objects if o.type == kind]


def test_capture_file_import_then_reconstruct(ns_capture, tmp_path):
    """Importing transforms.json itself: Reconstruct then runs on that capture (it used to fail
    with "capture folder not found") and its planes join the cameras' frame."""
    file = ns_capture / "transforms.json"
    assert bpy.ops.airplanes.import_capture(filepath=str(file)) == {"FINISHED"}
    _reconstruct(tmp_path)
    assert bpy.context.scene.airplanes.status == "DONE"
    frames = {o.parent for o in _objects("CAMERA")}
    assert len(frames) == 1 and _objects("MESH")
    assert all(o.parent in frames for o in _objects("MESH"))


def test_reconstruct_is_one_undo_step(box_room_capture, tmp_path):
    """Called as the UI calls them (an undo push when an UNDO operator finishes): Undo after
    Reconstruct takes its planes away and keeps the cameras imported before."""
    bpy.ops.ed.undo_push(message="empty")
    result = bpy.ops.airplanes.import_capture("EXEC_DEFAULT", True, directory=str(box_room_capture))
    assert result == {"FINISHED"}
    cameras = len(_objects("CAMERA"))
    s = bpy.context.scene.airplanes
    s.method, s.output_dir, s.voxel_size = "geometry", str(tmp_path / "result"), 0.08
    assert bpy.ops.airplanes.reconstruct("EXEC_DEFAULT", True) == {"FINISHED"}
    assert _objects("MESH")
    assert bpy.ops.ed.undo() == {"FINISHED"}
    # One step back: the planes are gone, the cameras imported before are still there.
    assert not _objects("MESH") and len(_objects("CAMERA")) == cameras
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert _objects("MESH")


def test_import_reads_as_a_job_that_can_be_cancelled(ext, box_room_capture, worker_python,
                                                     counts):
    """What the modal import runs: the reading does not block, Cancel stops it, the scene is
    unchanged; let run, its data builds the cameras."""
    cameras = ext("airplanes_blender.cameras")
    reconstruction = ext("airplanes_blender.reconstruction")
    before = counts()
    t0 = time.monotonic()
    job = cameras.start_reading(box_room_capture, worker_python)
    assert time.monotonic() - t0 < 1.0 and job.running
    reconstruction.register_job(job)
    assert bpy.ops.airplanes.cancel.poll()
    assert bpy.ops.airplanes.cancel() == {"FINISHED"}
    assert job.result.status == "cancelled"
    with pytest.raises(cameras.CaptureImportError, match="cancelled"):
        cameras.capture_data(job, box_room_capture)
    reconstruction.forget_job(job)
    assert counts() == before and not bpy.ops.airplanes.cancel.poll()

    job = cameras.start_reading(box_room_capture, worker_python)
    polls = 0
    while job.result is None:
        job.poll(timeout=0.05)
        polls += 1
    assert polls > 1  # it ran while we polled
    data = cameras.capture_data(job, box_room_capture)
    imported = cameras.build_from_data(data, box_room_capture)
    assert len(imported.cameras) == len(data["frames"]) == 24


def _area(kind: str):
    """The window and an area of the window's own screen, turned into a ``kind`` editor."""
    window = bpy.context.window_manager.windows[0]
    area = window.screen.areas[0]
    area.type = kind
    return window, area


@pytest.mark.parametrize("kind", ["VIEW_3D", "OUTLINER"])
def test_drop_works_in_the_3d_view_and_the_outliner(ns_capture, kind, counts):
    """A capture file dropped on either editor goes to the import (through its options dialog:
    background mode has no UI, so the dialog confirms at once here)."""
    if not hasattr(bpy.types, "FileHandler"):
        pytest.skip("FileHandler needs Blender 4.1+")
    handler = bpy.types.FileHandler.bl_rna_get_subclass_py("AIRPLANES_FH_import_capture")
    assert {".json", ".r3d"} <= set(handler.bl_file_extensions.split(";"))
    window, other = _area("PROPERTIES")
    with bpy.context.temp_override(window=window, area=other):
        assert not handler.poll_drop(bpy.context)
    window, area = _area(kind)
    with bpy.context.temp_override(window=window, area=area):
        assert handler.poll_drop(bpy.context)
        # What a drop runs: the import operator invoked with the file.
        result = bpy.ops.airplanes.import_capture("INVOKE_DEFAULT",
                                                  filepath=str(ns_capture / "transforms.json"))
    assert result == {"FINISHED"}
    assert len(_objects("CAMERA")) == 24
    assert bpy.context.scene.airplanes.capture_path == str(ns_capture / "transforms.json")


def _pixels(scene, cam, points_world: np.ndarray) -> np.ndarray:
    w, h = scene.render.resolution_x, scene.render.resolution_y
    out = []
    for p in points_world:
        ndc = world_to_camera_view(scene, cam, Vector(p))
        out.append((ndc.x * w - 0.5, (1.0 - ndc.y) * h - 0.5))
    return np.asarray(out)


@pytest.mark.parametrize("order", ["cameras first", "scale changed after import"])
def test_cameras_see_their_planes_at_scale_2_and_forced_up(box_room_capture, tmp_path, order):
    """Plane vertices, in the capture's own units (planes.json is in Scale x capture units),
    seen by each Blender camera land on the pixels the capture's K and pose put them at."""
    settings = bpy.context.scene.airplanes
    settings.scale, settings.up = (2.0, "+x") if order == "cameras first" else (1.0, "auto")
    assert bpy.ops.airplanes.import_capture(directory=str(box_room_capture)) == {"FINISHED"}
    _reconstruct(tmp_path, scale=2.0, up="+x")
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    frame = bpy.data.objects[f"{box_room_capture.name} frame"]
    # Forced Up: the capture's +x stands up in Blender, for cameras and planes alike.
    up = frame.matrix_world.to_3x3() @ Vector((1.0, 0.0, 0.0))
    assert np.allclose(up, (0.0, 0.0, 1.0), atol=1e-6)
    planes = _objects("MESH")
    assert planes and all(o.parent == frame for o in planes)
    world = np.concatenate([[tuple(o.matrix_world @ v.co) for v in list(o.data.vertices)[::7]]
                            for o in planes])
    to_frame = np.asarray(frame.matrix_world.inverted())
    capture_pts = (world @ to_frame[:3, :3].T + to_frame[:3, 3]) / 2.0  # Scale 2
    checked = 0
    for cam in _objects("CAMERA")[::6]:
        pose = np.loadtxt(box_room_capture / f"{cam['frame_name']}.pose.txt")
        local = (capture_pts - pose[:3, 3]) @ pose[:3, :3]
        ahead = local[:, 2] > 0.2
        uvw = local[ahead] @ _box_k(box_room_capture).T
        expected = uvw[:, :2] / uvw[:, 2:]
        np.testing.assert_allclose(_pixels(scene, cam, world[ahead]), expected, atol=0.05)
        checked += int(ahead.sum())
    assert checked > 20
