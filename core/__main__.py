"""``python -m core COMMAND ...``: the worker's command line (what the extension runs)."""

from __future__ import annotations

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
    sys.exit(main())
