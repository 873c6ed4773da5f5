"""``airplanes.import_capture``: Blender cameras made from K and pose see what the images show.

The capture is written by the test in the 7-Scenes frame layout (real PNG files, poses and K
as text), with fx != fy and an off-centre principal point; known 3-D points projected with
Blender's own camera model (``world_to_camera_view``) land on the pixels K and pose give.
"""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

W, H = 640, 400
K = np.array([[500.0, 0.0, 300.2], [0.0, 450.0, 190.7], [0.0, 0.0, 1.0]])
TARGET = np.array([2.0, 1.5, 0.8])
EYES = [(0.5, 0.4, 1.6), (3.4, 0.6, 1.4), (3.2, 2.6, 1.8), (0.8, 2.5, 1.2)]


def _png(path: Path, w: int, h: int) -> None:
    """A grey 8-bit RGB PNG, written without any image library."""
    raw = b"".join(b"\x00" + bytes([90, 120, 150]) * w for _ in range(h))

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (struct.pack(">I", len(body)) + kind + body
                + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2,
                                                                       0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def _look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world, OpenCV axes (x right, y down, z forward), world z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


def _poses() -> list[np.ndarray]:
    # Capture coordinates with y up (as ARKit's are), so that the Z-up alignment is not identity.
    y_up = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)
    return [y_up @ _look_at(eye, TARGET) for eye in EYES]


@pytest.fixture
def capture(tmp_path) -> Path:
    root = tmp_path / "kitchen-scan"
    root.mkdir()
    np.savetxt(root / "camera-intrinsics.txt", K)
    for i, pose in enumerate(_poses()):
        _png(root / f"frame-{i:06d}.color.png", W, H)
        np.savetxt(root / f"frame-{i:06d}.pose.txt", pose)
    return root


def _points(pose: np.ndarray) -> np.ndarray:
    """3-D points (capture coordinates) spread over the camera's view, at several depths."""
    u, v, d = np.meshgrid([10.0, 160.0, 320.0, 500.0, 630.0], [5.0, 100.0, 200.0, 390.0],
                          [0.7, 2.0, 5.0], indexing="ij")
    uvd = np.stack([u.ravel(), v.ravel(), d.ravel()], axis=1)
    cam = np.linalg.solve(K, np.c_[uvd[:, :2], np.ones(len(uvd))].T).T * uvd[:, 2:]
    return cam @ pose[:3, :3].T + pose[:3, 3]


def _project_k(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    cam = (points - pose[:3, 3]) @ pose[:3, :3]  # world to camera: R^T (x - t)
    uvw = cam @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def _project_blender(scene, cam, frame_matrix, points: np.ndarray) -> np.ndarray:
    out = []
    for p in points:
        ndc = world_to_camera_view(scene, cam, frame_matrix @ Vector(p))
        # ndc x, y run 0..1 over the frame from its bottom-left corner; OpenCV pixel centres
        # put the top-left pixel's centre at (0, 0): u = x W - 0.5, v = (1 - y) H - 0.5.
        out.append((ndc.x * W - 0.5, (1.0 - ndc.y) * H - 0.5))
    return np.asarray(out)


def _run(capture: Path, **options):
    return bpy.ops.airplanes.import_capture(directory=str(capture), **options)


def test_one_camera_per_frame_projects_like_k_and_pose(capture):
    assert _run(capture) == {"FINISHED"}
    scene = bpy.context.scene
    bpy.context.view_layer.update()

    collection = bpy.data.collections["kitchen-scan"]
    assert collection.name in scene.collection.children
    names = [f"frame-{i:06d}" for i in range(len(EYES))]
    cams = {o.name: o for o in collection.objects if o.type == "CAMERA"}
    assert sorted(cams) == names
    frame = bpy.data.objects["kitchen-scan frame"]
    assert frame.type == "EMPTY" and all(c.parent == frame for c in cams.values())
    assert list(collection["frame_names"]) == names and collection["capture_format"] == "7scenes"
    assert (scene.render.resolution_x, scene.render.resolution_y) == (W, H)
    assert scene.render.pixel_aspect_y / scene.render.pixel_aspect_x == pytest.approx(500 / 450)
    # The Z-up alignment stands the y-up capture upright: capture +y is Blender +Z.
    up = np.asarray(frame.matrix_world.to_3x3()) @ np.array([0.0, 1.0, 0.0])
    assert up @ np.array([0.0, 0.0, 1.0]) > 0.99

    frame_matrix = frame.matrix_world.copy()
    for name, pose in zip(names, _poses()):
        cam = cams[name]
        np.testing.assert_allclose(np.reshape(cam["K"], (3, 3)), K)
        assert cam.data.sensor_fit == "HORIZONTAL"
        points = _points(pose)
        expected = _project_k(pose, points)
        got = _project_blender(scene, cam, frame_matrix, points)
        np.testing.assert_allclose(got, expected, atol=0.5)
        # The camera looks along its OpenCV +z: a point ahead has positive depth.
        ahead = frame_matrix @ Vector(pose[:3, 3] + pose[:3, 2])
        assert world_to_camera_view(scene, cam, ahead).z > 0


def test_projection_error_is_far_below_half_a_pixel(capture):
    _run(capture)
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    frame_matrix = bpy.data.objects["kitchen-scan frame"].matrix_world.copy()
    pose = _poses()[2]
    points = _points(pose)
    err = np.abs(_project_blender(scene, bpy.data.objects["frame-000002"], frame_matrix, points)
                 - _project_k(pose, points))
    assert err.max() < 1e-2  # the model is exact; only float32 matrices are in the way


def test_one_animated_camera_has_a_key_per_frame(capture):
    assert _run(capture, animated=True) == {"FINISHED"}
    scene = bpy.context.scene
    collection = bpy.data.collections["kitchen-scan"]
    cams = [o for o in collection.objects if o.type == "CAMERA"]
    assert len(cams) == 1
    cam = cams[0]
    assert scene.camera == cam
    frame_matrix = bpy.data.objects["kitchen-scan frame"].matrix_world.copy()
    for i, pose in enumerate(_poses()):
        scene.frame_set(scene.frame_start + i)
        points = _points(pose)
        np.testing.assert_allclose(_project_blender(scene, cam, frame_matrix, points),
                                   _project_k(pose, points), atol=0.5)


def test_background_images_are_loaded_once(capture):
    assert _run(capture, background_images=True) == {"FINISHED"}
    cam = bpy.data.objects["frame-000001"]
    assert cam.data.show_background_images
    image = cam.data.background_images[0].image
    assert Path(bpy.path.abspath(image.filepath)).name == "frame-000001.color.png"
    assert image.size[0] == W and image.size[1] == H
    n_images = len(bpy.data.images)
    _run(capture, background_images=True)  # check_existing: the same files, no new images
    assert len(bpy.data.images) == n_images


def test_missing_capture_gives_a_clear_error_and_changes_nothing(tmp_path, counts):
    before = counts()
    n_cameras = len(bpy.data.cameras)
    missing = tmp_path / "no-such-capture"
    with pytest.raises(RuntimeError, match="capture not found"):
        _run(missing)
    assert counts() == before and len(bpy.data.cameras) == n_cameras


def test_malformed_capture_changes_nothing(capture, counts):
    (capture / "frame-000002.pose.txt").write_text("not a matrix\n")
    before = counts()
    with pytest.raises(RuntimeError, match="frame-000002"):
        _run(capture)
    assert counts() == before and len(bpy.data.cameras) == 0


def test_file_import_menu_lists_the_operator():
    from bpy.types import TOPBAR_MT_file_import

    draw_funcs = getattr(TOPBAR_MT_file_import.draw, "_draw_funcs", [])
    assert any(getattr(f, "__name__", "") == "menu_func_import" for f in draw_funcs)


def test_animated_camera_shows_each_frames_image_on_its_frame(capture):
    assert _run(capture, animated=True, background_images=True) == {"FINISHED"}
    scene = bpy.context.scene
    cam = scene.camera
    backgrounds = cam.data.background_images
    assert len(backgrounds) == len(EYES)
    for i in range(len(EYES)):
        scene.frame_set(scene.frame_start + i)
        shown = [j for j, bg in enumerate(backgrounds) if bg.alpha > 0.5]
        assert shown == [i]
        assert Path(backgrounds[i].image.filepath).name == f"frame-{i:06d}.color.png"
    scene.frame_set(scene.frame_start, subframe=0.5)  # constant: no cross-fade between keys
    assert [bg.alpha for bg in backgrounds] == pytest.approx([1.0] + [0.0] * (len(EYES) - 1))


def test_transforms_json_file_imports_with_opengl_axes(tmp_path):
    """A nerfstudio transforms.json given as the file itself (as a drop or the file browser
    gives it): OpenGL camera axes and pixel-corner principal point, converted by the reader."""
    root = tmp_path / "ns-scan"
    (root / "images").mkdir(parents=True)
    gl = np.diag([1.0, -1.0, -1.0, 1.0])
    frames = []
    for i, pose in enumerate(_poses()[:2]):
        _png(root / "images" / f"frame_{i:05d}.png", W, H)
        frames.append({"file_path": f"images/frame_{i:05d}.png",
                       "transform_matrix": (pose @ gl).tolist()})
    (root / "transforms.json").write_text(json.dumps(
        {"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
         "w": W, "h": H, "frames": frames}))
    result = bpy.ops.airplanes.import_capture(filepath=str(root / "transforms.json"))
    assert result == {"FINISHED"}
    bpy.context.view_layer.update()
    scene = bpy.context.scene
    collection = bpy.data.collections["ns-scan"]
    assert collection["capture_format"] == "nerfstudio"
    frame_matrix = bpy.data.objects["ns-scan frame"].matrix_world.copy()
    cams = sorted((o for o in collection.objects if o.type == "CAMERA"), key=lambda o: o.name)
    assert len(cams) == 2
    for cam, pose in zip(cams, _poses()):
        points = _points(pose)
        np.testing.assert_allclose(_project_blender(scene, cam, frame_matrix, points),
                                   _project_k(pose, points), atol=0.5)


def test_json_captures_can_be_dropped():
    if not hasattr(bpy.types, "FileHandler"):
        pytest.skip("FileHandler needs Blender 4.1+")
    handler = bpy.types.FileHandler.bl_rna_get_subclass_py("AIRPLANES_FH_import_capture")
    assert handler is not None
    assert handler.bl_import_operator == "airplanes.import_capture"
    assert ".json" in handler.bl_file_extensions
