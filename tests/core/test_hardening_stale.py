"""Stale folders of killed runs (issue #16): ``python -m lab synth``'s staging folders and the
online mode's partial folders are removed by the next run, only when their owner marker says they
were a killed run's; everything else (a user's folders, a live run's) stays. Real subprocesses,
really SIGKILLed."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from core.results.stale import OWNER_MARKER, _start_time, read_owner
from lab.synth.generate import clean_stale, generate_scene

SYNTH = dict(preset="simple", size=(32, 24), renderer="raster")


def _wait_for(find, proc: subprocess.Popen, timeout: float = 300.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = find()
        if found:
            return found
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.05)
    raise AssertionError("timed out waiting for the run to get there")


def _marker(folder: Path, kind: str, pid: int, **extra) -> Path:
    folder.mkdir(parents=True)
    (folder / OWNER_MARKER).write_text(json.dumps({
        "kind": kind, "pid": pid, "host": socket.gethostname(), "started": _start_time(pid),
        **extra}))
    (folder / "data.txt").write_text("someone's")
    return folder


def _sleeper() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])


def test_a_killed_synth_runs_staging_is_removed_by_the_next_run(repo_root, tmp_path):
    out = tmp_path / "scene"
    proc = subprocess.Popen([sys.executable, "-m", "lab", "synth", str(out), "--seed", "1",
                             "--preset", "simple", "--renderer", "raster", "--frames", "300",
                             "--size", "64x48"], cwd=repo_root, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        staging = _wait_for(lambda: [p for p in tmp_path.glob(".scene.tmp-*")
                                     if any(p.glob("*.depth.png"))], proc)[0]
    finally:
        proc.kill()
        proc.wait()
    assert read_owner(staging)["pid"] == proc.pid and not out.exists()
    # Not the killed run's: a look-alike without a marker, and a live process's staging folder.
    foreign = tmp_path / ".scene.tmp-1-mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    live = _sleeper()
    try:
        alive = _marker(tmp_path / f".scene.tmp-{live.pid}-x", "synth-staging", live.pid,
                        out=str(out))
        run = subprocess.run([sys.executable, "-m", "lab", "synth", str(out), "--seed", "2",
                              "--preset", "simple", "--renderer", "raster", "--frames", "2",
                              "--size", "32x24"], cwd=repo_root, capture_output=True, text=True,
                             timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        assert not staging.exists()
        assert (foreign / "notes.txt").read_text() == "mine"
        assert (alive / "data.txt").is_file()
    finally:
        live.kill()
        live.wait()
    assert json.loads((out / "gt" / "report.json").read_text())["seed"] == 2
    assert not (out / OWNER_MARKER).exists()
    # Once its owner is dead, the next run removes that one too.
    generate_scene(out, 3, frames=2, **SYNTH)
    assert not alive.exists() and foreign.is_dir()


KILL_AFTER_OLD_MOVED = """
import os, signal, sys
from pathlib import Path
import lab.synth.generate as g
real = os.replace
def replace(a, b):
    real(a, b)
    if ".old-" in Path(b).parent.name:  # the old scene moved aside, the new one not yet in
        os.kill(os.getpid(), signal.SIGKILL)
g.os.replace = replace
g.generate_scene(sys.argv[1], 2, preset="simple", frames=2, size=(32, 24), renderer="raster")
"""


def test_synth_killed_between_its_renames_loses_nothing(repo_root, tmp_path):
    out = tmp_path / "scene"
    generate_scene(out, 1, frames=3, **SYNTH)
    (out / "notes.txt").write_text("mine")
    old_files = sorted(p.relative_to(out) for p in out.rglob("*"))
    proc = subprocess.run([sys.executable, "-c", KILL_AFTER_OLD_MOVED, str(out)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    assert not out.exists()  # the scene is aside, the user's notes in the staging folder
    done = clean_stale(tmp_path)
    assert "restored scene" in done and "put back notes.txt" in done
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == old_files
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "gt" / "report.json").read_text())["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_a_killed_online_runs_partials_are_removed_by_the_next_run(repo_root, box_room_capture,
                                                                   tmp_path):
    out = tmp_path / "out"
    (out / "partials" / "00002").mkdir(parents=True)
    (out / "partials" / "00002" / "kept.txt").write_text("mine")
    args = [sys.executable, "-m", "core", "reconstruct", str(box_room_capture), "--out", str(out),
            "--online", "--online-every", "2", "--max-keyframes", "8"]
    proc = subprocess.Popen(args, cwd=repo_root, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    try:
        for line in proc.stdout:  # killed once its first partial folder is announced
            if '"partial"' in line:
                first = Path(json.loads(line)["partial"]["out"])
                break
    finally:
        proc.kill()
        proc.wait()
    assert first.is_dir() and read_owner(first)["pid"] == proc.pid
    left = sorted(p.name for p in (out / "partials").iterdir())
    live = _sleeper()
    try:
        alive = _marker(out / "partials" / "00099", "online-partial", live.pid)
        other = _marker(out / "partials" / "00098", "synth-staging", proc.pid)  # not a partial
        run = subprocess.run(args, cwd=repo_root, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
    finally:
        live.kill()
        live.wait()
    after = sorted(p.name for p in (out / "partials").iterdir())
    assert after == ["00002", "00098", "00099"], (left, after)
    assert (out / "partials" / "00002" / "kept.txt").read_text() == "mine"
    assert (alive / "data.txt").is_file() and (other / "data.txt").is_file()
    assert (out / "planes.json").is_file()
