"""Capture to .blend without a UI, through the extension's own operators.

With the bpy module (the repository's ``.venv``)::

    .venv/bin/python tools/headless.py CAPTURE --blend OUT.blend [--png OUT.png]

With Blender itself::

    blender -b --python-exit-code 1 --python tools/headless.py -- CAPTURE --blend OUT.blend

It builds the extension zip from this checkout and installs it into Blender's "User Default"
extension repository (replacing an older install, as "Install from Disk" does) unless
``--no-install``; then it runs ``airplanes.reconstruct`` blocking, imports the planes, optionally
renders a PNG with Cycles on the CPU, and saves the .blend atomically. The worker's Python is
``--worker-python``, else ``$AIRPLANES_PYTHON``, else this repository's ``.venv``.
Exit code 0 on success, 1 with the worker's message on failure.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
EXTENSION = "bl_ext.user_default.airplanes"


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tools/headless.py", description=__doc__.splitlines()[0])
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--blend", type=Path, required=True, help=".blend file to write")
    p.add_argument("--png", type=Path, help="also render the planes to this PNG")
    p.add_argument("--out", type=Path, help="worker result folder (default: the extension's)")
    p.add_argument("--worker-python", help="interpreter for the worker (needs torch etc.)")
    p.add_argument("--clean", action="store_true",
                   help="simplify every plane into clean polygons and close the gaps between "
                        "neighbouring planes before saving (Simplify Planes + Close Gaps)")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples for --png")
    p.add_argument("--resolution", type=int, nargs=2, default=(960, 720), metavar=("W", "H"))
    p.add_argument("--no-install", action="store_true",
                   help="use the extension already installed instead of this checkout's")
    p.add_argument("--save-preferences", action="store_true",
                   help="save Blender's preferences so the extension stays enabled, with the "
                        "worker's Python as its preference")
    # The panel's reconstruction options, as the worker names and checks them (core/config.py).
    sys.path.insert(0, str(REPO))
    from core.cli.reconstruct import add_config_arguments
    from core.config import PANEL_FIELDS

    add_config_arguments(p, PANEL_FIELDS)
    return p.parse_args(argv)


def ensure_extension(install: bool):
    """Install this checkout's build (or just enable the installed one); return its package."""
    import addon_utils
    import bpy

    if install:
        sys.path.insert(0, str(REPO / "tools"))
        from build_extension import build

        with tempfile.TemporaryDirectory(prefix="airplanes-build-") as tmp:
            zip_path = build(Path(tmp))
            result = bpy.ops.extensions.package_install_files(
                filepath=str(zip_path), repo="user_default", enable_on_install=True)
        if result != {"FINISHED"}:
            raise SystemExit(f"installing {zip_path.name} failed")
    elif EXTENSION not in bpy.context.preferences.addons:
        addon_utils.enable(EXTENSION, default_set=True)
    if EXTENSION not in bpy.context.preferences.addons:
        raise SystemExit(f"the AirPlanes extension ({EXTENSION}) is not installed and enabled")
    return importlib.import_module(EXTENSION)


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    venv_python = REPO / ".venv" / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    if args.worker_python:
        os.environ["AIRPLANES_PYTHON"] = args.worker_python
    elif not os.environ.get("AIRPLANES_PYTHON") and venv_python.exists():
        os.environ["AIRPLANES_PYTHON"] = str(venv_python)

    import bpy

    package = ensure_extension(install=not args.no_install)
    if args.save_preferences:
        # Remember the worker's interpreter: an extension installed from its zip has no .venv
        # beside it, so Blender started by hand finds the worker through this preference.
        prefs = bpy.context.preferences.addons[EXTENSION].preferences
        prefs.python_path = os.environ.get("AIRPLANES_PYTHON", "")
        bpy.ops.wm.save_userpref()
    batch = importlib.import_module(f"{package.__name__}.airplanes_blender.batch")
    bpy.ops.wm.read_homefile(use_empty=True)
    from core.config import PANEL_FIELDS, ReconstructionConfig

    bpy.context.scene.airplanes.set_config(ReconstructionConfig(
        **{name: getattr(args, name) for name in PANEL_FIELDS}))
    try:
        done = batch.run(args.capture.resolve(), args.blend, png=args.png, output_dir=args.out,
                         samples=args.samples, resolution=tuple(args.resolution),
                         clean=args.clean)
    except RuntimeError as exc:
        # Operator reports arrive as "Error: AirPlanes: ..."; say it once.
        text = str(exc).strip().removeprefix("Error: ").removeprefix("AirPlanes: ")
        print(f"AirPlanes: failed: {text}", file=sys.stderr)
        return 1
    print(f"AirPlanes: {done.planes} planes in collection '{done.collection}' -> {done.blend}"
          + (f", {done.png}" if done.png else ""))
    return 0


if __name__ == "__main__":
    # Under ``blender -b --python`` our arguments follow "--"; with the bpy module, sys.argv[1:].
    own = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(own))
