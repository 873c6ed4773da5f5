"""Blender tests: the real ``bpy`` module, with the extension installed from its built zip exactly
as a user installs it (``extensions.package_install_files`` into the "User Default" repository).

Blender reads its user folders when ``bpy`` is first imported, so ``BLENDER_USER_RESOURCES`` is
pointed at a throw-away folder before that: the tests never touch the real ~/.config/blender.
The installed extension does not sit next to the repository's ``.venv``, so the worker's Python
comes from ``AIRPLANES_PYTHON`` (set here to ``.venv/bin/python`` unless already set): the bpy 4.2
environment has no torch.
"""

from __future__ import annotations

import atexit
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
EXTENSION = "bl_ext.user_default.airplanes"

_USER_DIR = tempfile.mkdtemp(prefix="airplanes-blender-user-")
atexit.register(shutil.rmtree, _USER_DIR, True)
os.environ["BLENDER_USER_RESOURCES"] = _USER_DIR
_VENV_PYTHON = REPO / ".venv" / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
if not os.environ.get("AIRPLANES_PYTHON") and _VENV_PYTHON.exists():
    os.environ["AIRPLANES_PYTHON"] = str(_VENV_PYTHON)
if str(REPO) not in sys.path:
    # core.results.ply, to write result folders the way the worker does
    sys.path.insert(0, str(REPO))

bpy = pytest.importorskip("bpy")


def _ext(module: str = ""):
    return importlib.import_module(f"{EXTENSION}.{module}" if module else EXTENSION)


@pytest.fixture(scope="session")
def extension_zip(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("dist")
    run = subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"),
                          "--out-dir", str(out)], capture_output=True, text=True, check=True)
    return Path(run.stdout.strip())


@pytest.fixture(scope="session", autouse=True)
def extension(extension_zip: Path) -> str:
    """Install and enable the built zip once per session; return the add-on's module name."""
    if not bpy.utils.user_resource("EXTENSIONS").startswith(_USER_DIR):
        pytest.exit("bpy was imported before tests/blender/conftest.py could isolate Blender's "
                    "user folders; run the Blender tests in their own pytest process")
    result = bpy.ops.extensions.package_install_files(
        filepath=str(extension_zip), repo="user_default", enable_on_install=True)
    assert result == {"FINISHED"}
    assert EXTENSION in bpy.context.preferences.addons, "the extension did not enable"
    return EXTENSION


@pytest.fixture(autouse=True)
def empty_scene():
    """Every test starts from an empty file (preferences and add-ons stay as installed)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield
    _ext("airplanes_blender.reconstruction").cancel_active()


@pytest.fixture
def ext():
    """``ext("airplanes_blender.job_runner")``: a module of the installed extension."""
    return _ext


@pytest.fixture
def counts():
    """``counts()``: the number of each kind of datablock an import makes (and a failed one
    must not)."""
    return _counts


def _counts() -> dict[str, int]:
    return {"objects": len(bpy.data.objects), "meshes": len(bpy.data.meshes),
            "materials": len(bpy.data.materials), "collections": len(bpy.data.collections),
            "scene_children": len(bpy.context.scene.collection.children)}


def _worker_python() -> str:
    return os.environ.get("AIRPLANES_PYTHON") or sys.executable


@pytest.fixture(scope="session")
def worker_python() -> str:
    """The interpreter with the worker's dependencies (a missing one fails the test: these tests
    exist to run the real worker)."""
    probe = subprocess.run([_worker_python(), "-c", "import torch, skimage, cv2, scipy"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.fail(f"{_worker_python()} lacks the worker's dependencies: set AIRPLANES_PYTHON")
    return _worker_python()


@pytest.fixture
def write_result():
    """``write_result(folder, planes, vertices, faces, plane_id)``: a real result folder."""
    return _write_result


def _write_result(folder: Path, planes: list[dict], vertices, faces, plane_id,
                 capture: str = "/captures/test-room") -> Path:
    """A result folder as the worker writes it: planar_mesh.ply + planes.json (real files)."""
    from core.results.ply import write_ply

    folder.mkdir(parents=True, exist_ok=True)
    plane_id = np.asarray(plane_id, np.int32)
    rgb = np.full((len(plane_id), 3), 200, np.uint8)
    write_ply(folder / "planar_mesh.ply", vertices, faces,
              {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2], "plane_id": plane_id})
    (folder / "planes.json").write_text(json.dumps(
        {"version": 1, "capture": capture, "method": "geometry", "planes": planes}))
    return folder


def _grid(origin, u, v, nu: int, nv: int):
    """A (nu x nv) vertex grid spanned by ``u``, ``v``: vertices and triangle faces."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    verts = (np.asarray(origin) + i.reshape(-1, 1) * np.asarray(u)
             + j.reshape(-1, 1) * np.asarray(v))
    idx = np.arange(nu * nv).reshape(nu, nv)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                            np.stack([a, c, d], -1).reshape(-1, 3)])
    return verts, faces


@pytest.fixture
def room_result(tmp_path):
    """Floor z=0 (3x3 grid), wall x=0 (3x2 grid), an unnamed plane y=2 (2x2), a stray vertex
    with no plane and one face across floor and wall (belongs to neither)."""
    parts = [_grid((0, 0, 0), (1, 0, 0), (0, 1, 0), 3, 3),
             _grid((0, 0, 0.5), (0, 1, 0), (0, 0, 1), 3, 2),
             _grid((0, 2, 0), (1, 0, 0), (0, 0, 1), 2, 2)]
    vertices, faces, plane_id = [], [], []
    base = 0
    for pid, (v, f) in enumerate(parts):
        vertices.append(v)
        faces.append(f + base)
        plane_id += [pid] * len(v)
        base += len(v)
    vertices.append([[5.0, 5.0, 5.0]])
    plane_id.append(-1)
    faces.append([[0, 9, 1]])  # floor, wall, floor: mixed, dropped
    vertices, faces = np.concatenate(vertices), np.concatenate(faces)
    planes = [
        {"id": 0, "normal": [0, 0, 1], "offset": 0.0, "centroid": [1, 1, 0], "area": 4.0,
         "vertex_count": 9, "color": [0.9, 0.2, 0.1], "kind": "floor"},
        {"id": 1, "normal": [1, 0, 0], "offset": 0.0, "centroid": [0, 1, 1], "area": 2.0,
         "vertex_count": 6, "color": [0.1, 0.6, 0.9], "kind": "wall"},
        {"id": 2, "normal": [0, -1, 0], "offset": 2.0, "centroid": [0.5, 2, 0.5], "area": 1.0,
         "vertex_count": 4, "color": [0.3, 0.8, 0.2], "kind": ""},
    ]
    return _write_result(tmp_path / "result", planes, vertices, faces, plane_id)


@pytest.fixture(scope="session")
def box_room_capture(worker_python, tmp_path_factory) -> Path:
    """The box room of tests/box_room.py, written by the worker's interpreter (it needs OpenCV,
    which the bpy 4.2 environment lacks)."""
    folder = tmp_path_factory.mktemp("box_room")
    subprocess.run([worker_python, "-c",
                    "import sys, pathlib; from tests.box_room import write_box_room_capture; "
                    "write_box_room_capture(pathlib.Path(sys.argv[1]))", str(folder)],
                   cwd=REPO, check=True, capture_output=True)
    return folder
