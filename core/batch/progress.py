"""The batch's live progress line: captures done / failed / running, and an ETA."""

from __future__ import annotations

import sys
import threading
import time
from typing import TextIO

from .job import Outcome


class BatchProgress:
    """Counts outcomes and prints one status line to ``stream``: rewritten in place on a
    terminal, a new line on each change otherwise (logs stay readable). A finished capture also
    gets a line of its own with its result or its error."""

    def __init__(self, total: int, workers: int, stream: TextIO | None = None):
        self.total, self.workers = total, max(1, workers)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = self.failed = self.skipped = 0
        self.running: dict[str, float] = {}  # name -> start time
        self.stages: dict[str, str] = {}
        self.durations: list[float] = []
        self.running_label = "running"  # Ray: "running or queued" (Ray decides which)
        self._lock = threading.Lock()
        self._last = ""

    def started(self, name: str) -> None:
        with self._lock:
            self.running[name] = time.monotonic()
        self.show()

    def stage(self, name: str, line: dict) -> None:
        """A worker progress line (core/progress.py) of capture ``name``."""
        with self._lock:
            self.stages[name] = f"{line.get('stage', '')} {100 * line.get('progress', 0):.0f}%"
        if self.tty:
            self.show()

    def finished(self, row: Outcome) -> None:
        with self._lock:
            self.running.pop(row.name, None)
            self.stages.pop(row.name, None)
            if row.status == "skipped":
                self.skipped += 1
            elif row.status == "done":
                self.done += 1
                self.durations.append(row.seconds or 0.0)
            else:
                self.failed += 1
                self.durations.append(row.seconds or 0.0)
        if row.status == "done":
            self._print(f"done {row.name}: {row.planes} planes, {row.area or 0:.1f} m2, "
                        f"{row.seconds:.1f} s")
        elif row.status == "failed":
            self._print(f"failed {row.name}: {row.error}")
        self.show()

    def eta(self) -> float | None:
        """Seconds left: the mean capture time over what is still to run, spread over the
        workers; None before a capture has finished."""
        if not self.durations:
            return None
        mean = sum(self.durations) / len(self.durations)
        now = time.monotonic()
        left = left_to_run(self)
        busy = sum(max(0.0, mean - (now - t)) for t in self.running.values())
        return (left * mean + busy) / self.workers

    def line(self) -> str:
        eta = self.eta()
        text = (f"batch: {self.done + self.failed + self.skipped}/{self.total} "
                f"({self.done} done, {self.failed} failed, {self.skipped} skipped), "
                f"{len(self.running)} {self.running_label}")
        if eta is not None and (self.running or left_to_run(self) > 0):
            text += f", ETA {_clock(eta)}"
        if self.tty and self.stages:
            text += " | " + ", ".join(f"{n}: {s}" for n, s in list(self.stages.items())[:3])
        return text

    def show(self) -> None:
        with self._lock:
            text = self.line()
        # On a terminal every change shows; in a log only a change of the counts.
        key = text if self.tty else text.split(", ETA")[0]
        if key == self._last:
            return
        self._last = key
        if self.tty:
            self.stream.write("\r\x1b[K" + text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def _print(self, text: str) -> None:
        self.stream.write(("\r\x1b[K" if self.tty else "") + text + "\n")
        self.stream.flush()
        self._last = ""

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def left_to_run(p: BatchProgress) -> int:
    return p.total - p.done - p.failed - p.skipped - len(p.running)


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
