"""The worker's protocol: one JSON object per line on stdout.

- ``{"type": "progress", "stage": str, "progress": 0..1, "message": str}`` while it runs;
- ``{"type": "done", "out": str, "summary": {...}}`` once the results are in place;
- ``{"type": "error", "stage": str, "message": str}`` as the last line of a failed run (exit
  code 1).

Online runs (``--online``) also write intermediate result folders; each is announced by a
progress line with one more key, ``"partial": {"out": str, "keyframes": int, "planes": int}``
(the folder, complete and in the final format, and how many keyframes it holds). Clients that do
not know the key see an ordinary progress line.

``progress`` is the overall fraction of the job. Anything else the worker prints goes to stderr.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, TextIO


@dataclass
class Progress:
    """Reports stage progress as JSON lines and records each stage's wall time.

    ``weights`` gives each stage's share of the whole job so that ``progress`` moves evenly.
    """

    weights: dict[str, float]
    stream: TextIO | None = field(default_factory=lambda: sys.stdout)
    stage_seconds: dict[str, float] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)  # finer timings a stage reports (for report.json)
    _stage: str = ""
    _t0: float = 0.0
    _overall: float = 0.0  # the last reported overall fraction

    def _emit(self, obj: dict) -> None:
        if self.stream is not None:
            self.stream.write(json.dumps(obj) + "\n")
            self.stream.flush()

    def _base(self, stage: str) -> float:
        total = sum(self.weights.values()) or 1.0
        done = 0.0
        for name, w in self.weights.items():
            if name == stage:
                break
            done += w
        return done / total

    def stage(self, name: str, message: str = "") -> None:
        """Start stage ``name`` (ends the previous one)."""
        self.end()
        self._stage, self._t0 = name, time.perf_counter()
        self.update(0.0, message or name)

    def update(self, fraction: float, message: str = "") -> None:
        """Report ``fraction`` (0..1) of the current stage done."""
        total = sum(self.weights.values()) or 1.0
        share = self.weights.get(self._stage, 0.0) / total
        overall = min(1.0, self._base(self._stage) + share * max(0.0, min(1.0, fraction)))
        self._overall = round(overall, 4)
        self._emit({"type": "progress", "stage": self._stage, "progress": round(overall, 4),
                    "message": message or self._stage})

    def end(self) -> None:
        if self._stage:
            self.stage_seconds[self._stage] = self.stage_seconds.get(self._stage, 0.0) + (
                time.perf_counter() - self._t0)
            self._stage = ""

    @property
    def current(self) -> str:
        return self._stage

    def done(self, out: str, summary: dict) -> None:
        self.end()
        self._emit({"type": "done", "out": out, "summary": summary})

    def partial(self, out: str, keyframes: int, planes: int) -> None:
        """Announce an intermediate result folder ``out`` (online mode)."""
        self._emit({"type": "progress", "stage": self._stage, "progress": self._overall,
                    "message": f"partial result: {planes} planes after {keyframes} keyframes",
                    "partial": {"out": out, "keyframes": keyframes, "planes": planes}})

    def error(self, message: str) -> None:
        self._emit({"type": "error", "stage": self._stage, "message": message})


ProgressCallback = Callable[[float, str], None]
