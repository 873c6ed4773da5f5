"""One capture of a batch: a worker subprocess in its own process group, watched to the end.

The same function runs in a thread of the local pool and inside a Ray task, so a capture behaves
the same on one machine and on a cluster: a timeout or a cancel stops its whole process group
(SIGTERM, which the worker turns into a clean abort, then SIGKILL after a grace period), and the
outcome carries the worker's last ``error`` line (core/progress.py) or why it died.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

GRACE_SECONDS = 10.0  # between SIGTERM and SIGKILL
POLL_SECONDS = 0.1


@dataclass
class Outcome:
    """What became of one capture (a row of batch.json)."""

    capture: str
    name: str
    out: str
    status: str  # "done", "failed" or "skipped"
    planes: int | None = None
    area: float | None = None  # m2, all planes together
    seconds: float | None = None
    peak_memory: int | None = None  # bytes, the worker's maximum resident set
    estimated_memory: int | None = None
    error: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def repo_root() -> Path:
    """The folder that holds the ``core`` package (the worker's working directory)."""
    return Path(__file__).resolve().parents[2]


def worker_argv(capture: Path, out: Path, config_argv: list[str],
                python: str | None = None) -> list[str]:
    return [python or sys.executable, "-m", "core", "reconstruct", str(capture), "--out",
            str(out), *config_argv]


def worker_env(threads: int) -> dict[str, str]:
    """The environment of a worker: this one, with ``core`` importable and ``threads`` CPU
    threads for torch and OpenMP (two workers on two cores must not each take both)."""
    env = dict(os.environ)
    root = str(repo_root())
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[key] = str(max(1, int(threads)))
    return env


def result_summary(out: Path) -> tuple[int | None, float | None]:
    """(planes, total area in m2) of a result folder's planes.json, or (None, None)."""
    try:
        planes = json.loads((out / "planes.json").read_text(encoding="utf-8"))["planes"]
        return len(planes), float(sum(p["area"] for p in planes))
    except (OSError, ValueError, KeyError, TypeError):
        return None, None


class _Lines:
    """Reads the worker's stdout in a thread: the last progress, error and done lines."""

    def __init__(self, stream, on_progress=None):
        self.last: dict = {}
        self.error: str | None = None
        self.done = False
        self._on_progress = on_progress
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            if not isinstance(obj, dict):
                continue
            kind = obj.get("type")
            if kind == "progress":
                self.last = obj
                if self._on_progress:
                    self._on_progress(obj)
            elif kind == "error":
                self.error = str(obj.get("message", ""))
            elif kind == "done":
                self.done = True

    def join(self) -> None:
        self._thread.join(timeout=5)


def _reap(pid: int, block: bool):
    """(exit code, max RSS bytes) of child ``pid`` once it has exited, else None."""
    got, status, usage = os.wait4(pid, 0 if block else os.WNOHANG)
    if got == 0:
        return None
    return os.waitstatus_to_exitcode(status), usage.ru_maxrss * 1024


def _stop_group(proc: subprocess.Popen):
    """SIGTERM the worker's process group, SIGKILL it after the grace period; reap it."""
    for sig, wait in ((signal.SIGTERM, GRACE_SECONDS), (signal.SIGKILL, None)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + (wait or 0)
        while True:
            reaped = _reap(proc.pid, block=wait is None)
            if reaped or time.monotonic() > deadline:
                break
            time.sleep(POLL_SECONDS)
        if reaped:
            return reaped, sig
    return None, signal.SIGKILL


def _staging(out: Path) -> list[Path]:
    """Staging folders of a result writer for ``out``: hidden ``.staging*`` inside it, or
    ``.<name>.staging*`` beside it."""
    inside = list(out.glob(".staging*")) if out.is_dir() else []
    beside = list(out.parent.glob(f".{out.name}.staging*")) if out.parent.is_dir() else []
    return inside + beside


def _remove_new_staging(out: Path, before: set[Path]) -> None:
    """Staging folders a killed worker left (not those that were there before it started)."""
    for p in _staging(out):
        if p not in before:
            shutil.rmtree(p, ignore_errors=True)


def run_job(capture: Path, name: str, out: Path, config_argv: list[str], *,
            timeout: float | None = None, threads: int = 1, python: str | None = None,
            cancel: threading.Event | None = None, on_progress=None,
            estimate: int | None = None) -> Outcome:
    """Reconstruct ``capture`` into ``out`` in a worker subprocess; never raises for what the
    worker does (crash, bad capture, timeout, cancel): the outcome says it."""
    out = Path(out)
    before = set(_staging(out))
    argv = worker_argv(Path(capture), out, config_argv, python)
    row = Outcome(str(capture), name, str(out), "failed", estimated_memory=estimate)
    t0 = time.monotonic()
    with tempfile.TemporaryFile() as stderr:
        try:
            proc = subprocess.Popen(argv, cwd=repo_root(), env=worker_env(threads),
                                    stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                    stderr=stderr, text=True, start_new_session=True)
        except OSError as exc:
            row.error = f"cannot start the worker {argv[0]}: {exc}"
            return row
        lines = _Lines(proc.stdout, on_progress)
        reaped, why = None, None
        try:
            while reaped is None:
                if cancel is not None and cancel.is_set():
                    why = "cancelled: the batch was interrupted"
                elif timeout and time.monotonic() - t0 > timeout:
                    stage = lines.last.get("stage") or "start"
                    why = f"timed out after {timeout:g} s (in stage {stage})"
                if why:
                    break
                reaped = _reap(proc.pid, block=False)
                if reaped is None:
                    time.sleep(POLL_SECONDS)
        finally:
            if reaped is None:  # timeout, cancel, or this thread interrupted (Ray cancel)
                reaped, sig = _stop_group(proc)
                if sig == signal.SIGKILL:
                    _remove_new_staging(out, before)
            proc.returncode = reaped[0] if reaped else -9
            lines.join()
            proc.stdout.close()
        stderr.seek(0)
        tail = stderr.read()[-4000:].decode("utf-8", "replace")
    row.seconds = round(time.monotonic() - t0, 3)
    row.peak_memory = reaped[1] if reaped else None
    code = reaped[0] if reaped else None
    if why is None and code == 0 and lines.done:
        row.status = "done"
        row.planes, row.area = result_summary(out)
    else:
        row.error = why or lines.error or _death(code, tail)
    return row


def _death(code: int | None, stderr_tail: str) -> str:
    """Why a worker that printed no error line ended."""
    last = next((ln for ln in reversed(stderr_tail.strip().splitlines()) if ln.strip()), "")
    if code is not None and code < 0:
        try:
            what = f"the worker was killed by {signal.Signals(-code).name}"
        except ValueError:
            what = f"the worker was killed by signal {-code}"
    else:
        what = f"the worker exited with status {code} without a result"
    return f"{what}: {last}" if last else what
