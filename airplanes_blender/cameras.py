"""Cameras from a posed capture: a new collection named after the capture, holding an empty
"<capture> frame" with the capture's Z-up alignment and one camera per frame (or one animated
camera with a key per frame), each seeing what its image shows.

The capture is read by the worker's interpreter (``python -m core.readers.dump``): Blender's
Python has no OpenCV. It runs as a job (``job_runner.WorkerJob``, :func:`start_reading`) that the
modal import follows without blocking Blender. Poses stay in the capture's own coordinates under
the frame empty, as the planes of an imported result do, so cameras and planes of one capture line
up; the reconstruction's Scale and Up apply to both alike: camera positions are multiplied by
Scale (the worker scales the capture the same way) and a forced Up sets the frame's alignment
(:func:`match_reconstruction` brings cameras imported earlier to a run's Scale and Up).

From K (OpenCV pixel centres: the top-left pixel's centre is (0, 0)) and the image size (w, h),
with ``sensor_fit = HORIZONTAL`` and a 36 mm sensor:

- ``lens = fx * sensor_width / w``;
- pixel aspect ``pixel_aspect_y / pixel_aspect_x = fx / fy`` (each at least 1, as Blender wants);
- ``shift_x = ((w - 1) / 2 - cx) / w``, ``shift_y = (cy - (h - 1) / 2) * (fx / fy) / w``;
- camera axes: OpenCV (x right, y down, z forward) to Blender's (x right, y up, looking down -z):
  ``R_blender = R_cv @ diag(1, -1, -1)``.

All or nothing: if any step fails, every datablock created so far is removed again.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.planes.kinds import z_up_alignment
from .job_runner import WorkerJob, WorkerStartError
from .worker import extension_root, worker_env

__all__ = ["CaptureImportError", "ImportedCameras", "build_cameras", "camera_settings",
           "capture_data", "import_capture", "match_reconstruction", "read_capture_json",
           "start_reading"]

SENSOR_WIDTH = 36.0  # mm
OPENCV_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])
DUMP_TIMEOUT_S = 300


class CaptureImportError(Exception):
    """The capture could not be read or its cameras not built; the message is for the user."""


@dataclass
class ImportedCameras:
    collection: bpy.types.Collection
    frame: bpy.types.Object
    cameras: list[bpy.types.Object]
    warnings: list[str]


def start_reading(capture: str | os.PathLike, python: str) -> WorkerJob:
    """Start ``python -m core.readers.dump CAPTURE`` (the worker's interpreter) as a job."""
    path = Path(capture).expanduser()
    if not path.exists():
        raise CaptureImportError(f"capture not found: {path}")
    job = WorkerJob([python, "-m", "core.readers.dump", str(path)], cwd=extension_root(),
                    env=worker_env())
    try:
        return job.start()
    except WorkerStartError as exc:
        raise CaptureImportError(f"could not run the capture reader with {python}: {exc}") from exc


def capture_data(job: WorkerJob, capture: str | os.PathLike) -> dict:
    """The dump's JSON from the ended ``job``; CaptureImportError with the reader's message."""
    result = job.result
    assert result is not None, "capture_data() before the reader ended"
    if result.status == "cancelled":
        raise CaptureImportError("capture import cancelled")
    if result.returncode != 0:
        lines = [ln for ln in job.stderr_tail().strip().splitlines() if ln.strip()]
        raise CaptureImportError(lines[-1] if lines else
                                 f"the capture reader failed (exit status {result.returncode})")
    try:
        data = json.loads(job.last_output)
    except ValueError as exc:
        raise CaptureImportError(f"the capture reader printed no valid JSON: {exc}") from exc
    if not data.get("frames"):
        raise CaptureImportError(f"{capture}: the capture has no frames")
    return data


def read_capture_json(capture: str | os.PathLike, python: str) -> dict:
    """Run the worker's interpreter on ``core.readers.dump`` and return what it prints
    (blocking: background mode and scripts)."""
    job = start_reading(capture, python)
    result = job.run_to_end(timeout=DUMP_TIMEOUT_S)
    if result.status == "error" and result.returncode is not None and result.returncode < 0:
        raise CaptureImportError(f"{capture}: {result.message}")
    return capture_data(job, capture)


def forced_alignment(up: str) -> np.ndarray | None:
    """The 4x4 Z-up alignment of a forced Up ("+z", "-y"...), None for "auto"."""
    if not up or up == "auto":
        return None
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    return z_up_alignment(axis)


def camera_settings(K, size) -> dict:
    """Blender camera and render settings reproducing intrinsics ``K`` for an image ``size``."""
    K = np.asarray(K, dtype=np.float64)
    w, h = int(size[0]), int(size[1])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ycor = fx / fy  # pixel_aspect_y / pixel_aspect_x
    return {
        "lens": fx * SENSOR_WIDTH / w,
        "shift_x": ((w - 1) / 2.0 - cx) / w,
        "shift_y": (cy - (h - 1) / 2.0) * ycor / w,
        "pixel_aspect_x": 1.0 if ycor >= 1.0 else 1.0 / ycor,
        "pixel_aspect_y": ycor if ycor >= 1.0 else 1.0,
        "resolution": (w, h),
    }


def _blender_pose(cam_to_world, scale: float = 1.0) -> Matrix:
    pose = np.asarray(cam_to_world, dtype=np.float64) @ OPENCV_TO_BLENDER
    pose[:3, 3] *= scale  # as Capture.scaled does for the worker: positions scale, not rotations
    return Matrix([list(row) for row in pose])


def _background(cam_data: bpy.types.Camera, path: str, created: list) -> None:
    existing = {im.as_pointer() for im in bpy.data.images}
    image = bpy.data.images.load(path, check_existing=True)
    if image.as_pointer() not in existing:
        created.append((bpy.data.images, image))
    cam_data.show_background_images = True
    bg = cam_data.background_images.new()
    bg.image = image
    bg.alpha = 0.5
    bg.display_depth = "BACK"


def _set_intrinsics(cam_data: bpy.types.Camera, settings: dict) -> None:
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = SENSOR_WIDTH
    cam_data.lens = settings["lens"]
    cam_data.shift_x = settings["shift_x"]
    cam_data.shift_y = settings["shift_y"]


def build_cameras(data: dict, scene: bpy.types.Scene, animated: bool = False,
                  background_images: bool = False, scale: float = 1.0, up: str = "auto"
                  ) -> ImportedCameras:
    """Create the collection, the frame empty and the cameras for ``data`` (the dump's JSON),
    with positions times ``scale`` and the frame's alignment from ``up`` unless "auto"."""
    if not (np.isfinite(scale) and scale > 0):
        raise CaptureImportError(f"Scale must be a positive number, got {scale}")
    frames = data["frames"]
    name = data.get("name") or "Capture"
    first = camera_settings(frames[0]["K"], frames[0]["color_size"])
    warnings = list(data.get("warnings", []))
    sizes = {tuple(f["color_size"]) for f in frames}
    if len(sizes) > 1:
        warnings.append(f"frames have {len(sizes)} image sizes; the render resolution is the "
                        f"first frame's {first['resolution'][0]}x{first['resolution'][1]}")
    aspects = {round(camera_settings(f["K"], f["color_size"])["pixel_aspect_y"]
                     / camera_settings(f["K"], f["color_size"])["pixel_aspect_x"], 6)
               for f in frames}
    if len(aspects) > 1:
        warnings.append("frames have different fx/fy ratios; the pixel aspect is the first "
                        "frame's")

    created: list = []
    render = scene.render
    saved_render = (render.resolution_x, render.resolution_y, render.resolution_percentage,
                    render.pixel_aspect_x, render.pixel_aspect_y)
    saved_camera, saved_frame_end = scene.camera, scene.frame_end
    try:
        collection = bpy.data.collections.new(name)
        created.append((bpy.data.collections, collection))
        collection["airplanes_capture"] = str(data.get("root", ""))
        collection["capture_format"] = str(data.get("format", ""))
        collection["frame_names"] = [f["name"] for f in frames]
        collection["up"] = [float(x) for x in data.get("up", (0.0, 0.0, 1.0))]
        collection["airplanes_scale"] = float(scale)
        collection["airplanes_up"] = str(up)
        collection["estimated_alignment"] = [float(v) for row in
                                             data.get("z_up_alignment") or np.eye(4).tolist()
                                             for v in row]
        scene.collection.children.link(collection)

        frame = bpy.data.objects.new(f"{name} frame", None)
        created.append((bpy.data.objects, frame))
        frame.empty_display_type = "ARROWS"
        alignment = forced_alignment(up)
        if alignment is None:
            alignment = data.get("z_up_alignment") or np.eye(4).tolist()
        frame.matrix_basis = Matrix([list(row) for row in alignment])
        frame["capture_format"] = collection["capture_format"]
        collection.objects.link(frame)

        cameras = []
        if animated:
            cam_data = bpy.data.cameras.new(name)
            created.append((bpy.data.cameras, cam_data))
            cam = bpy.data.objects.new(name, cam_data)
            created.append((bpy.data.objects, cam))
            collection.objects.link(cam)
            cam.parent = frame
            cam.rotation_mode = "QUATERNION"
            cam["frame_names"] = [f["name"] for f in frames]
            cam["K"] = [v for f in frames for row in f["K"] for v in row]  # 9 per frame
            for i, f in enumerate(frames):
                key = scene.frame_start + i
                _set_intrinsics(cam_data, camera_settings(f["K"], f["color_size"]))
                for prop in ("lens", "shift_x", "shift_y"):
                    cam_data.keyframe_insert(prop, frame=key)
                cam.matrix_basis = _blender_pose(f["cam_to_world"], scale)
                cam.keyframe_insert("location", frame=key)
                cam.keyframe_insert("rotation_quaternion", frame=key)
            if background_images:
                _background_sequence(cam_data, frames, scene.frame_start, created)
            for block in (cam_data, cam):  # actions removed after their users
                if block.animation_data is not None and block.animation_data.action:
                    created.insert(1, (bpy.data.actions, block.animation_data.action))
            scene.frame_end = scene.frame_start + len(frames) - 1
            cameras.append(cam)
        else:
            for f in frames:  # one step per camera
                cam_data = bpy.data.cameras.new(f["name"])
                created.append((bpy.data.cameras, cam_data))
                _set_intrinsics(cam_data, camera_settings(f["K"], f["color_size"]))
                cam = bpy.data.objects.new(f["name"], cam_data)
                created.append((bpy.data.objects, cam))
                collection.objects.link(cam)
                cam.parent = frame
                cam.matrix_basis = _blender_pose(f["cam_to_world"], scale)
                cam["frame_name"] = f["name"]
                cam["K"] = [v for row in f["K"] for v in row]
                cam["image_size"] = list(f["color_size"])
                cam["color_path"] = f["color_path"]
                if background_images:
                    _background(cam_data, f["color_path"], created)
                cameras.append(cam)

        render.resolution_x, render.resolution_y = first["resolution"]
        render.resolution_percentage = 100
        render.pixel_aspect_x = first["pixel_aspect_x"]
        render.pixel_aspect_y = first["pixel_aspect_y"]
        scene.camera = cameras[0]
        return ImportedCameras(collection, frame, cameras, warnings)
    except BaseException:
        scene.camera, scene.frame_end = saved_camera, saved_frame_end
        (render.resolution_x, render.resolution_y, render.resolution_percentage,
         render.pixel_aspect_x, render.pixel_aspect_y) = saved_render
        for blocks, block in reversed(created):  # objects before their data
            if block is not None:
                blocks.remove(block)
        raise


def _background_sequence(cam_data: bpy.types.Camera, frames: list, first_key: int,
                         created: list) -> None:
    """The animated camera's background: every frame's image, each keyed to show (alpha 1)
    on its own frame only, with constant interpolation."""
    for f in frames:
        _background(cam_data, f["color_path"], created)
    n = len(frames)
    for i, bg in enumerate(cam_data.background_images):
        # Keys 0, 1, 0 around its own frame (three per image, not one per frame): with constant
        # interpolation and extrapolation it shows on frame i only.
        for j in (i - 1, i, i + 1):
            if 0 <= j < n:
                bg.alpha = 1.0 if j == i else 0.0
                cam_data.keyframe_insert(f"background_images[{i}].alpha", frame=first_key + j)
    action = cam_data.animation_data.action if cam_data.animation_data else None
    for fcurve in _fcurves(action):
        if fcurve.data_path.startswith("background_images"):
            for point in fcurve.keyframe_points:
                point.interpolation = "CONSTANT"


def _fcurves(action) -> list:
    """An action's F-curves, in Blender 4.2 (``action.fcurves``) and 5.x (layered actions)."""
    if action is None:
        return []
    if hasattr(action, "layers") and len(action.layers):
        curves = []
        for layer in action.layers:
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", []):
                    curves.extend(bag.fcurves)
        return curves
    return list(getattr(action, "fcurves", []))


def import_capture(capture: str | os.PathLike, python: str, scene: bpy.types.Scene | None = None,
                   animated: bool = False, background_images: bool = False, scale: float = 1.0,
                   up: str = "auto") -> ImportedCameras:
    """Read ``capture`` with the worker's interpreter and build its cameras in ``scene``.

    Raises :class:`CaptureImportError` for a missing or malformed capture; the scene is then
    unchanged."""
    data = read_capture_json(capture, python)
    return build_from_data(data, capture, scene, animated, background_images, scale, up)


def build_from_data(data: dict, capture: str | os.PathLike, scene: bpy.types.Scene | None = None,
                    animated: bool = False, background_images: bool = False,
                    scale: float = 1.0, up: str = "auto") -> ImportedCameras:
    """:func:`build_cameras` with its failures as :class:`CaptureImportError`."""
    try:
        return build_cameras(data, scene or bpy.context.scene, animated, background_images,
                             scale, up)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CaptureImportError(f"{capture}: could not build the cameras: {exc}") from exc


def match_reconstruction(capture: str | os.PathLike, scale: float, up: str) -> int:
    """Bring the imported cameras of ``capture`` (its folder or JSON file) to a reconstruction's
    ``scale`` and ``up``, so that its planes, which join their frame, line up with them.
    Returns how many camera collections were changed."""
    target = os.path.realpath(capture)
    targets = {target, os.path.dirname(target)} if os.path.isfile(target) else {target}
    changed = 0
    for collection in bpy.data.collections:
        root = collection.get("airplanes_capture")
        if not root or os.path.realpath(str(root)) not in targets:
            continue
        old_scale = float(collection.get("airplanes_scale", 1.0))
        old_up = str(collection.get("airplanes_up", "auto"))
        if old_scale == scale and old_up == up:
            continue
        _rescale_cameras(collection, scale / old_scale)
        _realign_frame(collection, up)
        collection["airplanes_scale"], collection["airplanes_up"] = float(scale), str(up)
        changed += 1
    return changed


def _rescale_cameras(collection: bpy.types.Collection, ratio: float) -> None:
    if ratio == 1.0:
        return
    for cam in collection.objects:
        if cam.type != "CAMERA":
            continue
        cam.location = cam.location * ratio
        action = cam.animation_data.action if cam.animation_data else None
        for fcurve in _fcurves(action):
            if fcurve.data_path == "location":
                for point in fcurve.keyframe_points:
                    for attr in ("co", "handle_left", "handle_right"):
                        co = getattr(point, attr)
                        co[1] *= ratio
                fcurve.update()


def _realign_frame(collection: bpy.types.Collection, up: str) -> None:
    alignment = forced_alignment(up)
    if alignment is None:
        values = collection.get("estimated_alignment")
        alignment = (np.asarray(list(values), float).reshape(4, 4) if values is not None
                     else np.eye(4))
    for obj in collection.objects:
        if obj.type == "EMPTY" and obj.name.endswith(" frame"):
            obj.matrix_basis = Matrix([list(row) for row in alignment])
