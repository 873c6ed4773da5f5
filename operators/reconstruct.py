"""``airplanes.reconstruct`` and ``airplanes.cancel``.

With a UI the reconstruction is modal: a window-manager timer polls the worker, progress goes to
the status bar and the panel, Esc cancels. In background mode (``blender -b``, the bpy module) or
when called from a script (``execute``) it runs blocking. On success it brings the capture's
imported cameras to the run's Scale and Up and calls ``airplanes.import_result``; the whole is
one undo step (this operator's). On failure or cancel it reports the worker's message and the
scene keeps what it had.
"""

from __future__ import annotations

from pathlib import Path

import bpy

from ..airplanes_blender import cameras, reconstruction
from ..airplanes_blender.job_runner import JobResult, WorkerJob
from ..airplanes_blender.properties import settings as scene_settings
from .job_timer import JobTimer


class AIRPLANES_OT_reconstruct(JobTimer, bpy.types.Operator):
    """Reconstruct planes from the capture in a separate worker process and import them"""

    bl_idname = "airplanes.reconstruct"
    bl_label = "Reconstruct"
    # One undo step: the planes' import and the cameras' match. No REGISTER: its redo panel
    # would run the whole reconstruction again on every change.
    bl_options = {"UNDO"}

    capture: bpy.props.StringProperty(
        name="Capture", subtype="DIR_PATH", options={"SKIP_SAVE"},
        description="Capture folder (default: the scene's AirPlanes capture)")
    output_dir: bpy.props.StringProperty(
        name="Output", subtype="DIR_PATH", options={"SKIP_SAVE"},
        description="Result folder (default: the scene's AirPlanes output)")

    _job: WorkerJob | None = None
    _capture: Path | None = None
    _out: Path | None = None
    _scene_name = ""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if reconstruction.active_job() is not None:
            cls.poll_message_set("A reconstruction is already running")
            return False
        return context.scene is not None

    def _start(self, context: bpy.types.Context) -> bool:
        settings = scene_settings(context)
        try:
            self._capture, self._out = reconstruction.resolve_paths(settings, self.capture,
                                                                    self.output_dir)
            self._job = reconstruction.start(context, settings, self._capture, self._out)
        except reconstruction.ReconstructionError as exc:
            self.report({"ERROR"}, str(exc))
            return False
        self._scene_name = context.scene.name
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        if not self._start(context):
            return {"CANCELLED"}
        settings = scene_settings(context)
        reconstruction.run_blocking(settings, self._job)
        return self._finish(context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        self.start_timer(context)
        self._show_status(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.job_tick(event):
            return {"PASS_THROUGH"}  # Blender stays usable while the worker runs
        messages = self._job.poll()
        settings = self._settings()
        if settings is not None:
            reconstruction.follow(settings, self._job, messages)
        if self._job.result is None:
            self._show_status(context)
            return {"RUNNING_MODAL"}
        self._stop_modal(context)
        return self._finish(context)

    def cancel(self, context: bpy.types.Context) -> None:
        # Blender ends modal operators itself on file load or window close: stop the worker too.
        if self._job is not None:
            self._job.cancel()
            settings = self._settings()
            if settings is not None:
                reconstruction.finish(settings, self._job)
        self._stop_modal(context)

    # -- helpers --------------------------------------------------------------------------------

    def _settings(self):
        scene = bpy.data.scenes.get(self._scene_name)
        return None if scene is None else scene.airplanes

    def _show_status(self, context: bpy.types.Context) -> None:
        job = self._job
        text = f"AirPlanes: {job.progress:.0%} {job.stage or 'starting'}"
        if job.message and job.message != job.stage:
            text += f" - {job.message}"
        if context.workspace is not None:
            context.workspace.status_text_set(text + "    (Esc to cancel)")
        _redraw_panels(context)

    def _stop_modal(self, context: bpy.types.Context) -> None:
        self.stop_timer(context)
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        _redraw_panels(context)

    def _finish(self, context: bpy.types.Context) -> set[str]:
        settings = self._settings() or scene_settings(context)
        result: JobResult = reconstruction.finish(settings, self._job)
        if result.status == "cancelled":
            self.report({"WARNING"}, "AirPlanes: reconstruction cancelled")
            return {"CANCELLED"}
        if not result.ok:
            if result.stderr_tail:
                print(f"AirPlanes worker stderr:\n{result.stderr_tail}")
            hint = (" (the worker's Python lacks a package: press Set Up Worker or Check Worker "
                    "in the AirPlanes preferences)" if "No module named" in result.message
                    else "")
            self.report({"ERROR"}, f"AirPlanes: {result.message}{hint}")
            return {"CANCELLED"}
        before = set(bpy.data.objects)
        try:
            bpy.ops.airplanes.import_result(directory=str(self._out))
        except RuntimeError as exc:  # the import reported an error: the scene is unchanged
            settings.status, settings.message = "FAILED", str(exc).strip()
            self.report({"ERROR"}, f"AirPlanes: import failed: {str(exc).strip()}")
            return {"CANCELLED"}
        config = settings.config()  # the planes joined the cameras' frame: bring those along
        cameras.match_reconstruction(self._capture, config.scale, config.up)
        planes = sum(o.get("airplanes_planes", 1) for o in set(bpy.data.objects) - before
                     if o.type == "MESH")  # a one-mesh import holds them all
        settings.summary = reconstruction.summary_text(result, planes)
        self.report({"INFO"}, f"AirPlanes: {settings.summary}")
        return {"FINISHED"}


class AIRPLANES_OT_cancel(bpy.types.Operator):
    """Stop the running reconstruction (or capture import) and its worker processes"""

    bl_idname = "airplanes.cancel"
    bl_label = "Cancel Reconstruction"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if reconstruction.active_job() is None and not reconstruction.other_jobs():
            cls.poll_message_set("No reconstruction or capture import is running")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        reconstruction.cancel_active()  # the modal operator sees the end on its next tick
        return {"FINISHED"}


def _redraw_panels(context: bpy.types.Context) -> None:
    screen = context.screen
    for area in screen.areas if screen is not None else ():
        if area.type in {"VIEW_3D", "STATUSBAR"}:
            area.tag_redraw()
