"""Capture readers: one module per on-disk format, each returning a :class:`core.capture.Capture`.

:func:`read_capture` detects the format from the path. A reader registers as
``(name, looks_like(path) -> bool, read(path) -> Capture, what_it_looks_for)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, NamedTuple

from ..capture import Capture
from ..errors import CaptureError
from . import frame_layout


class Reader(NamedTuple):
    name: str
    looks_like: Callable[[Path], bool]
    read: Callable[[Path], Capture]
    looks_for: str


READERS: list[Reader] = [
    Reader("7scenes", frame_layout.looks_like, frame_layout.read, frame_layout.LOOKS_FOR),
]


def read_capture(path: str | Path) -> Capture:
    """Read the capture at ``path`` in whichever supported format it is."""
    path = Path(path).expanduser()
    if not path.exists():
        raise CaptureError(f"capture not found: {path}")
    for reader in READERS:
        if reader.looks_like(path):
            return reader.read(path)
    wanted = "; ".join(f"{r.name}: {r.looks_for}" for r in READERS)
    raise CaptureError(f"{path}: not a capture in any supported format. Looked for {wanted}")
