"""``airplanes.import_capture``: a posed capture's cameras in the scene (File > Import), undoable.

A capture is a folder (7-Scenes / ScanNet / COLMAP / Record3D layouts) or, for the JSON formats,
the ``transforms.json`` / ``capture.json`` file itself; either can be dropped on the 3-D view or
the Outliner, which shows the import options first.

With a UI the reading (the worker's interpreter reads and undistorts every image) runs as a modal
job like Reconstruct: progress in the status bar, Esc cancels, Blender stays usable; the cameras
are built when it ends, as one undo step. From a script or in background mode it blocks.
The cameras take the scene's Scale and Up (the AirPlanes panel), as the planes do.
"""

from __future__ import annotations

import os
import time

import bpy

from ..airplanes_blender import cameras, reconstruction
from ..airplanes_blender.cameras import CaptureImportError
from ..airplanes_blender.job_runner import WorkerJob
from ..airplanes_blender.preferences import worker_python
from .job_timer import JobTimer


class AIRPLANES_OT_import_capture(JobTimer, bpy.types.Operator):
    """Import a posed capture as cameras that see what its images show"""

    bl_idname = "airplanes.import_capture"
    bl_label = "Import Posed Capture"
    bl_options = {"REGISTER", "UNDO"}

    directory: bpy.props.StringProperty(
        name="Capture Folder", subtype="DIR_PATH", options={"SKIP_SAVE"},
        description="Folder holding the capture")
    filepath: bpy.props.StringProperty(
        name="Capture File", subtype="FILE_PATH", options={"SKIP_SAVE"},
        description="transforms.json or capture.json (JSON formats); a folder otherwise")
    animated: bpy.props.BoolProperty(
        name="One Animated Camera", default=False,
        description="One camera with a key per frame instead of one camera per frame")
    background_images: bpy.props.BoolProperty(
        name="Background Images", default=False,
        description="Show each frame's image as its camera's background")
    as_job: bpy.props.BoolProperty(
        name="As Job", default=False, options={"HIDDEN", "SKIP_SAVE"},
        description="Run as a modal job (set by invoke once the options were shown)")

    _job: WorkerJob | None = None
    _capture = ""
    _t0 = 0.0

    def _capture_path(self) -> str:
        filepath = bpy.path.abspath(self.filepath) if self.filepath else ""
        if filepath and os.path.isfile(filepath):
            return filepath
        if self.directory:
            return bpy.path.abspath(self.directory)
        return filepath

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "animated")
        layout.prop(self, "background_images")
        settings = context.scene.airplanes
        layout.label(text=f"Scale {settings.scale:g}, Up {settings.up} (AirPlanes panel)")

    def execute(self, context: bpy.types.Context) -> set[str]:
        capture = self._capture_path()
        if not capture:
            self.report({"ERROR"}, "No capture given")
            return {"CANCELLED"}
        if self.as_job and not bpy.app.background and context.window is not None:
            # After the file browser or the options dialog: go on as a modal job.
            bpy.ops.airplanes.import_capture("INVOKE_DEFAULT", filepath=self.filepath,
                                             directory=self.directory, animated=self.animated,
                                             background_images=self.background_images,
                                             as_job=True)
            return {"CANCELLED"}  # the modal operator is the undo step
        python, _source = worker_python(context)
        try:
            data = cameras.read_capture_json(capture, python)
        except CaptureImportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self._build(context, capture, data)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.as_job:
            self.as_job = True
            if self.directory or self.filepath:  # a drop: show the options first
                return context.window_manager.invoke_props_dialog(self)
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        if bpy.app.background or context.window is None:
            return self.execute(context)
        self._capture = self._capture_path()
        try:
            self._job = cameras.start_reading(self._capture, worker_python(context)[0])
        except CaptureImportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        reconstruction.register_job(self._job)
        self._t0 = time.monotonic()
        self.start_timer(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.job_tick(event):
            return {"PASS_THROUGH"}
        self._job.poll()
        if self._job.result is None:
            _status(context, f"AirPlanes: reading {self._capture} "
                             f"({time.monotonic() - self._t0:.0f} s)    (Esc to cancel)")
            return {"RUNNING_MODAL"}
        self._stop(context)
        try:
            data = cameras.capture_data(self._job, self._capture)
        except CaptureImportError as exc:
            cancelled = self._job.result.status == "cancelled"
            self.report({"WARNING"} if cancelled else {"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self._build(context, self._capture, data)

    def cancel(self, context: bpy.types.Context) -> None:
        if self._job is not None:
            self._job.cancel()
        self._stop(context)

    def _stop(self, context: bpy.types.Context) -> None:
        self.stop_timer(context)
        reconstruction.forget_job(self._job)
        _status(context, None)

    def _build(self, context: bpy.types.Context, capture: str, data: dict) -> set[str]:
        settings = context.scene.airplanes
        try:
            imported = cameras.build_from_data(data, capture, context.scene, self.animated,
                                               self.background_images, settings.scale,
                                               settings.up)
        except CaptureImportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for line in imported.warnings:
            self.report({"WARNING"}, line)
        # Reconstruct runs on the capture just imported (the folder, or the JSON file, which the
        # worker reads as it is); its planes join these cameras' frame.
        settings.capture_path = capture
        self.report({"INFO"}, f"Imported {len(imported.cameras)} camera(s) into "
                              f"'{imported.collection.name}'")
        return {"FINISHED"}


def menu_func_import(self, context: bpy.types.Context) -> None:
    self.layout.operator(AIRPLANES_OT_import_capture.bl_idname, text="Posed Capture (AirPlanes)")


def _status(context: bpy.types.Context, text: str | None) -> None:
    if context.workspace is not None:
        context.workspace.status_text_set(text)


def file_handler_class():
    """A FileHandler (Blender 4.1+) so that transforms.json / capture.json / .r3d files can be
    dropped on the 3-D view or the Outliner."""
    if not hasattr(bpy.types, "FileHandler"):
        return None

    class AIRPLANES_FH_import_capture(bpy.types.FileHandler):
        bl_idname = "AIRPLANES_FH_import_capture"
        bl_label = "Posed Capture (AirPlanes)"
        bl_import_operator = AIRPLANES_OT_import_capture.bl_idname
        bl_file_extensions = ".json;.r3d"  # JSON captures and Record3D exports

        @classmethod
        def poll_drop(cls, context: bpy.types.Context) -> bool:
            area = context.area
            if area is None:
                return False
            outliner = (area.type == "OUTLINER"
                        and area.spaces.active.display_mode == "VIEW_LAYER")
            return area.type == "VIEW_3D" or outliner

    return AIRPLANES_FH_import_capture
