"""Creating the project's virtual environments (stdlib only: runs on a machine with only Python).

``.venv`` holds everything (requirements.txt: the worker's requirements-worker.txt, bpy, pytest,
ruff). ``ensure_worker_venv`` makes ``.venv-worker`` with only requirements-worker.txt, as the
extension's Set Up Worker button installs it. ``.venv-bpy42`` holds only bpy 4.2 LTS and pytest,
for running the Blender tests on the oldest supported Blender; its worker still runs in
``.venv``. ``.venv-peers`` holds Open3D for the speed benchmark only
(``tools/speed.py``): a peer measured against, never a dependency of the product.
"""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BPY42 = "bpy==4.2.0"
# 0.19, not 0.20: 0.20.0's legacy ScalableTSDFVolume returns an almost empty mesh (38 vertices on
# 7-Scenes RedKitchen at 4 cm, none at 2 cm); 0.19's legacy class works.
OPEN3D_PEER = "open3d-cpu==0.19.0"


def _python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if sys.platform == "win32" else "bin/python")


def torch_argv(python: Path, requirements: list[str], torch_index: str) -> list[str]:
    """pip's argument list that installs torch alone from ``torch_index`` (e.g. the CPU-only
    wheel index), before the other requirements come from the default index."""
    torch = [r for r in requirements if re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0] == "torch"]
    return [str(python), "-m", "pip", "install", "-q", "--index-url", torch_index,
            *(torch or ["torch"])]


def ensure_venv(name: str, requirements: list[str], interpreter: str | None = None,
                torch_index: str | None = None) -> Path:
    """Create ``REPO/name`` with ``requirements`` installed, unless it already has exactly those.

    A stamp file records what was installed, so a second call costs nothing. ``torch_index``:
    a wheel index URL that torch alone is installed from first (the CPU-only build).
    """
    venv = REPO / name
    stamp = venv / ".airplanes-requirements"
    # The index joins the stamp only when given: a default install keeps its old stamp.
    stamped = requirements + ([f"--torch-index {torch_index}"] if torch_index else [])
    want = hashlib.sha256("\n".join(stamped).encode()).hexdigest()
    python = _python(venv)
    if python.exists() and stamp.exists() and stamp.read_text() == want:
        return python
    if not python.exists():
        print(f"creating {venv}", flush=True)
        subprocess.run([interpreter or sys.executable, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    if torch_index:
        print(f"installing torch into {venv} from {torch_index}", flush=True)
        subprocess.run(torch_argv(python, requirements, torch_index), check=True)
    print(f"installing into {venv}: {' '.join(requirements)}", flush=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", *requirements], check=True)
    stamp.write_text(want)
    return python


def read_requirements(path: Path) -> list[str]:
    """The requirement lines of ``path``, with ``-r other.txt`` includes expanded in place."""
    out: list[str] = []
    for line in path.read_text().splitlines():
        spec = line.split("#")[0].strip()
        if spec.startswith("-r"):
            out += read_requirements(path.parent / spec[2:].strip())
        elif spec:
            out.append(spec)
    return out


def main_requirements() -> list[str]:
    """requirements.txt: the worker's requirements plus bpy, pytest and ruff."""
    return read_requirements(REPO / "requirements.txt")


def worker_requirements() -> list[str]:
    """requirements-worker.txt: what the worker imports, as the extension's Set Up button
    installs it."""
    return read_requirements(REPO / "requirements-worker.txt")


def ensure_main_venv(torch_index: str | None = None) -> Path:
    return ensure_venv(".venv", main_requirements(), interpreter=find_python311(),
                       torch_index=torch_index)


def ensure_worker_venv(name: str = ".venv-worker", torch_index: str | None = None) -> Path:
    """A venv with only the worker's requirements (any Python 3.10+: no bpy in it)."""
    return ensure_venv(name, worker_requirements(), torch_index=torch_index)


def ensure_bpy42_venv() -> Path:
    return ensure_venv(".venv-bpy42", [BPY42, "pytest>=8"], interpreter=find_python311())


def ensure_peers_venv() -> Path:
    """``.venv-peers`` with Open3D (CPU build), for ``python -m lab speed --peer-python``."""
    return ensure_venv(".venv-peers", [OPEN3D_PEER], interpreter=find_python311())


def find_python311() -> str:
    """bpy wheels exist for one Python version per Blender release; 4.2 to 5.0 need Python 3.11."""
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    for name in ("python3.11", "python311"):
        try:
            out = subprocess.run([name, "-c", "import sys; print(sys.executable)"],
                                 capture_output=True, text=True, check=True)
            return out.stdout.strip()
        except (OSError, subprocess.CalledProcessError):
            continue
    raise SystemExit("Python 3.11 is needed (the bpy module is built for it); install python3.11")
