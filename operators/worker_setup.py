"""``airplanes.setup_worker``, ``airplanes.cancel_setup`` and ``airplanes.check_worker``.

Set Up Worker is modal with a UI (a timer follows the child processes, progress in the status
bar and the preferences, Esc or Cancel stops it and removes the half-made environment) and
blocking in background mode or from a script (``execute``). Check Worker likewise follows its
probe from a timer with a UI (importing torch takes seconds), and blocks without one.
"""

from __future__ import annotations

import bpy

from ..airplanes_blender import preferences as prefs
from ..airplanes_blender.job_runner import WorkerJob
from ..airplanes_blender.worker_setup import (
    SetupError,
    SetupJob,
    WorkerReport,
    check_report,
    folder_size,
    start_check,
)
from .job_timer import JobTimer


class AIRPLANES_OT_setup_worker(JobTimer, bpy.types.Operator):
    """Create the worker's Python environment in the extension's user folder and install torch,
    numpy, scikit-image, scipy and OpenCV into it (downloads; needs online access)"""

    bl_idname = "airplanes.setup_worker"
    bl_label = "Set Up Worker"
    bl_options = {"REGISTER"}

    _job: SetupJob | None = None

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if prefs.active_setup() is not None:
            cls.poll_message_set("A worker set-up is already running")
            return False
        return True

    def _start(self, context: bpy.types.Context) -> bool:
        try:
            self._job = prefs.start_setup(context)
        except SetupError as exc:
            self.report({"ERROR"}, f"AirPlanes: {exc}")
            return False
        return self._job.result is None or self._finish(context) == {"FINISHED"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        if not self._start(context):
            return {"CANCELLED"}
        self._job.run_to_end()
        return self._finish(context)

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        self.start_timer(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.job_tick(event):
            return {"PASS_THROUGH"}
        self._job.poll()
        if self._job.result is None:
            _status(context, f"AirPlanes set-up: {self._job.progress:.0%} {self._job.message}"
                             "    (Esc to cancel)")
            return {"RUNNING_MODAL"}
        self._stop(context)
        return self._finish(context)

    def cancel(self, context: bpy.types.Context) -> None:
        if self._job is not None:
            self._job.cancel()
        self._stop(context)

    def _stop(self, context: bpy.types.Context) -> None:
        self.stop_timer(context)
        _status(context, None)

    def _finish(self, context: bpy.types.Context) -> set[str]:
        result = self._job.result
        if result.status == "cancelled":
            self.report({"WARNING"}, "AirPlanes: worker set-up cancelled")
            return {"CANCELLED"}
        if not result.ok:
            self.report({"ERROR"}, f"AirPlanes: {result.message}")
            return {"CANCELLED"}
        size = folder_size(self._job.venv) / 2**30
        self.report({"INFO"}, f"AirPlanes: {result.message} ({size:.2f} GiB, "
                              f"{result.seconds:.0f} s)")
        report = prefs.check(context)
        for line in report.lines():
            self.report({"INFO"} if report.ok else {"WARNING"}, f"AirPlanes: {line}")
        return {"FINISHED"}


class AIRPLANES_OT_cancel_setup(bpy.types.Operator):
    """Stop the running worker set-up and remove what it had made"""

    bl_idname = "airplanes.cancel_setup"
    bl_label = "Cancel Set-Up"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return prefs.active_setup() is not None

    def execute(self, context: bpy.types.Context) -> set[str]:
        prefs.cancel_setup()
        return {"FINISHED"}


class AIRPLANES_OT_check_worker(JobTimer, bpy.types.Operator):
    """Run the worker's Python and report the versions of what it imports, its torch device
    and anything missing"""

    bl_idname = "airplanes.check_worker"
    bl_label = "Check Worker"
    bl_options = {"REGISTER"}

    _job: WorkerJob | None = None
    _python = ""

    def execute(self, context: bpy.types.Context) -> set[str]:
        return self._report(prefs.check(context))

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        # Importing torch takes seconds (about 20 on a loaded machine): follow it from a timer.
        if bpy.app.background or context.window is None:
            return self.execute(context)
        self._python = prefs.worker_python(context)[0]
        job = start_check(self._python)
        if isinstance(job, WorkerReport):
            return self._report(prefs.remember(self._python, job))
        self._job = job
        self.start_timer(context)
        _status(context, f"AirPlanes: checking the worker {self._python}    (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.job_tick(event):
            return {"PASS_THROUGH"}
        self._job.poll()
        if self._job.result is None:
            return {"RUNNING_MODAL"}
        self.cancel(context)
        return self._report(prefs.remember(self._python, check_report(self._job,
                                                                      self._python)))

    def cancel(self, context: bpy.types.Context) -> None:
        if self._job is not None and self._job.running:
            self._job.cancel()
        self.stop_timer(context)
        _status(context, None)

    def _report(self, report: WorkerReport) -> set[str]:
        for line in report.lines():
            self.report({"INFO"} if report.ok else {"ERROR"}, f"AirPlanes: {line}")
        return {"FINISHED"} if report.ok else {"CANCELLED"}


def _status(context: bpy.types.Context, text: str | None) -> None:
    if context.workspace is not None:
        context.workspace.status_text_set(text)
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in {"PREFERENCES", "STATUSBAR"}:
                area.tag_redraw()


CLASSES = (AIRPLANES_OT_setup_worker, AIRPLANES_OT_cancel_setup, AIRPLANES_OT_check_worker)
