"""The package itself: what the zip holds, Blender's own validator and builder agree with it, and
the extension registers and unregisters cleanly."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import bpy

REPO = Path(__file__).resolve().parents[2]


def _blender_ext_cli() -> Path:
    """Blender's extension command line (``blender --command extension``), shipped with bpy."""
    return Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / \
        "blender_ext.py"


def test_zip_holds_the_extension_and_nothing_else(extension_zip):
    assert extension_zip.name == "airplanes-0.1.0.zip"
    names = zipfile.ZipFile(extension_zip).namelist()
    top = {n.split("/")[0] for n in names}
    assert {"blender_manifest.toml", "__init__.py", "core", "airplanes_blender",
            "operators"} <= top
    assert not top & {"tests", "tools", "docs", "dist", ".venv", ".venv-bpy42", ".git", ".ci",
                      "lab", "samples", "README.md", "requirements.txt", "pyproject.toml"}
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    assert "core/results/ply.py" in names and "airplanes_blender/job_runner.py" in names
    # Set Up Worker installs from this list: it ships, the development one does not.
    assert "requirements-worker.txt" in names


def test_blender_validates_the_zip(extension_zip):
    run = subprocess.run([sys.executable, str(_blender_ext_cli()), "validate", str(extension_zip)],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def test_blender_builder_packs_the_same_files(tmp_path):
    """``blender --command extension build`` reads the same paths_exclude_pattern."""
    # Both built now, from the same tree (the session's zip may be older than the tree).
    ours = subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"),
                           "--out-dir", str(tmp_path / "ours")], capture_output=True, text=True,
                          check=True).stdout.strip()
    (tmp_path / "theirs").mkdir()  # Blender 4.2's builder does not create it
    run = subprocess.run([sys.executable, str(_blender_ext_cli()), "build", "--source-dir",
                          str(REPO), "--output-dir", str(tmp_path / "theirs")],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    theirs = zipfile.ZipFile(tmp_path / "theirs" / Path(ours).name).namelist()
    ours = zipfile.ZipFile(ours).namelist()
    assert sorted(theirs) == sorted(ours)


def test_disable_and_enable_again(extension):
    assert bpy.types.VIEW3D_PT_airplanes.bl_category == "AirPlanes"
    bpy.ops.preferences.addon_disable(module=extension)
    try:
        assert extension not in bpy.context.preferences.addons
        assert not hasattr(bpy.types, "VIEW3D_PT_airplanes")
        assert not hasattr(bpy.types.Scene, "airplanes")
    finally:
        bpy.ops.preferences.addon_enable(module=extension)
    assert hasattr(bpy.types.Scene, "airplanes")
    assert bpy.context.scene.airplanes.method == "airplanes"
    assert bpy.ops.airplanes.import_result.poll()
