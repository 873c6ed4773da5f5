"""The speed benchmark against Open3D: ``python3 tools/speed.py [python -m lab speed args]``.

Creates ``.venv`` and ``.venv-peers`` (Open3D 0.19, benchmark-only; tools/envs.py) on first use,
then runs ``.venv/bin/python -m lab speed --peer-python .venv-peers/bin/python ...``. Without
``--out`` the report goes to ``out/speed``.
"""

from __future__ import annotations

import subprocess
import sys

from envs import REPO, ensure_main_venv, ensure_peers_venv


def main(argv: list[str]) -> int:
    python = ensure_main_venv()
    peer = ensure_peers_venv()
    if not any(a == "--out" or a.startswith("--out=") for a in argv):
        argv = [*argv, "--out", str(REPO / "out" / "speed")]
    cmd = [str(python), "-m", "lab", "speed", "--peer-python", str(peer), *argv]
    print("+", " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=REPO).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
