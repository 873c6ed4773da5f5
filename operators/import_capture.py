"""``airplanes.import_capture``: a posed capture's cameras in the scene (File > Import), undoable.

A capture is a folder (7-Scenes / ScanNet / COLMAP / Record3D layouts) or, for the JSON formats,
the ``transforms.json`` / ``capture.json`` file itself; either can be dropped on the 3-D view.
"""

from __future__ import annotations

import os

import bpy

from ..airplanes_blender.cameras import CaptureImportError, import_capture
from ..airplanes_blender.preferences import worker_python


class AIRPLANES_OT_import_capture(bpy.types.Operator):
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

    def _capture_path(self) -> str:
        filepath = bpy.path.abspath(self.filepath) if self.filepath else ""
        if filepath and os.path.isfile(filepath):
            return filepath
        if self.directory:
            return bpy.path.abspath(self.directory)
        return filepath

    def execute(self, context: bpy.types.Context) -> set[str]:
        capture = self._capture_path()
        if not capture:
            self.report({"ERROR"}, "No capture given")
            return {"CANCELLED"}
        python, _source = worker_python(context)
        try:
            imported = import_capture(capture, python, context.scene, animated=self.animated,
                                      background_images=self.background_images)
        except CaptureImportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for line in imported.warnings:
            self.report({"WARNING"}, line)
        # Reconstruct runs on the capture just imported; its planes join these cameras' frame.
        context.scene.airplanes.capture_path = capture
        self.report({"INFO"}, f"Imported {len(imported.cameras)} camera(s) into "
                              f"'{imported.collection.name}'")
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if self.directory or self.filepath:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


def menu_func_import(self, context: bpy.types.Context) -> None:
    self.layout.operator(AIRPLANES_OT_import_capture.bl_idname, text="Posed Capture (AirPlanes)")


def file_handler_class():
    """A FileHandler (Blender 4.1+) so that transforms.json / capture.json can be dropped."""
    if not hasattr(bpy.types, "FileHandler"):
        return None

    class AIRPLANES_FH_import_capture(bpy.types.FileHandler):
        bl_idname = "AIRPLANES_FH_import_capture"
        bl_label = "Posed Capture (AirPlanes)"
        bl_import_operator = AIRPLANES_OT_import_capture.bl_idname
        bl_file_extensions = ".json"

        @classmethod
        def poll_drop(cls, context: bpy.types.Context) -> bool:
            return context.area is not None and context.area.type == "VIEW_3D"

    return AIRPLANES_FH_import_capture
