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
    one_mesh: bpy.props.BoolProperty(
        name="One Mesh", default=False,
        description=("One mesh with a material slot per plane instead of one object per plane "
                     "(default: the scene's AirPlanes setting)"))
    texture: bpy.props.BoolProperty(
        name="Photo Texture", default=False,
        description=("Give each plane its photo texture (textures.json and the PNGs of the "
                     "result folder); default: when the folder has them"))
    pack_images: bpy.props.BoolProperty(
        name="Pack Images", default=False,
        description="Pack the photo textures into the .blend file")

    def execute(self, context: bpy.types.Context) -> set[str]:
        if not self.directory:
            self.report({"ERROR"}, "No result folder given")
            return {"CANCELLED"}
        if not self.properties.is_property_set("one_mesh"):
            self.one_mesh = context.scene.airplanes.one_mesh
        try:
            texture = self.texture if self.properties.is_property_set("texture") else None
            imported = import_result(bpy.path.abspath(self.directory), context.scene,
                                     self.one_mesh, texture, self.pack_images)
        except ResultError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        count = (imported.objects[0]["airplanes_planes"] if self.one_mesh
                 else len(imported.objects))
        self.report({"INFO"}, f"Imported {count} planes into '{imported.collection.name}'")
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if self.directory:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}


def menu_func_import(self, context: bpy.types.Context) -> None:
    self.layout.operator(AIRPLANES_OT_import_result.bl_idname, text="AirPlanes Result")
