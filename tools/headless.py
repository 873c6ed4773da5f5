"""Captures to .blend files without a UI, through the extension's own operators.

With the bpy module (the repository's ``.venv``)::

    .venv/bin/python tools/headless.py CAPTURE --blend OUT.blend [--png OUT.png]
    .venv/bin/python tools/headless.py CAPTURE... --blend-dir DIR [--png-dir DIR]
    .venv/bin/python tools/headless.py CAPTURE... --blend OUT.blend --collections
    .venv/bin/python tools/headless.py BATCH_DIR --blend-dir DIR   # python -m core batch's DIR

With Blender itself::

    blender -b --python-exit-code 1 --python tools/headless.py -- CAPTURE --blend OUT.blend

It builds the extension zip from this checkout and installs it into Blender's "User Default"
extension repository (replacing an older install, as "Install from Disk" does) unless
``--no-install``; then, per input, it runs ``airplanes.reconstruct`` blocking (or, for a result
folder the worker already wrote, ``airplanes.import_result``), optionally renders a PNG with
Cycles on the CPU, and saves the .blend atomically: one per input under ``--blend-dir`` (as
``NAME.blend``), or one with a collection per input (``--collections``). A batch folder (with
``batch.json``) stands for its finished captures' result folders. The worker's Python is
``--worker-python``, else ``$AIRPLANES_PYTHON``, else this repository's ``.venv``.
Exit code 0 when every input succeeded, 1 otherwise (each failure printed with its input's name
and the worker's message; the other inputs still run).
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
    p.add_argument("inputs", type=Path, nargs="+", metavar="CAPTURE",
                   help="capture folders, result folders, or batch folders (with batch.json)")
    p.add_argument("--blend", type=Path, help=".blend file to write (one input, or "
                                              "--collections)")
    p.add_argument("--blend-dir", type=Path, help="write NAME.blend per input into this folder")
    p.add_argument("--collections", action="store_true",
                   help="with --blend: every input as a collection of one .blend")
    p.add_argument("--png", type=Path, help="also render the planes to this PNG")
    p.add_argument("--png-dir", type=Path, help="with --blend-dir: also NAME.png per input")
    p.add_argument("--out", type=Path, help="worker result folder (default: the extension's); "
                                            "with several captures, OUT/NAME each")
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
    args = p.parse_args(argv)
    if (args.blend is None) == (args.blend_dir is None):
        p.error("give one of --blend FILE and --blend-dir DIR")
    if args.collections and args.blend is None:
        p.error("--collections writes one .blend: give --blend FILE")
    if args.png_dir and not args.blend_dir or args.png and (args.blend_dir or args.collections):
        p.error("--png goes with --blend (one input), --png-dir with --blend-dir")
    return args


def expand_inputs(paths: list[Path]) -> list[tuple[str, Path, bool]]:
    """(name, folder, is_result) per input: a batch folder becomes its finished captures'
    result folders, a folder with report.json is a result, anything else a capture."""
    from core.batch.plan import BatchError, unique_names
    from core.batch.summary import finished_results

    items: list[tuple[Path, bool]] = []
    for path in (p.expanduser().resolve() for p in paths):
        if (path / "batch.json").is_file():
            try:
                items += [(folder, True) for folder in finished_results(path)]
            except BatchError as exc:
                raise SystemExit(str(exc)) from None
        else:
            items.append((path, (path / "report.json").is_file()))
    return [(name, folder, is_result) for name, (folder, is_result)
            in zip(unique_names([f for f, _ in items]), items)]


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
    items = expand_inputs(args.inputs)
    if len(items) != 1 and args.blend is not None and not args.collections:
        raise SystemExit(f"{len(items)} inputs: use --blend-dir DIR, or --blend FILE "
                         "--collections")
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
    from core.config import PANEL_FIELDS, ReconstructionConfig

    config = ReconstructionConfig(**{name: getattr(args, name) for name in PANEL_FIELDS})
    failed = 0
    for k, (name, folder, is_result) in enumerate(items):
        if not args.collections or k == 0:  # a fresh file per .blend
            bpy.ops.wm.read_homefile(use_empty=True)
        bpy.context.scene.airplanes.set_config(config)
        last = k == len(items) - 1
        blend = (args.blend_dir / f"{name}.blend" if args.blend_dir
                 else args.blend if last else None)
        png = args.png_dir / f"{name}.png" if args.png_dir else args.png
        try:
            done = _one(batch, args, folder, is_result, name, len(items), blend, png)
        except RuntimeError as exc:
            # Operator reports arrive as "Error: AirPlanes: ..."; say it once.
            text = str(exc).strip().removeprefix("Error: ").removeprefix("AirPlanes: ")
            who = f"{name}: " if len(items) > 1 else ""
            print(f"AirPlanes: failed: {who}{text}", file=sys.stderr)
            failed += 1
            if args.collections and last:
                _save_partial(batch, args.blend)
            continue
        print(f"AirPlanes: {done.planes} planes in collection '{done.collection}'"
              + (f" -> {done.blend}" if done.blend else "") + (f", {done.png}" if done.png else ""))
    return 1 if failed else 0


def _one(batch, args, folder: Path, is_result: bool, name: str, n: int, blend, png):
    kw = dict(samples=args.samples, resolution=tuple(args.resolution), clean=args.clean)
    if is_result:
        return batch.run_result(folder, blend, png=png, **kw)
    out = args.out / name if args.out and n > 1 else args.out
    return batch.run(folder, blend, png=png, output_dir=out, **kw)


def _save_partial(batch, blend: Path) -> None:
    """--collections whose last input failed: still save the collections the others made."""
    import bpy

    if any("airplanes_result" in c for c in bpy.data.collections):
        batch.save_blend_atomic(blend)
        print(f"AirPlanes: the other inputs' collections -> {blend}")


if __name__ == "__main__":
    # Under ``blender -b --python`` our arguments follow "--"; with the bpy module, sys.argv[1:].
    own = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    sys.exit(main(own))
