"""``airplanes.import_result``: build a result folder's planes in the scene (undoable)."""

from __future__ import annotations

import bpy

from ..airplanes_blender.result_import import ResultError, import_result


class AIRPLANES_OT_import_result(bpy.types.Operator):
    """Import a reconstruction result folder as one object per plane in a new collection"""

    bl_idname = "airplanes.import_result"
    bl_label = "Import AirPlanes Result"
    bl_options = {"REGISTER", "UNDO"}

    directory: bpy.props.StringProperty(
        name="Result Folder", subtype="DIR_PATH",
        description="Folder holding planes.json and planar_mesh.ply")

    def execute(self, context: bpy.types.Context) -> set[str]:
        if not self.directory:
            self.report({"ERROR"}, "No result folder given")
            return {"CANCELLED"}
        try:
            imported = import_result(bpy.path.abspath(self.directory), context.scene)
        except ResultError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Imported {len(imported.objects)} planes into "
                              f"'{imported.collection.name}'")
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}
