"""The extension's preferences: which Python runs the worker (see ``worker.py`` for the order),
the *Set Up Worker* button that makes one (``worker_setup.py``) and *Check Worker*, which says
what the worker has and what it lacks."""

from __future__ import annotations

import sys
from pathlib import Path

import bpy

from . import ADDON_ID
from .worker import ENV_PYTHON, extension_root, resolve_python
from .worker_setup import (
    CPU_TORCH_INDEX,
    VENV_NAME,
    SetupError,
    SetupJob,
    WorkerReport,
    check_worker,
    venv_python,
    worker_requirements,
)

_setup: SetupJob | None = None  # the running (or last) set-up, shared by the operators and draw
_reports: dict[str, WorkerReport] = {}  # the last Check Worker report, per interpreter


class AirPlanesPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    python_path: bpy.props.StringProperty(
        name="Worker Python",
        description=("Python interpreter that runs the reconstruction worker (needs torch, numpy, "
                     "scikit-image, scipy, OpenCV). Empty: the environment Set Up Worker made, "
                     f"else the repository's .venv next to the extension, else ${ENV_PYTHON}, "
                     "else Blender's own Python"),
        subtype="FILE_PATH",
        default="",
    )
    base_python: bpy.props.StringProperty(
        name="Base Python",
        description=("Python that Set Up Worker makes the environment with (3.10 or newer, with "
                     "venv). Empty: Blender's own bundled Python"),
        subtype="FILE_PATH",
        default="",
    )
    torch_build: bpy.props.EnumProperty(
        name="Torch Build",
        description="Which torch wheels Set Up Worker installs",
        items=[("DEFAULT", "Default", "torch from the default package index (on Linux it "
                                      "brings the CUDA libraries, several GB)"),
               ("CPU", "CPU Only", "torch from the CPU-only wheel index below (no CUDA "
                                   "libraries: much smaller; the worker then runs on the CPU)")],
        default="DEFAULT",
    )
    torch_index_url: bpy.props.StringProperty(
        name="CPU Wheel Index",
        description="Package index that the CPU-only torch build is installed from",
        default=CPU_TORCH_INDEX,
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "python_path")
        python, source = worker_python(context)
        col = layout.column(align=True)
        col.label(text=f"In use: {python} ({source})")
        col.label(text=f"Worker folder: {extension_root()}")
        box = layout.box()
        box.label(text="Worker Environment", icon="CONSOLE")
        box.prop(self, "base_python")
        row = box.row()
        row.prop(self, "torch_build", expand=True)
        if self.torch_build == "CPU":
            box.prop(self, "torch_index_url")
        job = active_setup()
        row = box.row()
        if job is not None:
            row.label(text=f"{job.progress:.0%} {job.message}")
            row.operator("airplanes.cancel_setup", icon="CANCEL")
        else:
            row.operator("airplanes.setup_worker", icon="IMPORT")
            row.operator("airplanes.check_worker", icon="CHECKMARK")
            if not bpy.app.online_access:
                box.label(text="Set Up Worker downloads packages: allow online access in "
                               "Preferences > System > Network", icon="INFO")
        for line in status_lines(python, source):
            box.label(text=line)


def preferences(context: bpy.types.Context | None = None) -> AirPlanesPreferences | None:
    """This extension's preferences, or None when it is not enabled as an add-on."""
    addon = (context or bpy.context).preferences.addons.get(ADDON_ID)
    return None if addon is None else addon.preferences


def created_venv(create: bool = False) -> Path | None:
    """Where Set Up Worker puts the environment (the extension's user folder); None when the
    extension was loaded as a legacy add-on, which has no user folder."""
    try:
        return Path(bpy.utils.extension_path_user(ADDON_ID, create=create)) / VENV_NAME
    except ValueError:
        return None


def worker_python(context: bpy.types.Context | None = None) -> tuple[str, str]:
    """``(interpreter, where it came from)`` for the worker, preferences first."""
    prefs = preferences(context)
    configured = prefs.python_path.strip() if prefs is not None else ""
    venv = created_venv()
    return resolve_python(bpy.path.abspath(configured) if configured else "",
                          venv_python(venv) if venv is not None else None)


def status_lines(python: str, source: str) -> list[str]:
    """What the preferences say about the worker: the last check, or what is missing, then how
    the last set-up failed if it did."""
    report = _reports.get(python)
    if report is not None:
        lines = report.lines()
    elif not Path(python).exists():
        lines = [f"Worker Python not found: {python}: press Set Up Worker or choose one"]
    elif source == "Blender's Python":
        lines = ["No worker environment yet: Blender's own Python lacks torch, scikit-image "
                 "and OpenCV; press Set Up Worker"]
    else:
        lines = ["Press Check Worker to see what the worker has"]
    job = _setup
    if job is not None and job.result is not None and not job.result.ok:
        lines.append(f"Last set-up: {job.result.message[:200]}")
    return lines


# -- set-up and check, for the operators (operators/worker_setup.py) -------------------------

def active_setup() -> SetupJob | None:
    """The set-up that is running now, if any."""
    return _setup if _setup is not None and _setup.running else None


def new_setup(context: bpy.types.Context | None = None) -> SetupJob:
    """A set-up job from the preferences (not started); SetupError when it cannot run."""
    prefs = preferences(context)
    if prefs is None:
        raise SetupError("the AirPlanes extension is not enabled")
    if active_setup() is not None:
        raise SetupError("a worker set-up is already running")
    if not bpy.app.online_access:
        raise SetupError("Set Up Worker downloads torch and the worker's other packages: allow "
                         "online access in Preferences > System > Network, then try again")
    venv = created_venv(create=True)
    if venv is None:
        raise SetupError("not installed as an extension: there is no user folder for the "
                         "worker's environment; set Worker Python instead")
    base = bpy.path.abspath(prefs.base_python.strip()) if prefs.base_python.strip() else ""
    base = base or sys.executable
    if not Path(base).is_file():
        raise SetupError(f"Base Python not found: {base}")
    index = prefs.torch_index_url.strip() if prefs.torch_build == "CPU" else ""
    if prefs.torch_build == "CPU" and not index:
        raise SetupError("CPU Only is chosen but the CPU Wheel Index is empty")
    return SetupJob(base, venv, worker_requirements(), torch_index=index)


def start_setup(context: bpy.types.Context | None = None) -> SetupJob:
    """Start a set-up (:func:`new_setup`) and make it the active one."""
    global _setup
    job = new_setup(context)
    _reports.clear()  # the environment is about to change
    _setup = job.start()
    return job


def cancel_setup() -> bool:
    """Cancel the running set-up; False when none was running."""
    job = active_setup()
    if job is None:
        return False
    job.cancel()
    return True


def check(context: bpy.types.Context | None = None) -> WorkerReport:
    """Run the worker's probe with the interpreter in use (blocking) and remember its report."""
    python, _source = worker_python(context)
    return remember(python, check_worker(python))


def remember(python: str, report: WorkerReport) -> WorkerReport:
    """Keep ``report`` as the last word on ``python`` (the preferences draw it)."""
    _reports[python] = report
    return report


def register() -> None:
    bpy.utils.register_class(AirPlanesPreferences)


def unregister() -> None:
    cancel_setup()
    bpy.utils.unregister_class(AirPlanesPreferences)
