"""Run the reconstruction worker as a child process and follow it without blocking Blender.

Modelled on the ``CommandHandle`` of Blender's extension manager (bl_pkg): the child writes one
JSON object per line on stdout (the protocol in ``core/progress.py``), a reader thread turns those
lines into messages on a queue, and the UI drains the queue from a timer with
:meth:`WorkerJob.poll`, so nothing here ever waits on the child. In background mode
:meth:`WorkerJob.run_to_end` runs the same job blocking.

The child gets its own session (``start_new_session``) and hence its own process group, so that
:meth:`WorkerJob.cancel` can stop it together with any processes it started (torch's helpers and
the like), not just the top one.

This module does not import ``bpy``: it is plain process handling.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

# The three kinds of line the worker's protocol defines (core/progress.py).
PROTOCOL_TYPES = ("progress", "done", "error")

_EOF = object()  # put on the queue by the stdout reader when the pipe closes


class WorkerStartError(RuntimeError):
    """The worker process could not be started (missing interpreter, bad working folder...)."""


@dataclass(frozen=True)
class WorkerMessage:
    """One protocol line from the worker's stdout."""

    type: str
    data: dict

    @property
    def stage(self) -> str:
        return str(self.data.get("stage", ""))

    @property
    def progress(self) -> float:
        try:
            return max(0.0, min(1.0, float(self.data.get("progress", 0.0))))
        except (TypeError, ValueError):
            return 0.0

    @property
    def message(self) -> str:
        return str(self.data.get("message", ""))


@dataclass
class JobResult:
    """How a job ended: ``status`` is ``"done"``, ``"error"`` or ``"cancelled"``."""

    status: str
    message: str
    returncode: int | None
    seconds: float
    out: str | None = None
    summary: dict = field(default_factory=dict)
    stderr_tail: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "done"


def parse_line(line: str) -> WorkerMessage | None:
    """The protocol message on ``line``, or None when it is not one (plain output: a log)."""
    line = line.strip()
    if not line.startswith("{"):
        return None
    try:
        obj = json.loads(line)
    except ValueError:
        return None
    if not isinstance(obj, dict) or obj.get("type") not in PROTOCOL_TYPES:
        return None
    return WorkerMessage(str(obj["type"]), obj)


class WorkerJob:
    """A worker process started from an argument list (never through a shell).

    ``poll()`` returns the messages that arrived since the last call and, once the process has
    ended and its output is read, sets :attr:`result`.
    """

    # After the process has exited, how long to wait for its stdout to close. A grandchild that
    # inherited the pipe can keep it open; we do not wait on it forever.
    EOF_WAIT_S = 2.0

    def __init__(self, argv: Sequence[str], cwd: str | os.PathLike | None = None,
                 env: Mapping[str, str] | None = None, stderr_lines: int = 40,
                 stdout_lines: int = 40):
        self.argv = [str(a) for a in argv]
        self.cwd = None if cwd is None else str(cwd)
        self.env = dict(env) if env is not None else None
        self.stage = ""
        self.progress = 0.0
        self.message = ""
        self.result: JobResult | None = None
        self._proc: subprocess.Popen | None = None
        self._queue: queue.Queue = queue.Queue()
        self._stderr: collections.deque[str] = collections.deque(maxlen=stderr_lines)
        self._stdout_log: collections.deque[str] = collections.deque(maxlen=stdout_lines)
        self._threads: list[threading.Thread] = []
        self._last: WorkerMessage | None = None  # the last done/error message
        self._eof = False
        self._exited_at: float | None = None
        self._cancelled = False
        self._t0 = 0.0

    # -- starting -------------------------------------------------------------------------------

    def start(self) -> "WorkerJob":
        if self._proc is not None:
            raise RuntimeError("job already started")
        if self.cwd is not None and not Path(self.cwd).is_dir():
            raise WorkerStartError(f"worker folder not found: {self.cwd}")
        kwargs: dict = {}
        if os.name == "nt":
            kwargs["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP
        else:
            kwargs["start_new_session"] = True
        self._t0 = time.monotonic()
        try:
            self._proc = subprocess.Popen(
                self.argv, cwd=self.cwd, env=self.env, stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, encoding="utf-8",
                errors="replace", bufsize=1, **kwargs)
        except OSError as exc:
            raise WorkerStartError(f"could not start the worker {self.argv[0]!r}: {exc}") from exc
        for target, stream in ((self._read_stdout, self._proc.stdout),
                               (self._read_stderr, self._proc.stderr)):
            thread = threading.Thread(target=target, args=(stream,), daemon=True,
                                      name="airplanes-worker-reader")
            thread.start()
            self._threads.append(thread)
        return self

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def running(self) -> bool:
        return self._proc is not None and self.result is None

    @property
    def last_output(self) -> str:
        """The newest stdout line that is not a protocol message (pip's, a log line), or ""."""
        log = self._stdout_log
        return log[-1] if log else ""

    def stdout_text(self) -> str:
        """The plain stdout lines kept (``stdout_lines`` of them), joined."""
        return "\n".join(self._stdout_log)

    def stderr_tail(self, lines: int | None = None) -> str:
        tail = list(self._stderr)
        return "\n".join(tail if lines is None else tail[-lines:])

    # -- following ------------------------------------------------------------------------------

    def _read_stdout(self, stream) -> None:
        try:
            for line in stream:
                msg = parse_line(line)
                if msg is None:
                    self._stdout_log.append(line.rstrip("\n"))
                else:
                    self._queue.put(msg)
        finally:
            self._queue.put(_EOF)

    def _read_stderr(self, stream) -> None:
        for line in stream:
            self._stderr.append(line.rstrip("\n"))

    def poll(self, timeout: float = 0.0) -> list[WorkerMessage]:
        """Messages since the last call; waits up to ``timeout`` seconds for the first one."""
        if self._proc is None or self.result is not None:
            return []
        messages: list[WorkerMessage] = []
        block = timeout > 0
        while True:
            try:
                item = self._queue.get(block=block, timeout=timeout if block else None)
            except queue.Empty:
                break
            block = False
            if item is _EOF:
                self._eof = True
                continue
            self._take(item)
            messages.append(item)
        self._check_finished()
        return messages

    def _take(self, msg: WorkerMessage) -> None:
        if msg.type == "progress":
            self.stage, self.progress, self.message = msg.stage, msg.progress, msg.message
        else:
            self._last = msg
            if msg.type == "done":
                self.progress = 1.0

    def _check_finished(self) -> None:
        rc = self._proc.poll()
        if rc is None:
            return
        now = time.monotonic()
        if self._exited_at is None:
            self._exited_at = now
        if not self._eof and now - self._exited_at < self.EOF_WAIT_S:
            return
        for thread in self._threads:
            thread.join(timeout=0.5)
        self.result = self._make_result(rc, now - self._t0)

    def _make_result(self, rc: int, seconds: float) -> JobResult:
        tail = self.stderr_tail()
        base = dict(returncode=rc, seconds=seconds, stderr_tail=tail)
        last = self._last
        if self._cancelled:
            return JobResult("cancelled", "cancelled by the user", **base)
        if last is not None and last.type == "error":
            where = last.stage
            text = last.message or "the worker reported an error without a message"
            return JobResult("error", f"{where}: {text}" if where else text, **base)
        if last is not None and last.type == "done" and rc == 0:
            summary = last.data.get("summary")
            return JobResult("done", "done", out=str(last.data.get("out", "")),
                             summary=summary if isinstance(summary, dict) else {}, **base)
        if rc < 0:
            text = f"the worker was stopped by signal {-rc}"
        elif last is not None and last.type == "done":
            text = f"the worker reported a result but exited with code {rc}"
        else:
            text = f"the worker exited with code {rc} without a result"
        # Without an error line the worker's own words are on stderr (a traceback, argparse...).
        detail = self.stderr_tail(lines=6) or "\n".join(list(self._stdout_log)[-6:])
        return JobResult("error", f"{text}: {detail}" if detail else text, **base)

    # -- stopping -------------------------------------------------------------------------------

    def cancel(self, grace: float = 3.0) -> None:
        """Stop the worker and every process in its group: SIGTERM, then SIGKILL after ``grace``."""
        if self._proc is None:
            return
        self._cancelled = self._cancelled or self.result is None
        if self.result is not None and self._proc.returncode is not None and self._eof:
            return  # ended and fully read: nothing left to stop
        if os.name == "nt":
            self._cancel_windows(grace)
        else:
            self._signal_group(signal.SIGTERM)
            try:
                self._proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
            # Also catches helpers that ignored SIGTERM or outlived the group's leader.
            self._signal_group(signal.SIGKILL)
            self._proc.wait()
        while self.result is None:  # the pipes close once the group is gone
            self.poll(timeout=0.1)

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self._proc.pid, sig)  # the child leads its own group (start_new_session)
        except (ProcessLookupError, PermissionError):
            pass

    def _cancel_windows(self, grace: float) -> None:
        # No process groups to signal on Windows: taskkill /T ends the whole process tree.
        subprocess.run(["taskkill", "/T", "/PID", str(self._proc.pid)], capture_output=True)
        try:
            self._proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            subprocess.run(["taskkill", "/F", "/T", "/PID", str(self._proc.pid)],
                           capture_output=True)
            self._proc.wait()

    # -- blocking use (background mode) -----------------------------------------------------------

    def run_to_end(self, on_message: Callable[[WorkerMessage], None] | None = None,
                   timeout: float | None = None) -> JobResult:
        """Start (if needed) and wait for the end, passing each message to ``on_message``."""
        if self._proc is None:
            self.start()
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.result is None:
            for msg in self.poll(timeout=0.1):
                if on_message is not None:
                    on_message(msg)
            if deadline is not None and time.monotonic() > deadline and self.result is None:
                self.cancel()
                self.result.status = "error"
                self.result.message = f"the worker did not finish within {timeout:g} s"
        return self.result
