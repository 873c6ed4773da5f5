"""One reconstruction at a time: start the worker for a scene's settings, follow it, record how it
ended in the scene's settings. The operators in ``operators/`` drive this, modal or blocking."""

from __future__ import annotations

import atexit
import os
import tempfile
from pathlib import Path

import bpy

from ..core.results.writer import clean_after_kill
from . import ADDON_ID
from .job_runner import JobResult, WorkerJob, WorkerMessage
from .live_update import LivePlanes
from .preferences import worker_python
from .properties import AirPlanesSettings
from .result_data import ResultError
from .worker import extension_root, reconstruct_command, worker_env

_active: WorkerJob | None = None  # the running job, shared by the panel and the cancel operator
_live: LivePlanes | None = None  # the running online job's live planes (live_update.py)
_other: list[WorkerJob] = []  # other running worker jobs (Import Posed Capture's reading)


class ReconstructionError(RuntimeError):
    """The reconstruction cannot start (bad capture path, one already running...)."""


def active_job() -> WorkerJob | None:
    """The job that is running now, if any."""
    return _active if _active is not None and _active.running else None


def register_job(job: WorkerJob) -> None:
    """Follow another worker job (a capture being read) so that Cancel and quitting stop it."""
    _other.append(job)


def forget_job(job: WorkerJob | None) -> None:
    if job in _other:
        _other.remove(job)


def other_jobs() -> list[WorkerJob]:
    """The running jobs registered with :func:`register_job`."""
    return [job for job in _other if job.running]


def default_output_dir(capture: Path) -> Path:
    """``<extension user folder>/results/<capture name>``; a temp folder when not an extension.
    A JSON capture file is named after its folder."""
    try:
        base = Path(bpy.utils.extension_path_user(ADDON_ID, path="results", create=True))
    except ValueError:  # loaded as a legacy add-on: there is no extension user folder
        base = Path(tempfile.gettempdir()) / "airplanes-results"
    name = capture.parent.name if capture.is_file() else capture.name
    return base / (name or "capture")


def resolve_paths(settings: AirPlanesSettings, capture: str = "", output: str = ""
                  ) -> tuple[Path, Path]:
    """The capture folder and the output folder, from operator arguments or the settings."""
    capture_str = bpy.path.abspath(capture or settings.capture_path).strip()
    if not capture_str:
        raise ReconstructionError("no capture set: choose the capture folder in the panel")
    capture_path = Path(capture_str).expanduser().resolve()
    # A folder, or a capture file (transforms.json, capture.json, .r3d...): the worker reads
    # both, and says what it looked for when it is neither.
    if not capture_path.exists():
        raise ReconstructionError(f"capture folder not found: {capture_path}")
    output_str = bpy.path.abspath(output or settings.output_dir).strip()
    if not output_str:
        return capture_path, default_output_dir(capture_path)
    out = Path(output_str).expanduser().resolve()
    return capture_path, out


def start(context: bpy.types.Context, settings: AirPlanesSettings, capture: Path, out: Path
          ) -> WorkerJob:
    """Start the worker on ``capture`` writing into ``out``; ReconstructionError if it can't."""
    global _active, _live
    if active_job() is not None:
        raise ReconstructionError("a reconstruction is already running")
    python, _source = worker_python(context)
    argv = reconstruct_command(python, capture, out, settings.config())
    job = WorkerJob(argv, cwd=extension_root(), env=worker_env())
    try:
        job.start()
    except Exception as exc:
        raise ReconstructionError(str(exc)) from exc
    _active = job
    _live = LivePlanes(context.scene) if settings.config().online else None
    settings.status, settings.progress = "RUNNING", 0.0
    settings.stage, settings.message = "starting", ""
    settings.result_dir = str(out)
    return job


def follow(settings: AirPlanesSettings, job: WorkerJob, messages: list[WorkerMessage]) -> None:
    """Copy the job's latest progress into the settings (the panel draws from them)."""
    if messages:
        settings.progress, settings.stage, settings.message = job.progress, job.stage, job.message
    partials = [m.data["partial"] for m in messages if isinstance(m.data.get("partial"), dict)]
    if partials and _live is not None and job is _active:
        try:  # only the newest matters; an older folder may already be gone
            _live.apply(str(partials[-1].get("out", "")))
        except ResultError as exc:
            print(f"AirPlanes: live update skipped: {exc}")


def cancel_active() -> bool:
    """Cancel the running jobs (kills their process groups); False when none was running."""
    jobs = [job for job in [active_job(), *other_jobs()] if job is not None]
    for job in jobs:
        job.cancel()
    return bool(jobs)


# Blender cancels modal operators when it quits; a script that exits while a job runs must not
# leave the worker behind either.
atexit.register(cancel_active)


def run_blocking(settings: AirPlanesSettings, job: WorkerJob) -> JobResult:
    """Wait for ``job``, printing its progress (background mode); Ctrl-C cancels the worker."""
    def show(msg: WorkerMessage) -> None:
        follow(settings, job, [msg])
        if msg.type == "progress":
            print(f"AirPlanes: {msg.progress:4.0%} {msg.stage}: {msg.message}", flush=True)

    try:
        return job.run_to_end(on_message=show)
    except KeyboardInterrupt:
        job.cancel()
        raise


def finish(settings: AirPlanesSettings, job: WorkerJob) -> JobResult:
    """Record how ``job`` ended in the settings and forget it as the active job (and its live
    planes: the final import, or nothing on failure, takes their place)."""
    global _active, _live
    result = job.result
    assert result is not None, "finish() before the job ended"
    if _active is job:
        _active = None
        if _live is not None:
            _live.discard()
            _live = None
    if result.ok:
        settings.status, settings.progress, settings.message = "DONE", 1.0, ""
    else:
        settings.status = "CANCELLED" if result.status == "cancelled" else "FAILED"
        settings.message = result.message
        settings.summary = ""
        remove_staging(settings.result_dir)
    return result


def remove_staging(out_dir: str) -> None:
    """Repair what a killed worker left of ``out_dir`` (its staging folder beside it, entries it
    had moved): the worker cleans up on failure or SIGTERM, one killed outright (SIGKILL after
    the grace period, a crash) cannot, and its half-written files must not linger."""
    if out_dir and os.path.isdir(os.path.dirname(os.path.abspath(out_dir))):
        clean_after_kill(out_dir)


def summary_text(result: JobResult, planes: int) -> str:
    """One line for the panel: planes, keyframes, wall time, warnings."""
    parts = [f"{planes} plane{'s' if planes != 1 else ''}"]
    keyframes = result.summary.get("keyframes")
    if isinstance(keyframes, int):
        parts.append(f"{keyframes} keyframes")
    parts.append(f"{result.seconds:.1f} s")
    warnings = result.summary.get("warnings") or []
    if isinstance(warnings, list) and warnings:
        parts.append("; ".join(str(w) for w in warnings))
    return ", ".join(parts)
