"""The modal loop the long-running operators share: a window timer ticks while a background job
runs, Esc cancels the job, every other event passes through so Blender stays usable."""

from __future__ import annotations

import bpy

TIMER_S = 0.2


class JobTimer:
    """Mixin for operators that watch ``self._job`` (a WorkerJob) from a modal timer."""

    _timer = None
    _job = None

    def start_timer(self, context: bpy.types.Context) -> None:
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_S, window=context.window)
        wm.modal_handler_add(self)

    def stop_timer(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None

    def job_tick(self, event: bpy.types.Event) -> bool:
        """Whether to poll the job now: on a timer tick, or on Esc (which cancels it first)."""
        if event.type == "ESC" and event.value == "PRESS":
            self._job.cancel()
            return True
        return event.type == "TIMER"
