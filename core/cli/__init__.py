"""The worker's command lines: one module per command, each with ``main(argv) -> int``."""

from __future__ import annotations

import importlib
import sys


def dispatch(prog: str, commands: dict[str, tuple[str, str]], argv: list[str] | None) -> int:
    """Run ``commands[argv[0]]`` (``{name: (module, help)}``); modules are imported only when
    used, so that a numpy-only command does not pay for torch."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        lines = [f"  {name:<15} {help_}" for name, (_, help_) in commands.items()]
        print(f"usage: {prog} COMMAND [options]\n\ncommands:\n" + "\n".join(lines),
              file=sys.stderr)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    module = importlib.import_module(commands[argv[0]][0])
    return module.main(argv[1:])
