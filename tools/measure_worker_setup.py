"""Measure what the preferences' Set Up Worker button makes: its size on disk and how long it takes.

    .venv/bin/python tools/measure_worker_setup.py [--cpu-torch] [--json OUT.json] [--keep]

With the bpy module (real Blender), in a throw-away user folder: installs this checkout's
extension zip, allows online access, runs ``airplanes.setup_worker`` (blocking, as in background
mode: the same steps the button runs) and then ``airplanes.check_worker``. It downloads torch
from the package index (several GB with the default build on Linux), so it is not part of the
test suite. pip's own cache is turned off so the time includes the downloads.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
EXTENSION = "bl_ext.user_default.airplanes"


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="tools/measure_worker_setup.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--cpu-torch", action="store_true", help="the CPU Only torch build")
    p.add_argument("--json", type=Path, help="also write the numbers here")
    p.add_argument("--keep", action="store_true", help="keep the user folder (and the venv)")
    args = p.parse_args(argv)
    user = tempfile.mkdtemp(prefix="airplanes-measure-user-")
    os.environ["BLENDER_USER_RESOURCES"] = user
    os.environ["PIP_NO_CACHE_DIR"] = "1"
    import bpy

    sys.path.insert(0, str(REPO / "tools"))
    from build_extension import build

    try:
        with tempfile.TemporaryDirectory(prefix="airplanes-build-") as tmp:
            result = bpy.ops.extensions.package_install_files(
                filepath=str(build(Path(tmp))), repo="user_default", enable_on_install=True)
        assert result == {"FINISHED"}, "installing the extension failed"
        bpy.context.preferences.system.use_online_access = True
        prefs = bpy.context.preferences.addons[EXTENSION].preferences
        prefs.torch_build = "CPU" if args.cpu_torch else "DEFAULT"
        import importlib

        mod = importlib.import_module(f"{EXTENSION}.airplanes_blender.preferences")
        setup = importlib.import_module(f"{EXTENSION}.airplanes_blender.worker_setup")
        t0 = time.monotonic()
        done = bpy.ops.airplanes.setup_worker()
        seconds = time.monotonic() - t0
        venv = mod.created_venv()
        report = mod.check()
        numbers = {"result": sorted(done)[0], "torch_build": prefs.torch_build,
                   "seconds": round(seconds, 1),
                   "bytes": setup.folder_size(venv) if venv.exists() else 0,
                   "base_python": sys.executable, "check": report.lines(),
                   "versions": report.versions, "device": report.device}
        site = sorted(venv.glob("lib/python*/site-packages"))
        if site:
            sizes = {d.name: setup.folder_size(d) for d in site[0].iterdir() if d.is_dir()}
            numbers["largest"] = {k: v for k, v in sorted(sizes.items(), key=lambda kv: -kv[1])
                                  [:12]}
        print(json.dumps(numbers, indent=1))
        if args.json:
            args.json.write_text(json.dumps(numbers, indent=1))
        return 0 if done == {"FINISHED"} and report.ok else 1
    finally:
        if not args.keep:
            shutil.rmtree(user, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
