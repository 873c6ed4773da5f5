"""``airplanes.export_planes``: the selected (or all) planes as JSON (File > Export)."""

from __future__ import annotations

import bpy
from bpy_extras.io_utils import ExportHelper

from ..airplanes_blender.plane_export_blender import export_planes
from ..airplanes_blender.plane_objects import is_plane, is_plane_mesh


def _exportable(objects) -> list[bpy.types.Object]:
    return [o for o in objects if is_plane(o) or is_plane_mesh(o)]


class AIRPLANES_OT_export_planes(bpy.types.Operator, ExportHelper):
    """Export the selected planes (all when none is selected) as JSON: plane equations and
    boundary polygons in world coordinates, area, kind, colour"""

    bl_idname = "airplanes.export_planes"
    bl_label = "Export AirPlanes Planes"
    bl_options = {"REGISTER"}  # writes a file, changes nothing in the scene

    filename_ext = ".json"
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})
    tolerance: bpy.props.FloatProperty(
        name="Tolerance", default=0.02, min=0.001, soft_max=0.2, subtype="DISTANCE",
        unit="LENGTH", description="How far a boundary polygon may stray from the mesh's border")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None or not _exportable(context.scene.objects):
            cls.poll_message_set("No AirPlanes planes in the scene (import a result first)")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        planes = _exportable(context.selected_objects) or _exportable(context.scene.objects)
        try:
            doc = export_planes(planes, bpy.path.abspath(self.filepath), self.tolerance)
        except (ValueError, OSError) as exc:  # PlaneCleanupError, a bad document, disk
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Exported {len(doc['planes'])} planes to {self.filepath}")
        return {"FINISHED"}


def menu_func_export(self, context: bpy.types.Context) -> None:
    self.layout.operator(AIRPLANES_OT_export_planes.bl_idname, text="AirPlanes Planes (.json)")


CLASSES = (AIRPLANES_OT_export_planes,)
