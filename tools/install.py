"""Set up everything and run the main job on the shipped sample: ``python3 tools/install.py``.

1. creates ``.venv`` with the worker's and Blender's dependencies (tools/envs.py:
   requirements.txt, which includes requirements-worker.txt); ``--torch-index URL`` installs
   torch from that wheel index first, e.g. the CPU-only build (``--torch-index cpu`` for
   https://download.pytorch.org/whl/cpu), as the extension's Set Up Worker button can;
2. builds the extension zip and installs it into Blender (the bpy module in ``.venv``, and the
   ``blender`` on PATH when there is one), with the worker's Python saved in its preferences;
3. reconstructs ``samples/simple-room`` through the extension's own operators, writing
   ``out/demo/simple-room.blend`` and a Cycles render ``out/demo/simple-room.png``.

Run it again at any time: finished steps are skipped (``--capture`` picks another capture).
``--worker-only`` makes just ``.venv-worker`` with requirements-worker.txt (any Python 3.10+, no
bpy), the environment the extension's Set Up Worker button makes, and prints its interpreter for
the extension's *Worker Python* preference.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

from envs import REPO, ensure_main_venv, ensure_worker_venv

CPU_TORCH_INDEX = "https://download.pytorch.org/whl/cpu"  # as airplanes_blender/worker_setup.py


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="tools/install.py", description=__doc__.splitlines()[0])
    p.add_argument("--capture", type=Path, default=REPO / "samples" / "simple-room")
    p.add_argument("--out", type=Path, default=REPO / "out" / "demo")
    p.add_argument("--torch-index", default="", metavar="URL",
                   help="install torch from this wheel index first ('cpu': the CPU-only build, "
                        f"{CPU_TORCH_INDEX}); default: torch from the default index")
    p.add_argument("--worker-only", action="store_true",
                   help="only create .venv-worker with the worker's requirements and print its "
                        "Python (for the extension's Worker Python preference)")
    args = p.parse_args(argv)
    index = CPU_TORCH_INDEX if args.torch_index == "cpu" else args.torch_index
    if args.worker_only:
        print(ensure_worker_venv(torch_index=index or None))
        return 0
    python = ensure_main_venv(torch_index=index or None)
    name = args.capture.resolve().name
    blend, png = args.out / f"{name}.blend", args.out / f"{name}.png"
    headless = [str(REPO / "tools" / "headless.py"), str(args.capture), "--blend", str(blend),
                "--png", str(png), "--worker-python", str(python), "--save-preferences"]
    print("+ reconstructing", args.capture, flush=True)
    code = subprocess.run([str(python), *headless], cwd=REPO).returncode
    blender = shutil.which("blender")
    if code == 0 and blender:
        print(f"+ installing into {blender}", flush=True)
        # The same script under real Blender installs the extension there too.
        code = subprocess.run([blender, "-b", "--python-exit-code", "1", "--python", headless[0],
                               "--", *headless[1:]], cwd=REPO).returncode
    if code == 0:
        print(f"done: {blend} and {png}")
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
