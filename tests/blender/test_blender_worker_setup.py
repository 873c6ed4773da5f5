"""Set Up Worker and Check Worker in the preferences, in real bpy with real child processes.

What a download would install is not fetched here (torch is several GB and these machines cannot
reach the CPU-only index): the tests check that the preferences' choices reach pip's argument
list, that an index pip cannot reach fails with pip's own words and leaves nothing behind, that
cancel stops the child and removes the half-made environment, and that Check Worker reports the
real worker's versions and device, and what a bare Python lacks.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import venv as stdlib_venv
from pathlib import Path

import bpy
import pytest


@pytest.fixture
def prefs(ext):
    """The extension's preferences, put back as they were after the test."""
    p = ext("airplanes_blender.preferences").preferences()
    saved = (p.python_path, p.base_python, p.torch_build, p.torch_index_url)
    online = bpy.context.preferences.system.use_online_access
    yield p
    p.python_path, p.base_python, p.torch_build, p.torch_index_url = saved
    bpy.context.preferences.system.use_online_access = online
    ext("airplanes_blender.preferences").cancel_setup()


@pytest.fixture
def bare_python(tmp_path_factory) -> Path:
    """A Python with nothing but the standard library (a venv without pip)."""
    folder = tmp_path_factory.mktemp("bare-venv")
    stdlib_venv.create(folder, with_pip=False)
    return folder / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def test_offline_is_refused_with_what_to_do(ext, prefs):
    bpy.context.preferences.system.use_online_access = False
    assert not bpy.app.online_access
    venv = ext("airplanes_blender.preferences").created_venv()
    with pytest.raises(RuntimeError, match="allow online access"):
        bpy.ops.airplanes.setup_worker()
    assert not venv.exists() and not venv.with_name(venv.name + ".partial").exists()


def test_torch_index_choice_reaches_pips_argument_list(ext, prefs):
    mod = ext("airplanes_blender.preferences")
    bpy.context.preferences.system.use_online_access = True
    prefs.torch_build = "CPU"
    prefs.torch_index_url = "https://download.pytorch.org/whl/cpu"
    job = mod.new_setup(bpy.context)
    assert job.steps[0].argv[:3] == [sys.executable, "-m", "venv"]  # Blender's own Python
    torch_step = job.steps[1].argv
    assert torch_step[torch_step.index("--index-url") + 1] == prefs.torch_index_url
    assert torch_step[-1].startswith("torch") and "numpy>=1.26" not in torch_step
    rest = job.steps[2].argv
    assert "--index-url" not in rest  # everything else from the default index
    names = {r.split(">")[0].split("=")[0] for r in rest[rest.index("off") + 1:]}
    assert names == {"torch", "numpy", "scikit-image", "scipy", "opencv-python-headless"}
    assert not names & {"bpy", "pytest", "ruff"}
    prefs.torch_build = "DEFAULT"
    job = mod.new_setup(bpy.context)
    assert len(job.steps) == 2 and not any("--index-url" in s.argv for s in job.steps)
    prefs.base_python = "/no/such/python3"
    with pytest.raises(Exception, match="Base Python not found"):
        mod.new_setup(bpy.context)


def test_unreachable_index_fails_with_pips_words_and_leaves_nothing(ext, prefs):
    """The real steps: Blender's Python makes the venv, pip then fails on an index it cannot
    reach; the half-made environment is removed and the worker's Python is unchanged."""
    mod = ext("airplanes_blender.preferences")
    bpy.context.preferences.system.use_online_access = True
    prefs.torch_build = "CPU"
    prefs.torch_index_url = "http://127.0.0.1:9/simple"  # nothing listens on the discard port
    before = mod.worker_python()
    venv = mod.created_venv()
    env = {"PIP_RETRIES": "0", "PIP_TIMEOUT": "2"}
    os.environ.update(env)
    try:
        with pytest.raises(RuntimeError, match="installing torch failed"):
            bpy.ops.airplanes.setup_worker()
    finally:
        for key in env:
            os.environ.pop(key)
    assert not venv.exists() and not venv.with_name(venv.name + ".partial").exists()
    assert mod.worker_python() == before
    assert any("Last set-up: installing torch failed" in line
               for line in mod.status_lines(*before))


@pytest.mark.skipif(sys.platform == "win32", reason="process groups are POSIX")
def test_cancel_stops_the_step_and_removes_the_partial_environment(ext, prefs, tmp_path):
    setup = ext("airplanes_blender.worker_setup")
    target = tmp_path / "worker-venv"
    # A step that would run for a minute: cancel must not wait for it.
    job = setup.SetupJob(sys.executable, target, ["numpy"])
    job.steps.insert(1, setup.Step("waiting", [sys.executable, "-c",
                                               "import time; time.sleep(60)"]))
    job.start()
    deadline = time.monotonic() + 60
    while job.running and job.index < 1 and time.monotonic() < deadline:
        job.poll(timeout=0.1)
    assert job.running and job.step.label == "waiting"
    assert job.partial.is_dir()  # the venv step made it
    pid = job._job.pid
    t0 = time.monotonic()
    job.cancel()
    assert time.monotonic() - t0 < 10
    assert job.result.status == "cancelled"
    assert not job.partial.exists() and not target.exists()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_finished_environment_takes_its_name_and_is_the_worker(ext, prefs, tmp_path,
                                                              monkeypatch):
    """Steps that succeed (a venv, then a step that needs no network): the partial folder is
    renamed, and the worker's Python resolves to it after the preferences' own path."""
    setup = ext("airplanes_blender.worker_setup")
    worker = ext("airplanes_blender.worker")
    target = tmp_path / "worker-venv"
    job = setup.SetupJob(sys.executable, target, [])
    job.steps[1:] = [setup.Step("checking", [str(setup.venv_python(job.partial)), "-c",
                                             "import venv"])]
    result = job.run_to_end()
    assert result.ok, result.message
    assert setup.venv_python(target).exists() and not job.partial.exists()
    monkeypatch.setenv("AIRPLANES_PYTHON", "/env/python")
    created = setup.venv_python(target)
    assert worker.resolve_python("", created) == (str(created), "Set Up Worker environment")
    assert worker.resolve_python("/prefs/python", created)[1] == "preferences"
    assert worker.resolve_python("", tmp_path / "none" / "python")[1] == "AIRPLANES_PYTHON"


def test_check_worker_reports_versions_and_device(ext, prefs, worker_python):
    prefs.python_path = worker_python
    assert bpy.ops.airplanes.check_worker() == {"FINISHED"}
    report = ext("airplanes_blender.preferences").check()
    assert report.ok and report.device.startswith(("cpu", "cuda"))
    probe = subprocess.run([worker_python, "-c", "import torch, cv2; print(torch.__version__, "
                            "cv2.__version__)"], capture_output=True, text=True, check=True)
    torch_version, cv2_version = probe.stdout.split()
    assert report.versions["torch"] == torch_version
    assert report.versions["opencv"] == cv2_version
    assert set(report.versions) >= {"numpy", "scikit-image", "scipy", "core"}
    assert report.lines()[0].startswith("Worker OK on ")


def test_preferences_say_what_is_missing(ext, prefs, bare_python):
    mod = ext("airplanes_blender.preferences")
    prefs.python_path = str(bare_python)
    with pytest.raises(RuntimeError, match="Missing: torch, numpy, scikit-image, scipy, opencv"):
        bpy.ops.airplanes.check_worker()
    lines = mod.status_lines(*mod.worker_python())
    assert lines[0] == f"Worker cannot run with {bare_python}"
    assert "Set Up Worker" in lines[1]
    prefs.python_path = "/no/such/python3"
    lines = mod.status_lines(*mod.worker_python())
    assert any("Worker Python not found: /no/such/python3" in line for line in lines)


def test_reconstruct_without_the_packages_says_what_to_press(prefs, bare_python,
                                                             box_room_capture, tmp_path, counts):
    prefs.python_path = str(bare_python)
    settings = bpy.context.scene.airplanes
    settings.capture_path, settings.output_dir = str(box_room_capture), str(tmp_path / "out")
    before = counts()
    with pytest.raises(RuntimeError, match="No module named .*press Set Up Worker"):
        bpy.ops.airplanes.reconstruct()
    assert counts() == before and settings.status == "FAILED"


def test_check_runs_as_a_job_that_does_not_block(ext, worker_python):
    """What Check Worker follows from its timer: the probe starts at once and is polled."""
    setup = ext("airplanes_blender.worker_setup")
    t0 = time.monotonic()
    job = setup.start_check(worker_python)
    assert time.monotonic() - t0 < 1.0 and job.running
    polls = 0
    while job.result is None:
        job.poll(timeout=0.05)
        polls += 1
    assert polls > 1
    assert setup.check_report(job, worker_python).ok
    job = setup.start_check(worker_python)
    job.cancel()
    assert setup.check_report(job, worker_python).problems == ["check cancelled"]
    missing = setup.start_check("/no/such/python3")
    assert isinstance(missing, setup.WorkerReport) and not missing.ok
