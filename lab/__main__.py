"""``python -m lab COMMAND ...``: the development commands (not shipped in the extension)."""

from __future__ import annotations

import sys

from core.cli import dispatch

COMMANDS = {
    "synth": ("lab.synth.cli", "generate a synthetic room with ground-truth planes"),
    "evaluate": ("lab.evaluate.cli", "score a result against ground truth"),
    "evaluate-depth": ("lab.evaluate.depth_cli", "score multi-view stereo depth against GT"),
    "compare-planes": ("lab.evaluate.compare_cli", "score a result's planes against another "
                       "result's of the same capture"),
    "evaluate-cues": ("lab.evaluate.cues_cli", "score 2-D plane segments against GT masks"),
    "benchmark": ("lab.benchmark.cli", "run methods over a split of synthetic scenes"),
    "speed": ("lab.speed.cli", "time the stages against Open3D on the same inputs"),
}


def main(argv: list[str] | None = None) -> int:
    return dispatch("python -m lab", COMMANDS, argv)


if __name__ == "__main__":
    sys.exit(main())
