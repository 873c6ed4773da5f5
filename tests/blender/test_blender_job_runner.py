"""The job runner against real child processes.

The children here are small ``python -c`` programs that speak the worker's protocol: they test the
runner itself (parsing, non-blocking reads, error surfacing, cancelling a process group), not the
worker, which tests/blender/test_blender_reconstruct.py runs for real.
"""

from __future__ import annotations

import json
import os
import sys
import textwrap
import time

import pytest


def _program(source: str) -> list[str]:
    return [sys.executable, "-c", textwrap.dedent(source)]


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting to be reaped by init counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


def _wait_gone(pid: int, seconds: float = 5.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_progress_lines_are_parsed_and_noise_ignored(ext):
    runner = ext("airplanes_blender.job_runner")
    job = runner.WorkerJob(_program("""
        import json
        print("some library chatter")
        for i, stage in enumerate(["read", "fusion", "grouping"]):
            print(json.dumps({"type": "progress", "stage": stage, "progress": i / 3,
                              "message": stage + " ..."}), flush=True)
        print("{not json")
        print(json.dumps({"type": "done", "out": "/tmp/x", "summary": {"planes": 7}}))
    """))
    seen = []
    result = job.run_to_end(on_message=seen.append, timeout=30)
    assert [m.stage for m in seen if m.type == "progress"] == ["read", "fusion", "grouping"]
    assert seen[1].progress == pytest.approx(1 / 3, abs=1e-6)
    assert result.ok and result.status == "done" and result.returncode == 0
    assert result.out == "/tmp/x" and result.summary == {"planes": 7}
    assert job.progress == 1.0


def test_poll_does_not_block(ext):
    runner = ext("airplanes_blender.job_runner")
    job = runner.WorkerJob(_program("""
        import json, time
        print(json.dumps({"type": "progress", "stage": "fusion", "progress": 0.5}), flush=True)
        time.sleep(30)
    """)).start()
    try:
        deadline = time.monotonic() + 20
        while job.stage != "fusion" and time.monotonic() < deadline:
            job.poll(timeout=0.1)
        assert job.stage == "fusion" and job.progress == 0.5
        t0 = time.perf_counter()
        for _ in range(20):
            assert job.poll() == []
        assert time.perf_counter() - t0 < 0.5  # 20 polls while the child sleeps: no waiting
        assert job.running and job.result is None
    finally:
        job.cancel(grace=1.0)


def test_error_line_is_surfaced(ext):
    runner = ext("airplanes_blender.job_runner")
    job = runner.WorkerJob(_program("""
        import json, sys
        print(json.dumps({"type": "progress", "stage": "read", "progress": 0.0}))
        print(json.dumps({"type": "error", "stage": "read",
                          "message": "frame-000003.pose.txt: not a rigid transform"}))
        sys.exit(1)
    """))
    result = job.run_to_end(timeout=30)
    assert result.status == "error" and result.returncode == 1
    assert result.message == "read: frame-000003.pose.txt: not a rigid transform"


def test_crash_without_error_line_reports_stderr_tail(ext):
    runner = ext("airplanes_blender.job_runner")
    job = runner.WorkerJob(_program("""
        import sys
        for i in range(100):
            print(f"noise {i}", file=sys.stderr)
        print("ModuleNotFoundError: No module named 'torch'", file=sys.stderr)
        sys.exit(3)
    """), stderr_lines=10)
    result = job.run_to_end(timeout=30)
    assert result.status == "error" and result.returncode == 3
    assert "exited with code 3" in result.message
    assert "No module named 'torch'" in result.message
    assert result.stderr_tail.splitlines()[-1].endswith("No module named 'torch'")
    assert len(result.stderr_tail.splitlines()) == 10  # only the tail is kept


def test_cancel_kills_the_whole_process_group(ext):
    runner = ext("airplanes_blender.job_runner")
    # The child starts a grandchild, then ignores SIGTERM: only the group SIGKILL ends both.
    job = runner.WorkerJob(_program("""
        import json, signal, subprocess, sys, time
        child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print(json.dumps({"type": "progress", "stage": "fusion", "progress": 0.1,
                          "message": str(child.pid)}), flush=True)
        time.sleep(120)
    """)).start()
    deadline = time.monotonic() + 20
    while not job.message and time.monotonic() < deadline:
        job.poll(timeout=0.1)
    grandchild = int(job.message)
    assert _alive(job.pid) and _alive(grandchild)
    t0 = time.monotonic()
    job.cancel(grace=0.5)
    assert time.monotonic() - t0 < 10
    assert job.result is not None and job.result.status == "cancelled"
    assert not job.running
    assert _wait_gone(job.pid) and _wait_gone(grandchild), "a process of the group survived"


def test_missing_interpreter_fails_to_start(ext, tmp_path):
    runner = ext("airplanes_blender.job_runner")
    with pytest.raises(runner.WorkerStartError, match="could not start"):
        runner.WorkerJob([str(tmp_path / "no-such-python"), "-m", "core"]).start()


def test_parse_line_accepts_only_protocol_objects(ext):
    parse = ext("airplanes_blender.job_runner").parse_line
    assert parse(json.dumps({"type": "progress", "stage": "a", "progress": 2})).progress == 1.0
    assert parse(json.dumps({"type": "other"})) is None
    assert parse("[1, 2]") is None and parse("plain text") is None and parse("{broken") is None


def test_worker_command_is_an_argument_list(ext, tmp_path):
    worker = ext("airplanes_blender.worker")
    from core.config import ReconstructionConfig

    config = ReconstructionConfig(voxel_size=0.05, max_depth=2.5, max_keyframes=40)
    argv = worker.reconstruct_command("/py", tmp_path / "cap ture", tmp_path / "out", config)
    assert argv[:5] == ["/py", "-m", "core", "reconstruct", str(tmp_path / "cap ture")]
    assert argv[argv.index("--out") + 1] == str(tmp_path / "out")
    assert argv[argv.index("--voxel-size") + 1] == "0.05"
    assert argv[argv.index("--max-depth") + 1] == "2.5"
    assert argv[argv.index("--max-keyframes") + 1] == "40"
    assert "--max-keyframes" not in worker.reconstruct_command("/py", "c", "o")
    assert (worker.extension_root() / "core" / "__main__.py").is_file()


def test_worker_python_resolution_order(ext, monkeypatch):
    import bpy

    prefs_mod = ext("airplanes_blender.preferences")
    prefs = prefs_mod.preferences()
    assert prefs is not None
    monkeypatch.setenv("AIRPLANES_PYTHON", "/env/python")
    prefs.python_path = ""
    try:
        # Installed from the zip, the extension has no .venv beside it: the variable is next.
        assert prefs_mod.worker_python() == ("/env/python", "AIRPLANES_PYTHON")
        prefs.python_path = "/prefs/python"
        assert prefs_mod.worker_python() == ("/prefs/python", "preferences")
        # The worker starts in the extension's folder: relative paths are anchored here first.
        prefs.python_path = ""
        monkeypatch.setenv("AIRPLANES_PYTHON", "venv/bin/python")
        assert prefs_mod.worker_python()[0] == os.path.abspath("venv/bin/python")
        monkeypatch.delenv("AIRPLANES_PYTHON")
        prefs.python_path = ""
        assert prefs_mod.worker_python()[0] == sys.executable
    finally:
        prefs.python_path = ""
    assert bpy.context.preferences.addons[ext().__name__].preferences == prefs
