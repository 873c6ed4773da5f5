"""Capture readers: one module per on-disk format, each returning a :class:`core.capture.Capture`.

:func:`read_capture` detects the format from the path (a folder, or for the JSON formats the JSON
file itself). A reader registers as ``(name, looks_like(path) -> bool, read(path) -> Capture,
what_it_looks_for)``; the first whose ``looks_like`` accepts the path reads it.

Each reader converts its format's conventions (axes, quaternion order, pixel centres, units) to
the one of :mod:`core.capture`, once, and says in its docstring what it converted. What a reader
cannot express in ``Capture`` goes to ``Capture.metadata``, with these keys where they apply:

- ``"metric"``: True when poses are in metres, False when the scale is arbitrary (COLMAP), None
  when the format does not say;
- ``"up"``: the world's up vector when the format defines one (ARKit worlds: +y);
- ``"warnings"``: lines for the user (skipped frames, values recorded but not applied);
- ``"skipped_frames"``: names of frames left out (ScanNet lost tracking, COLMAP images without
  a depth map);
- ``"undistorted"``: the lens distortion removed, and the cache folder holding the undistorted
  images (see :mod:`core.readers.cache` and :mod:`core.readers.undistort`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, NamedTuple

from ..capture import Capture
from ..errors import CaptureError
from . import (
    arkit,
    arkitscenes,
    colmap,
    frame_layout,
    metashape,
    nerfstudio,
    polycam,
    realitycapture,
    record3d,
    record3d_zip,
    replica,
    scannet,
    tum,
)


class Reader(NamedTuple):
    name: str
    looks_like: Callable[[Path], bool]
    read: Callable[[Path], Capture]
    looks_for: str


# Order matters only where one folder could hold two formats: an explicit JSON file wins over a
# COLMAP model lying beside it (nerfstudio's own processing leaves both).
READERS: list[Reader] = [
    Reader("7scenes", frame_layout.looks_like, frame_layout.read, frame_layout.LOOKS_FOR),
    Reader("scannet", scannet.looks_like, scannet.read, scannet.LOOKS_FOR),
    Reader("nerfstudio", nerfstudio.looks_like, nerfstudio.read, nerfstudio.LOOKS_FOR),
    Reader("arkit", arkit.looks_like, arkit.read, arkit.LOOKS_FOR),
    Reader("record3d", record3d.looks_like, record3d.read, record3d.LOOKS_FOR),
    Reader("record3d-r3d", record3d_zip.looks_like, record3d_zip.read, record3d_zip.LOOKS_FOR),
    Reader("colmap", colmap.looks_like, colmap.read, colmap.LOOKS_FOR),
    Reader("tum", tum.looks_like, tum.read, tum.LOOKS_FOR),
    Reader("replica", replica.looks_like, replica.read, replica.LOOKS_FOR),
    Reader("polycam", polycam.looks_like, polycam.read, polycam.LOOKS_FOR),
    Reader("arkitscenes", arkitscenes.looks_like, arkitscenes.read, arkitscenes.LOOKS_FOR),
    Reader("metashape", metashape.looks_like, metashape.read, metashape.LOOKS_FOR),
    Reader("realitycapture", realitycapture.looks_like, realitycapture.read,
           realitycapture.LOOKS_FOR),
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
