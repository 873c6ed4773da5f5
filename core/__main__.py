"""``python -m core COMMAND ...``: the worker's command line (what the extension runs)."""

from __future__ import annotations

import gc
import sys

from .cli import dispatch

COMMANDS = {
    "reconstruct": ("core.cli.reconstruct", "reconstruct planes from a capture"),
    "polygons": ("core.cli.polygons", "clean plane polygons of a result folder, as JSON"),
    "texture": ("core.cli.texture", "bake photo textures for the planes of a result folder"),
    "batch": ("core.cli.batch", "reconstruct many captures, on this machine or a Ray cluster"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m core", COMMANDS, argv)


if __name__ == "__main__":
    code = main()
    # Everything is written and flushed: frozen objects are left to the process exit, instead of
    # the interpreter's teardown collecting torch's ~200k objects (0.6 s of a run's exit).
    gc.freeze()
    sys.exit(code)
