"""The worker's environment, made from Blender: a venv with only the worker's requirements (no bpy).

``Set Up Worker`` in the preferences runs these steps as child processes, one after the other,
each followed without blocking Blender (:class:`SetupJob`, on top of ``job_runner.WorkerJob``):

1. ``BASE -m venv DIR.partial``, where BASE is Blender's own bundled Python (``sys.executable``
   inside Blender: it has ``venv`` and ``ensurepip``) or one the artist points at;
2. with a torch index URL (the CPU-only wheel index), ``pip install torch --index-url URL``;
3. ``pip install`` the lines of ``requirements-worker.txt`` (shipped in the extension zip);
4. rename ``DIR.partial`` to ``DIR`` (removing an older ``DIR``): a cancelled or failed set-up
   leaves no half-made environment that the worker would then pick up.

``check_worker`` runs a short probe in the worker's interpreter, from the extension's folder (as
the worker runs): the versions of what it imports, the torch device, and what is missing.

This module does not import ``bpy``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from .job_runner import WorkerJob, WorkerStartError
from .worker import extension_root, worker_env

VENV_NAME = "worker-venv"
REQUIREMENTS_FILE = "requirements-worker.txt"
CPU_TORCH_INDEX = "https://download.pytorch.org/whl/cpu"
PARTIAL_SUFFIX = ".partial"
CHECK_TIMEOUT_S = 120.0
# What the worker imports: (name shown, module imported).
WORKER_MODULES = (("torch", "torch"), ("numpy", "numpy"), ("scikit-image", "skimage"),
                  ("scipy", "scipy"), ("opencv", "cv2"))


class SetupError(RuntimeError):
    """The set-up cannot start (offline, no base Python, one already running...)."""


def venv_python(venv: str | os.PathLike) -> Path:
    """The interpreter inside the venv ``venv``."""
    venv = Path(venv)
    if os.name == "nt":
        return venv / "Scripts" / "python.exe"
    return venv / "bin" / "python"


def worker_requirements(root: Path | None = None) -> list[str]:
    """The requirement lines of ``requirements-worker.txt`` in the extension's folder."""
    path = (root or extension_root()) / REQUIREMENTS_FILE
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise SetupError(f"{path}: the worker's requirements are missing ({exc})") from exc
    return [spec for line in lines if (spec := line.split("#")[0].strip())]


def _name(requirement: str) -> str:
    return re.split(r"[<>=!~;\[ ]", requirement, maxsplit=1)[0].strip().lower()


@dataclass(frozen=True)
class Step:
    """One child process of the set-up: what it is called, its argument list, its share of the
    progress bar (torch's download dominates)."""

    label: str
    argv: list[str]
    weight: float = 1.0


def pip_argv(python: str | os.PathLike, requirements: list[str], index_url: str = "") -> list[str]:
    """``python -m pip install ...`` for ``requirements``, from ``index_url`` when given."""
    argv = [str(python), "-m", "pip", "install", "--disable-pip-version-check",
            "--no-input", "--progress-bar", "off"]
    if index_url:
        argv += ["--index-url", index_url]
    return argv + list(requirements)


def setup_steps(base_python: str, venv: str | os.PathLike, requirements: list[str],
                torch_index: str = "") -> list[Step]:
    """The child processes that build the venv ``venv`` with ``requirements``: torch alone from
    ``torch_index`` first when one is given, then every requirement from the default index."""
    python = venv_python(venv)
    steps = [Step("creating the environment", [str(base_python), "-m", "venv", str(venv)], 1.0)]
    if torch_index.strip():
        torch = [r for r in requirements if _name(r) == "torch"] or ["torch"]
        steps.append(Step("installing torch", pip_argv(python, torch, torch_index.strip()), 8.0))
    steps.append(Step("installing the worker's packages", pip_argv(python, requirements), 10.0))
    return steps


@dataclass
class SetupResult:
    """How a set-up ended: ``status`` is ``"done"``, ``"error"`` or ``"cancelled"``."""

    status: str
    message: str
    seconds: float = 0.0
    python: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "done"


class SetupJob:
    """Build a venv at ``venv`` step by step; ``poll()`` advances, ``cancel()`` stops and cleans.

    The steps work in ``venv + ".partial"``; only a finished environment takes the name ``venv``.
    """

    def __init__(self, base_python: str, venv: str | os.PathLike, requirements: list[str],
                 torch_index: str = ""):
        self.venv = Path(venv)
        self.partial = self.venv.with_name(self.venv.name + PARTIAL_SUFFIX)
        self.steps = setup_steps(base_python, self.partial, requirements, torch_index)
        self.index = -1
        self.message = ""
        self.result: SetupResult | None = None
        self.seconds = 0.0
        self._job: WorkerJob | None = None

    @property
    def running(self) -> bool:
        return self.index >= 0 and self.result is None

    @property
    def step(self) -> Step | None:
        return self.steps[self.index] if 0 <= self.index < len(self.steps) else None

    @property
    def progress(self) -> float:
        """Finished steps' share of the whole (a step counts once it has ended)."""
        done = sum(s.weight for s in self.steps[:max(self.index, 0)])
        return done / sum(s.weight for s in self.steps)

    def start(self) -> "SetupJob":
        if self.index >= 0:
            raise RuntimeError("set-up already started")
        shutil.rmtree(self.partial, ignore_errors=True)  # left by a crash of an earlier run
        self.index = 0
        self._start_step()
        return self

    def _start_step(self) -> None:
        step = self.steps[self.index]
        self.message = step.label
        env = worker_env()
        env.pop("PYTHONPATH", None)  # Blender's own site-packages must not leak into the venv
        env.pop("VIRTUAL_ENV", None)
        self._job = WorkerJob(step.argv, cwd=self.venv.parent, env=env)
        try:
            self._job.start()
        except WorkerStartError as exc:
            self._end("error", f"{step.label}: {exc}")

    def poll(self, timeout: float = 0.0) -> None:
        """Follow the running step; start the next one, or finish, when it has ended."""
        if not self.running or self._job is None:
            return
        self._job.poll(timeout)
        line = self._job.last_output
        if line:
            self.message = f"{self.step.label}: {line.strip()[:120]}"
        ended = self._job.result
        if ended is None:
            return
        self.seconds += ended.seconds
        if ended.status == "cancelled":
            self._end("cancelled", "set-up cancelled")
        elif ended.returncode != 0:
            detail = self._job.stderr_tail(lines=4) or self._job.last_output
            self._end("error", f"{self.step.label} failed (exit status {ended.returncode})"
                               + (f": {detail}" if detail else ""))
        elif self.index + 1 < len(self.steps):
            self.index += 1
            self._start_step()
        else:
            self._commit()

    def _commit(self) -> None:
        try:
            if self.venv.exists():
                shutil.rmtree(self.venv)
            os.replace(self.partial, self.venv)
        except OSError as exc:
            self._end("error", f"could not move the environment into {self.venv}: {exc}")
            return
        self.index = len(self.steps)
        self.result = SetupResult("done", f"worker environment ready in {self.venv}",
                                  self.seconds, str(venv_python(self.venv)))

    def _end(self, status: str, message: str) -> None:
        self.result = SetupResult(status, message, self.seconds)
        self.message = message
        shutil.rmtree(self.partial, ignore_errors=True)

    def cancel(self) -> None:
        """Stop the running step's process group and remove the half-made environment."""
        if not self.running:
            return
        if self._job is not None and self._job.running:
            self._job.cancel()
        self.poll()
        if self.result is None:
            self._end("cancelled", "set-up cancelled")

    def run_to_end(self) -> SetupResult:
        """Blocking use (background mode, scripts): start if needed and wait."""
        if self.index < 0:
            self.start()
        try:
            while self.result is None:
                self.poll(timeout=0.2)
        except KeyboardInterrupt:
            self.cancel()
            raise
        return self.result


# -- checking a worker ------------------------------------------------------------------------

_PROBE = """
import importlib, json, platform, sys
report = {"python": platform.python_version(), "executable": sys.executable, "versions": {},
          "missing": [], "problems": []}
for name, module in %(modules)r:
    try:
        report["versions"][name] = str(importlib.import_module(module).__version__)
    except Exception as exc:
        report["missing"].append(name)
        report["problems"].append("%%s: %%s: %%s" %% (name, type(exc).__name__, exc))
try:
    import core
    report["versions"]["core"] = core.__version__
    if not report["missing"]:
        from core.runtime import resolve_device
        report["device"] = resolve_device("auto")
        if report["device"] == "cuda":
            import torch
            report["device"] += " (" + torch.cuda.get_device_name(0) + ")"
except Exception as exc:
    report["problems"].append("core: %%s: %%s" %% (type(exc).__name__, exc))
print(json.dumps(report))
""" % {"modules": WORKER_MODULES}


@dataclass
class WorkerReport:
    """What ``check_worker`` found: ``ok`` when everything the worker imports is there."""

    python: str
    ok: bool
    versions: dict = field(default_factory=dict)
    device: str = ""
    missing: list = field(default_factory=list)
    problems: list = field(default_factory=list)

    def lines(self) -> list[str]:
        """The report as short lines for the preferences and the operator's report."""
        if self.ok:
            versions = ", ".join(f"{k} {v}" for k, v in self.versions.items())
            return [f"Worker OK on {self.device}: {versions}"]
        out = [f"Worker cannot run with {self.python}"]
        if self.missing:
            out.append(f"Missing: {', '.join(self.missing)} (press Set Up Worker)")
        return out + [p[:200] for p in self.problems if not self.missing or "core" in p[:6]]


def probe_argv(python: str) -> list[str]:
    """The probe's argument list: the worker's interpreter with the probe's source."""
    return [str(python), "-c", _PROBE]


def start_check(python: str) -> WorkerJob | WorkerReport:
    """Start the probe with ``python`` from the extension's folder, as a job to follow; a
    report at once when it cannot start (no such interpreter)."""
    if not python or not (os.path.isfile(python) or shutil.which(python)):
        return WorkerReport(python, False, problems=[f"Worker Python not found: {python}"],
                            missing=[name for name, _ in WORKER_MODULES])
    job = WorkerJob(probe_argv(python), cwd=extension_root(), env=worker_env())
    try:
        return job.start()
    except WorkerStartError as exc:
        return WorkerReport(python, False, problems=[f"could not run {python}: {exc}"])


def check_report(job: WorkerJob, python: str) -> WorkerReport:
    """The report of an ended probe ``job``."""
    result = job.result
    assert result is not None, "check_report() before the probe ended"
    if result.status == "cancelled":
        return WorkerReport(python, False, problems=["check cancelled"])
    try:
        data = json.loads(job.last_output)
    except ValueError:
        tail = (job.stderr_tail(lines=3) or job.last_output).splitlines()
        return WorkerReport(python, False, problems=[f"{python} did not run the check "
                                                     f"(exit status {result.returncode})", *tail])
    ok = not data["missing"] and not data["problems"] and bool(data.get("device"))
    return WorkerReport(python, ok, data["versions"], data.get("device", ""), data["missing"],
                        data["problems"])


def check_worker(python: str, timeout: float = CHECK_TIMEOUT_S) -> WorkerReport:
    """Run the probe with ``python`` and wait for its report (background mode, scripts)."""
    job = start_check(python)
    if isinstance(job, WorkerReport):
        return job
    job.run_to_end(timeout=timeout)
    if job.result.status == "error" and job.result.returncode is not None \
            and job.result.returncode < 0:
        return WorkerReport(python, False, problems=[job.result.message])
    return check_report(job, python)


def folder_size(path: str | os.PathLike) -> int:
    """Bytes of the files under ``path`` (symbolic links not followed)."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:
                pass
    return total
