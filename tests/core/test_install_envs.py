"""tools/envs.py: the terminal install reads the same worker requirements as the extension's
Set Up Worker button, and the torch index option reaches pip's argument list."""

from __future__ import annotations

import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))

import envs  # noqa: E402


def test_requirements_txt_includes_the_worker_requirements_in_place():
    worker = envs.worker_requirements()
    main = envs.main_requirements()
    assert main[:len(worker)] == worker
    assert {"bpy", "pytest"} <= {r.split("=")[0].split(">")[0] for r in main[len(worker):]}
    names = {r.split(">")[0].split("=")[0] for r in worker}
    assert names == {"torch", "numpy", "scikit-image", "scipy", "opencv-python-headless"}


def test_read_requirements_expands_nested_includes(tmp_path):
    (tmp_path / "a.txt").write_text("# comment\nnumpy>=1  # why\n")
    (tmp_path / "b.txt").write_text("-r a.txt\n\nbpy==5\n")
    assert envs.read_requirements(tmp_path / "b.txt") == ["numpy>=1", "bpy==5"]


def test_torch_index_reaches_pip():
    worker = envs.worker_requirements()
    argv = envs.torch_argv(Path("/py"), worker, "https://example/cpu")
    assert argv[argv.index("--index-url") + 1] == "https://example/cpu"
    assert [a for a in argv if a.startswith("torch")] == [r for r in worker
                                                          if r.startswith("torch")]
    assert not any(a.startswith(("numpy", "scipy")) for a in argv)
