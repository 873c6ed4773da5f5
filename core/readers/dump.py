"""``python -m core.readers.dump CAPTURE``: a capture's frames as JSON on stdout (no bpy).

Blender's Python has no OpenCV, so the Blender side never imports the readers: it runs this
module with the worker's interpreter and builds cameras from what it prints::

    {"version": 1, "root": ..., "name": ..., "format": ..., "up": [x, y, z],
     "z_up_alignment": 4x4, "warnings": [...],
     "frames": [{"name", "color_path", "K": 3x3, "cam_to_world": 4x4 (OpenCV axes),
                 "color_size": [w, h]}, ...]}

On a bad capture it prints the reader's message on stderr and exits with status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import CaptureError
from ..planes.kinds import capture_up, z_up_alignment


def capture_json(path: str | Path) -> dict:
    from . import read_capture

    capture = read_capture(path)
    if not capture.frames:
        raise CaptureError(f"{path}: the capture has no frames")
    up = capture_up(capture)
    return {
        "version": 1,
        "root": str(capture.root),
        "name": Path(capture.root).name or str(capture.root),
        "format": capture.format,
        "up": [float(x) for x in up],
        "z_up_alignment": z_up_alignment(up).tolist(),
        "warnings": [str(w) for w in capture.metadata.get("warnings", [])],
        "frames": [{"name": f.name, "color_path": str(f.color_path),
                    "K": f.K.tolist(), "cam_to_world": f.cam_to_world.tolist(),
                    "color_size": [int(f.color_size[0]), int(f.color_size[1])]}
                   for f in capture.frames],
    }


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m core.readers.dump CAPTURE", file=sys.stderr)
        return 2
    try:
        data = capture_json(argv[0])
    except CaptureError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    json.dump(data, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
