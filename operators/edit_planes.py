"""Plane editing operators (``airplanes.merge_planes`` ...): thin, undoable, on the selected plane
objects; the work is in ``airplanes_blender.plane_edit`` and ``plane_cleanup``."""

from __future__ import annotations

import bpy

from ..airplanes_blender import plane_cleanup, plane_edit
from ..airplanes_blender.plane_objects import is_plane, selected_planes

_NEED = "Select {} AirPlanes plane object{} (imported one object per plane)"


def _poll_selected(cls, context: bpy.types.Context, count: int = 1) -> bool:
    if context.mode != "OBJECT":
        cls.poll_message_set("Switch to Object Mode first")
        return False
    if len(selected_planes(context)) < count:
        cls.poll_message_set(_NEED.format("at least two" if count > 1 else "one or more",
                                          "s" if count > 1 else "(s)"))
        return False
    return True


class _SelectedPlanes:
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_selected(cls, context)


class AIRPLANES_OT_merge_planes(bpy.types.Operator):
    """Merge the selected planes into the active one: one plane fitted to all their vertices"""

    bl_idname = "airplanes.merge_planes"
    bl_label = "Merge Planes"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return _poll_selected(cls, context, 2)

    def execute(self, context: bpy.types.Context) -> set[str]:
        planes = selected_planes(context)
        try:
            merged = plane_edit.merge_planes(planes)
        except plane_edit.PlaneEditError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        merged.select_set(True)
        context.view_layer.objects.active = merged
        self.report({"INFO"}, f"Merged {len(planes)} planes into '{merged.name}'")
        return {"FINISHED"}


class AIRPLANES_OT_split_plane(_SelectedPlanes, bpy.types.Operator):
    """Split each selected plane into its connected parts, one plane object each"""

    bl_idname = "airplanes.split_plane"
    bl_label = "Split Into Parts"

    def execute(self, context: bpy.types.Context) -> set[str]:
        parts = [p for obj in selected_planes(context) for p in plane_edit.split_plane(obj)]
        for obj in parts:
            obj.select_set(True)
        self.report({"INFO"}, f"{len(parts)} plane(s) after splitting")
        return {"FINISHED"}


class AIRPLANES_OT_refit_plane(_SelectedPlanes, bpy.types.Operator):
    """Fit each selected plane again to its vertices (after editing them by hand)"""

    bl_idname = "airplanes.refit_plane"
    bl_label = "Refit Plane"

    project: bpy.props.BoolProperty(
        name="Flatten", default=True,
        description="Move the vertices onto the refitted plane so the mesh is exactly planar")

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            plane_edit.refit_planes(selected_planes(context), self.project)
        except plane_edit.PlaneEditError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class AIRPLANES_OT_snap_to_plane(bpy.types.Operator):
    """Move the selected vertices onto their object's plane"""

    bl_idname = "airplanes.snap_to_plane"
    bl_label = "Snap Vertices to Plane"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode != "EDIT_MESH":
            cls.poll_message_set("Select vertices of a plane in Edit Mode first")
            return False
        if not any(is_plane(o) for o in context.objects_in_mode):
            cls.poll_message_set("The mesh in Edit Mode is not an AirPlanes plane")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        moved = plane_edit.snap_selected_in_edit_mode(
            [o for o in context.objects_in_mode if is_plane(o)])
        self.report({"INFO"}, f"Snapped {moved} vertices")
        return {"FINISHED"}


class AIRPLANES_OT_select_coplanar(_SelectedPlanes, bpy.types.Operator):
    """Also select the planes that lie in the plane of a selected one"""

    bl_idname = "airplanes.select_coplanar"
    bl_label = "Select Coplanar"

    max_angle: bpy.props.FloatProperty(
        name="Max Angle", default=5.0, min=0.0, max=90.0,
        description="Largest angle, in degrees, between the two planes' normals")
    max_distance: bpy.props.FloatProperty(
        name="Max Distance", default=0.05, min=0.0, subtype="DISTANCE", unit="LENGTH",
        description="Largest distance from a plane's centroid to the selected plane")

    def execute(self, context: bpy.types.Context) -> set[str]:
        candidates = plane_edit.planes_in(context.scene)
        mask = plane_edit.coplanar_mask(selected_planes(context), candidates, self.max_angle,
                                        self.max_distance)
        return _select(self, candidates, mask)


class AIRPLANES_OT_select_similar(_SelectedPlanes, bpy.types.Operator):
    """Also select the planes of the same kind and a similar area as a selected one"""

    bl_idname = "airplanes.select_similar"
    bl_label = "Select Similar"

    area_tolerance: bpy.props.FloatProperty(
        name="Area Tolerance", default=0.25, min=0.0, soft_max=2.0, subtype="FACTOR",
        description="Largest area difference, as a fraction of the selected plane's area")

    def execute(self, context: bpy.types.Context) -> set[str]:
        candidates = plane_edit.planes_in(context.scene)
        mask = plane_edit.similar_mask(selected_planes(context), candidates, self.area_tolerance)
        return _select(self, candidates, mask)


def _select(op: bpy.types.Operator, candidates: list, mask) -> set[str]:
    chosen = [o for o, keep in zip(candidates, mask) if keep]
    for obj in chosen:
        obj.select_set(True)
    op.report({"INFO"}, f"{len(chosen)} plane(s) selected")
    return {"FINISHED"}


class AIRPLANES_OT_delete_small_planes(_SelectedPlanes, bpy.types.Operator):
    """Delete the selected planes whose area is under a threshold"""

    bl_idname = "airplanes.delete_small_planes"
    bl_label = "Delete Small Planes"

    min_area: bpy.props.FloatProperty(
        name="Min Area", default=0.1, min=0.0, soft_max=5.0, unit="AREA",
        description="Selected planes smaller than this (square metres) are deleted")

    def execute(self, context: bpy.types.Context) -> set[str]:
        removed = plane_edit.delete_small(selected_planes(context), self.min_area)
        self.report({"INFO"}, f"Deleted {removed} plane(s)")
        return {"FINISHED"}


class AIRPLANES_OT_recolor_planes(_SelectedPlanes, bpy.types.Operator):
    """Give the selected planes new distinct colours, or one colour"""

    bl_idname = "airplanes.recolor_planes"
    bl_label = "Recolour Planes"

    mode: bpy.props.EnumProperty(name="Mode", items=[
        ("DISTINCT", "Distinct", "A different colour per plane"),
        ("SINGLE", "Single", "The same colour for all")], default="DISTINCT")
    color: bpy.props.FloatVectorProperty(name="Colour", subtype="COLOR", size=3, min=0.0,
                                         max=1.0, default=(0.8, 0.8, 0.8))
    shift: bpy.props.IntProperty(name="Shift", default=1, min=0,
                                 description="Which set of distinct colours (change for others)")

    def execute(self, context: bpy.types.Context) -> set[str]:
        single = tuple(self.color) if self.mode == "SINGLE" else None
        plane_edit.recolor(selected_planes(context), single, self.shift)
        return {"FINISHED"}


class AIRPLANES_OT_simplify_planes(_SelectedPlanes, bpy.types.Operator):
    """Replace each selected plane's triangles by clean polygons (outline and holes) on the
    plane"""

    bl_idname = "airplanes.simplify_planes"
    bl_label = "Simplify Planes"

    tolerance: bpy.props.FloatProperty(
        name="Tolerance", default=0.02, min=0.0, soft_max=0.2, subtype="DISTANCE", unit="LENGTH",
        description="How far the simplified outline may stray from the mesh's border")

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            count = plane_cleanup.simplify_planes(selected_planes(context), self.tolerance)
        except plane_cleanup.PlaneCleanupError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Simplified {count} plane(s)")
        return {"FINISHED"}


class AIRPLANES_OT_close_gaps(bpy.types.Operator):
    """Extend neighbouring planes to the lines where they meet (selected planes, or all)"""

    bl_idname = "airplanes.close_gaps"
    bl_label = "Close Gaps"
    bl_options = {"REGISTER", "UNDO"}

    max_gap: bpy.props.FloatProperty(
        name="Max Gap", default=0.15, min=0.0, soft_max=1.0, subtype="DISTANCE", unit="LENGTH",
        description="Planes whose borders are farther apart than this are left alone")
    min_angle: bpy.props.FloatProperty(
        name="Min Angle", default=30.0, min=0.0, max=90.0,
        description="Planes meeting at a smaller angle (degrees) are not extended to each other")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode first")
            return False
        if len(selected_planes(context) or plane_edit.planes_in(context.scene)) < 2:
            cls.poll_message_set("Needs at least two AirPlanes planes")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        planes = selected_planes(context) or plane_edit.planes_in(context.scene)
        try:
            count = plane_cleanup.close_plane_gaps(planes, self.max_gap, self.min_angle)
        except plane_cleanup.PlaneCleanupError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Closed gaps between {count} plane(s)")
        return {"FINISHED"}


CLASSES = (AIRPLANES_OT_merge_planes, AIRPLANES_OT_split_plane, AIRPLANES_OT_refit_plane,
           AIRPLANES_OT_snap_to_plane, AIRPLANES_OT_select_coplanar, AIRPLANES_OT_select_similar,
           AIRPLANES_OT_delete_small_planes, AIRPLANES_OT_recolor_planes,
           AIRPLANES_OT_simplify_planes, AIRPLANES_OT_close_gaps)
