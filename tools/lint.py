"""Static checks: ``python3 tools/lint.py``: ruff over the repository (pyproject.toml's rules and
line length), then Blender's own validator on the extension zip as tools/build_extension.py
builds it. Creates ``.venv`` first if needed (tools/envs.py)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from envs import REPO, ensure_main_venv

VALIDATE = """
import subprocess, sys
from pathlib import Path
import bpy
cli = Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core/bl_pkg/cli/blender_ext.py"
sys.exit(subprocess.run([sys.executable, str(cli), "validate", sys.argv[1]]).returncode)
"""


def main() -> int:
    python = str(ensure_main_venv())
    steps = [[python, "-m", "ruff", "check", "."]]
    with tempfile.TemporaryDirectory() as out:
        build = [python, str(REPO / "tools" / "build_extension.py"), "--out-dir", out]
        for cmd in steps + [build]:
            print("+", " ".join(cmd), flush=True)
            if subprocess.run(cmd, cwd=REPO, check=False).returncode != 0:
                return 1
        zips = sorted(Path(out).glob("*.zip"))
        cmd = [python, "-c", VALIDATE, str(zips[0])]
        print("+ blender_ext.py validate", zips[0].name, flush=True)
        return subprocess.run(cmd, cwd=REPO, check=False).returncode


if __name__ == "__main__":
    sys.exit(main())
