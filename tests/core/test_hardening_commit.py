"""Fault injection: a real worker SIGKILLed at each stage and at each step of the commit leaves
the result folder holding exactly the old result or the new one (issue #16)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from core.results.writer import CHECKPOINT_ENV, MANIFEST, RESULT_FILES, ResultWriter

FAST = ("--method", "geometry", "--max-keyframes", "4")
STAGES = ("read", "keyframes", "depth", "fusion", "mesh", "grouping", "planarize", "write")
COMMIT_STEPS = ("staged", "carried", "exchange", "exchanged")


def _start(repo_root, capture, out, *args, env=None, read=True) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "core", "reconstruct", str(capture), "--out",
                             str(out), *FAST, *args], cwd=repo_root,
                            stdout=subprocess.PIPE if read else subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, text=True, env=env)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.fixture(scope="module")
def old_result(repo_root, box_room_capture, tmp_path_factory) -> Path:
    """A finished result (8 cm voxels) with a user's file beside it."""
    out = tmp_path_factory.mktemp("old") / "out"
    proc = _start(repo_root, box_room_capture, out, "--voxel-size", "0.08")
    assert proc.wait(timeout=600) == 0
    (out / "notes.txt").write_text("the user's")
    return out


def _check_old_or_new(out: Path, old: dict[str, bytes]) -> str:
    now = _snapshot(out)
    results = {k: v for k, v in now.items() if k != "notes.txt"}
    if results == {k: v for k, v in old.items() if k != "notes.txt"}:
        return "old"
    manifest = json.loads(now[MANIFEST])["files"]
    assert set(results) == set(manifest) | {MANIFEST} and set(RESULT_FILES) <= set(manifest)
    assert all(len(now[k]) == size for k, size in manifest.items())
    report = json.loads(now["report.json"])
    assert report["complete"] and report["config"]["voxel_size"] == 0.1
    return "new"


def _after_kill(out: Path, old: dict[str, bytes]) -> str:
    state = _check_old_or_new(out, old)
    with ResultWriter(out) as writer:  # the next run repairs what the killed one left
        writer.abort()
    assert (out / "notes.txt").read_text() == "the user's"
    assert sorted(p.name for p in out.parent.iterdir()) == [".out.lock", "out"]
    assert _check_old_or_new(out, old) == state
    return state


@pytest.mark.slow
def test_sigkill_at_each_stage_and_commit_step(repo_root, box_room_capture, old_result,
                                               tmp_path):
    old = _snapshot(old_result)
    states = {}
    for point in STAGES + COMMIT_STEPS:
        out = tmp_path / point / "out"
        shutil.copytree(old_result, out)
        env = dict(os.environ, **({CHECKPOINT_ENV: point} if point in COMMIT_STEPS else {}))
        proc = _start(repo_root, box_room_capture, out, "--voxel-size", "0.1", env=env,
                      read=point in STAGES)
        if point in COMMIT_STEPS:  # it stops itself at that step: kill it there
            _, status = os.waitpid(proc.pid, os.WUNTRACED)
            assert os.WIFSTOPPED(status), f"{point}: the worker ended before the step"
        else:
            for raw in proc.stdout:
                if json.loads(raw).get("stage") == point:
                    break
            else:
                pytest.fail(f"the worker never reached stage {point}")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
        if proc.stdout is not None:
            proc.stdout.close()
        states[point] = _after_kill(out, old)
    assert states.pop("write") in ("old", "new")  # killed as it writes: either is whole
    assert states == {**{p: "old" for p in STAGES[:-1] + COMMIT_STEPS[:3]}, "exchanged": "new"}
