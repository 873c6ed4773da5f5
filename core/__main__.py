"""``python -m core COMMAND ...``: the worker's command line.

Each command lives in its own module with ``main(argv) -> int``; they are imported only when used
so that ``python -m core evaluate`` does not pay for torch, and so on.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "reconstruct": ("core.reconstruct_cli", "reconstruct planes from a capture"),
    "synth": ("core.synth.cli", "generate a synthetic room with ground-truth planes"),
    "evaluate": ("core.evaluate.cli", "score a result against ground truth"),
    "evaluate-depth": ("core.evaluate.depth_cli", "score multi-view stereo depth against GT"),
    "evaluate-cues": ("core.evaluate.cues_cli", "score 2-D plane segments against GT masks"),
    "benchmark": ("core.benchmark.cli", "run methods over a split of synthetic scenes"),
    "polygons": ("core.polygons_cli", "clean plane polygons of a result folder, as JSON"),
    "speed": ("core.speed.cli", "time the stages against Open3D on the same inputs"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        lines = [f"  {name:<15} {help_}" for name, (_, help_) in COMMANDS.items()]
        print("usage: python -m core COMMAND [options]\n\ncommands:\n" + "\n".join(lines),
              file=sys.stderr)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    module = importlib.import_module(COMMANDS[argv[0]][0])
    return module.main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
