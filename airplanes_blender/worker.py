"""Where the worker runs and with which command line (no ``bpy`` here).

The worker is ``python -m core reconstruct CAPTURE --out DIR ...`` run from the extension's root
folder, the one holding ``core/`` next to ``airplanes_blender/``: the installed extension ships
the engine, and the interpreter only has to bring the engine's dependencies (torch,
scikit-image...).

Which interpreter, first match wins:

1. the path set in the extension's preferences ("Worker Python"), when not empty;
2. the environment that the preferences' *Set Up Worker* button made in the extension's user
   folder (``worker_setup.py``), when it exists;
3. ``.venv/bin/python`` (``.venv\\Scripts\\python.exe`` on Windows) next to the extension's source,
   i.e. the repository's own environment when Blender runs the extension from a checkout;
4. the environment variable ``AIRPLANES_PYTHON``;
5. ``sys.executable``: Blender's own Python (or the Python that imported the bpy module), which
   only works when the engine's dependencies are installed into it.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

from ..core.config import ReconstructionConfig

ENV_PYTHON = "AIRPLANES_PYTHON"


def extension_root() -> Path:
    """The folder that holds ``core/``, ``airplanes_blender/`` and ``blender_manifest.toml``."""
    return Path(__file__).resolve().parent.parent


def _venv_python(root: Path) -> Path:
    if os.name == "nt":
        return root / ".venv" / "Scripts" / "python.exe"
    return root / ".venv" / "bin" / "python"


def _absolute(python: str) -> str:
    # The worker starts in the extension's folder, where a relative path would mean something
    # else: anchor it to the current folder now. A bare name ("python3") is looked up on PATH.
    python = os.path.expanduser(python.strip())
    if os.sep in python or (os.altsep and os.altsep in python):
        return os.path.abspath(python)
    return shutil.which(python) or python


def resolve_python(configured: str = "", created: str | os.PathLike | None = None
                   ) -> tuple[str, str]:
    """``(interpreter, where it came from)`` following the order in this module's docstring;
    ``created`` is the interpreter of the environment Set Up Worker makes (may not exist)."""
    if configured.strip():
        return _absolute(configured), "preferences"
    if created is not None and Path(created).exists():
        return str(created), "Set Up Worker environment"
    venv = _venv_python(extension_root())
    if venv.exists():
        return str(venv), "repository .venv"
    if os.environ.get(ENV_PYTHON, "").strip():
        return _absolute(os.environ[ENV_PYTHON]), ENV_PYTHON
    return sys.executable, "Blender's Python"


def reconstruct_command(python: str, capture: str | os.PathLike, out: str | os.PathLike,
                        config: ReconstructionConfig | None = None) -> list[str]:
    """The worker's argument list (for ``subprocess``, never a shell string): the options of
    ``config`` that differ from the defaults, which the worker shares (core/config.py)."""
    argv = [python, "-m", "core", "reconstruct", str(capture), "--out", str(out)]
    return argv + (config or ReconstructionConfig()).to_argv()


def worker_env() -> dict[str, str]:
    """The worker's environment: Blender's, less what would point the venv at Blender's Python."""
    env = dict(os.environ)
    env.pop("PYTHONHOME", None)
    env["PYTHONUNBUFFERED"] = "1"  # progress lines as they happen, not when a buffer fills
    env["PYTHONIOENCODING"] = "utf-8"
    return env
