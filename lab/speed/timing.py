"""Repeated timings (medians after a warm-up) and a process's peak resident memory."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass
class Timing:
    median: float  # seconds
    runs: list[float]
    result: Any = None  # what the last run returned

    def to_dict(self) -> dict:
        return {"median_s": self.median, "runs_s": self.runs}


def timed(fn: Callable[[], Any], repeats: int = 5, warmup: int = 1) -> Timing:
    """Call ``fn`` ``warmup`` times untimed, then ``repeats`` times; the median wall time."""
    for _ in range(max(0, warmup)):
        fn()
    runs, result = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        result = fn()
        runs.append(time.perf_counter() - t0)
    return Timing(statistics.median(runs), runs, result)


def peak_rss_mib() -> float:
    """This process's peak resident set size (VmHWM, Linux), MiB; NaN where it cannot be read.

    Unlike tracemalloc it counts torch's and numpy's native allocations."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (``uptime``), for the report."""
    try:
        import os

        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []
