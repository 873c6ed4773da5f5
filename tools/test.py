"""Run the test suite: ``python3 tools/test.py [pytest args]``.

Creates ``.venv`` on first use (see tools/venv.py). ``--bpy42`` runs the Blender tests on bpy 4.2
LTS instead, with the worker in ``.venv``.
"""

from __future__ import annotations

import os
import subprocess
import sys

from envs import REPO, ensure_bpy42_venv, ensure_main_venv


def main(argv: list[str]) -> int:
    python = ensure_main_venv()
    env = dict(os.environ)
    if argv[:1] == ["--bpy42"]:
        env["AIRPLANES_PYTHON"] = str(python)
        python = ensure_bpy42_venv()
        argv = argv[1:] or ["tests/blender"]
    cmd = [str(python), "-m", "pytest", *argv]
    print("+", " ".join(cmd), flush=True)
    return subprocess.run(cmd, cwd=REPO, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
