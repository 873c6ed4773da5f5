"""The "AirPlanes" tab in the 3D View's sidebar (N panel)."""

from __future__ import annotations

import bpy

from . import reconstruction
from .compat import has_progress_widget
from .plane_objects import is_plane, selected_planes


class VIEW3D_PT_airplanes(bpy.types.Panel):
    bl_label = "AirPlanes"
    bl_idname = "VIEW3D_PT_airplanes"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AirPlanes"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.airplanes
        job = reconstruction.active_job()

        col = layout.column()
        col.enabled = job is None
        col.prop(settings, "capture_path")
        col.prop(settings, "output_dir")

        box = col.box()
        box.label(text="Parameters", icon="PREFERENCES")
        box.prop(settings, "method")
        row = box.row(align=True)
        row.prop(settings, "up")
        row.prop(settings, "scale")
        box.prop(settings, "depth")
        if settings.method != "geometry":
            box.prop(settings, "cues")
            if settings.cues == "learned":
                box.prop(settings, "weights")
            row = box.row(align=True)
            row.prop(settings, "planar_mask")
            if settings.planar_mask == "custom":
                row.prop(settings, "planar_threshold", text="")
        if settings.method == "airplanes":
            row = box.row(align=True)
            row.prop(settings, "online")
            row.prop(settings, "online_every", text="Every")
        box.prop(settings, "voxel_size")
        box.prop(settings, "max_depth")
        row = box.row(align=True)
        row.prop(settings, "texture")
        sub = row.row(align=True)
        sub.enabled = settings.texture
        sub.prop(settings, "texel", text="")
        sub = box.column(align=True)
        sub.prop(settings, "max_keyframes")
        sub.prop(settings, "keyframe_translation")
        sub.prop(settings, "keyframe_rotation")

        if job is None:
            layout.operator("airplanes.reconstruct", icon="MESH_GRID")
            row = layout.row(align=True)
            row.operator("airplanes.import_result", text="Import Result...", icon="IMPORT")
            row.prop(settings, "one_mesh", text="One Mesh", toggle=True)
        else:
            self._draw_running(layout, job)
        self._draw_last_run(layout, settings, running=job is not None)

    @staticmethod
    def _draw_running(layout: bpy.types.UILayout, job) -> None:
        col = layout.column(align=True)
        text = f"{job.stage or 'starting'} {job.progress:.0%}"
        if has_progress_widget():
            col.progress(factor=job.progress, type="BAR", text=text)
        else:
            col.label(text=text)
        if job.message and job.message != job.stage:
            col.label(text=job.message)
        col.operator("airplanes.cancel", icon="CANCEL")

    @staticmethod
    def _draw_last_run(layout: bpy.types.UILayout, settings, running: bool) -> None:
        if running or settings.status == "IDLE":
            return
        box = layout.box()
        icon = {"DONE": "CHECKMARK", "FAILED": "ERROR", "CANCELLED": "CANCEL"}.get(
            settings.status, "INFO")
        box.label(text=f"Last run: {settings.status.lower()}", icon=icon)
        if settings.summary and settings.status == "DONE":
            box.label(text=settings.summary)
        if settings.message:
            for line in settings.message.splitlines()[:4]:
                box.label(text=line)
        if settings.result_dir and settings.status == "DONE":
            row = box.row()
            row.operator("airplanes.import_result", text="Import Again",
                         icon="IMPORT").directory = settings.result_dir


class VIEW3D_PT_airplanes_edit(bpy.types.Panel):
    """The plane tools; each greys out (with its reason as a tooltip) where it does not apply."""

    bl_label = "Edit Planes"
    bl_idname = "VIEW3D_PT_airplanes_edit"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "AirPlanes"
    bl_parent_id = VIEW3D_PT_airplanes.bl_idname

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        self._draw_active(layout, context)
        col = layout.column(align=True)
        col.label(text="Edit", icon="EDITMODE_HLT")
        row = col.row(align=True)
        row.operator("airplanes.merge_planes", text="Merge")
        row.operator("airplanes.split_plane", text="Split")
        row = col.row(align=True)
        row.operator("airplanes.refit_plane", text="Refit")
        row.operator("airplanes.snap_to_plane", text="Snap Vertices")

        col = layout.column(align=True)
        col.label(text="Select", icon="RESTRICT_SELECT_OFF")
        row = col.row(align=True)
        row.operator("airplanes.select_coplanar", text="Coplanar")
        row.operator("airplanes.select_similar", text="Similar")

        col = layout.column(align=True)
        col.label(text="Clean Up", icon="BRUSH_DATA")
        row = col.row(align=True)
        row.operator("airplanes.simplify_planes", text="Simplify")
        row.operator("airplanes.close_gaps", text="Close Gaps")
        row = col.row(align=True)
        row.operator("airplanes.delete_small_planes", text="Delete Small")
        row.operator("airplanes.recolor_planes", text="Recolour")

        col = layout.column(align=True)
        col.label(text="Export", icon="EXPORT")
        row = col.row(align=True)
        row.operator("airplanes.export_planes", text="Planes (.json)")
        if hasattr(bpy.ops.wm, "obj_export"):
            row.operator("wm.obj_export", text="Mesh (.obj)").export_selected_objects = True

    @staticmethod
    def _draw_active(layout: bpy.types.UILayout, context: bpy.types.Context) -> None:
        """The active plane's properties (capture frame), and how many planes are selected."""
        box = layout.box()
        active = context.active_object
        if is_plane(active):
            n = active["normal"]
            box.label(text=f"{active.name}: {active.get('kind') or 'plane'}, "
                           f"{active.get('area', 0.0):.2f} m²", icon="MESH_PLANE")
            box.label(text=f"n ({n[0]:.2f}, {n[1]:.2f}, {n[2]:.2f}), d {active['offset']:.3f} "
                           "(capture frame)")
        box.label(text=f"{len(selected_planes(context))} plane(s) selected")


_CLASSES = (VIEW3D_PT_airplanes, VIEW3D_PT_airplanes_edit)


def register() -> None:
    for cls in _CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
