"""``python -m core batch``: real worker subprocesses on small box-room captures."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.batch.local import fits
from core.batch.plan import BatchError, Job, gather_captures, is_complete, unique_names
from core.config import ReconstructionConfig
from tests.box_room import write_box_room_capture

GEOMETRY = ["--method", "geometry"]


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> dict[str, Path]:
    """Two good 8-frame box rooms and one whose fourth depth image is not an image."""
    root = tmp_path_factory.mktemp("captures")
    found = {name: write_box_room_capture(root / name, n_frames=8) for name in ("a", "b", "bad")}
    (found["bad"] / "frame-000003.depth.png").write_bytes(b"not a png")
    return found


def batch(repo_root, *args, timeout=600, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "core", "batch", *map(str, args)],
                          cwd=repo_root, capture_output=True, text=True, timeout=timeout, **kw)


def rows(out: Path) -> dict[str, dict]:
    data = json.loads((out / "batch.json").read_text())
    return {Path(r["capture"]).name: r for r in data["captures"]}


def test_a_corrupt_capture_fails_alone_and_a_rerun_skips_the_rest(repo_root, captures,
                                                                    tmp_path):
    out = tmp_path / "out"
    proc = batch(repo_root, captures["a"], captures["bad"], captures["b"], "--out", out,
                 *GEOMETRY)
    assert proc.returncode == 1, proc.stderr
    got = rows(out)
    assert [got[n]["status"] for n in ("a", "bad", "b")] == ["done", "failed", "done"]
    assert "frame-000003.depth.png" in got["bad"]["error"]
    for name in ("a", "b"):
        row = got[name]
        assert row["planes"] >= 5 and row["area"] > 10 and row["error"] is None
        assert row["peak_memory"] > 100 * 2**20 and row["seconds"] > 0
        assert (out / name / "report.json").is_file()
    assert not (out / "bad" / "report.json").exists()
    table = (out / "batch.md").read_text()
    assert table.count("| `") == 3 and "depth.png" in table
    assert "failed bad:" in proc.stderr and "done a:" in proc.stderr

    again = batch(repo_root, captures["a"], captures["bad"], captures["b"], "--out", out,
                  *GEOMETRY)
    got = rows(out)
    assert [got[n]["status"] for n in ("a", "bad", "b")] == ["skipped", "failed", "skipped"]
    assert got["a"]["planes"] >= 5 and again.returncode == 1
    # Other parameters are another result: redone, and --force redoes a complete one.
    config = ReconstructionConfig(method="geometry")
    assert is_complete(out / "a", captures["a"], config)
    assert not is_complete(out / "a", captures["a"], ReconstructionConfig(method="geometry",
                                                                          voxel_size=0.05))
    assert not is_complete(out / "a", captures["b"], config)


@pytest.mark.slow
def test_interrupted_batch_then_rerun_redoes_only_the_unfinished(repo_root, captures, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "core", "batch", str(captures["a"]),
                             str(captures["b"]), "--out", str(out), "--workers", "1",
                             *GEOMETRY], cwd=repo_root, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:  # the first capture finished, the second one's worker is running
        if line.startswith("batch: 1/2") and "1 running" in line:
            break
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, rest
    got = rows(out)
    assert got["a"]["status"] == "done"
    assert got["b"]["status"] == "failed" and got["b"]["error"].startswith("cancelled")
    assert not (out / "b" / "report.json").exists()  # nothing half-written
    assert not (out / "b").exists() or not list((out / "b").glob(".staging*"))
    assert not list(out.glob(".b.staging*"))  # the writer stages beside the result folder

    again = batch(repo_root, captures["a"], captures["b"], "--out", out, "--workers", "1",
                  *GEOMETRY)
    assert again.returncode == 0, again.stderr
    got = rows(out)
    assert (got["a"]["status"], got["b"]["status"]) == ("skipped", "done")


def test_timeout_and_a_crashing_worker_fail_their_capture(repo_root, captures, tmp_path):
    proc = batch(repo_root, captures["a"], "--out", tmp_path / "t", "--timeout", "0.5",
                 *GEOMETRY)
    assert proc.returncode == 1
    assert rows(tmp_path / "t")["a"]["error"].startswith("timed out after 0.5 s")
    # A worker interpreter that dies from a signal: the capture fails with the signal's name.
    crash = tmp_path / "crash.sh"
    crash.write_text("#!/bin/sh\necho 'about to crash' >&2\nkill -SEGV $$\n")
    crash.chmod(0o755)
    proc = batch(repo_root, captures["a"], "--out", tmp_path / "c", "--worker-python", crash)
    error = rows(tmp_path / "c")["a"]["error"]
    assert proc.returncode == 1 and "SIGSEGV" in error and "about to crash" in error


def test_bad_command_lines(repo_root, tmp_path):
    proc = batch(repo_root, "--out", tmp_path, timeout=120)
    assert proc.returncode == 2 and "no captures given" in proc.stderr
    proc = batch(repo_root, "--glob", str(tmp_path / "none-*"), "--out", tmp_path, timeout=120)
    assert proc.returncode == 2 and "matches no file" in proc.stderr
    proc = batch(repo_root, "x", "--out", tmp_path, "--voxel-size", "0", timeout=120)
    assert proc.returncode == 2 and "--voxel-size" in proc.stderr


def test_captures_from_arguments_list_and_glob(tmp_path):
    for name in ("r1", "r2", "other"):
        (tmp_path / "scans" / name).mkdir(parents=True)
    (tmp_path / "list.txt").write_text("# a scanning day\nscans/r2\n\nscans/other  # again\n")
    found = gather_captures([str(tmp_path / "scans" / "other")], str(tmp_path / "list.txt"),
                            str(tmp_path / "scans" / "r*"))
    assert [p.name for p in found] == ["other", "r2", "r1"]  # order kept, each once
    with pytest.raises(BatchError, match="cannot read"):
        gather_captures([], str(tmp_path / "missing.txt"))
    assert unique_names([Path("/x/room"), Path("/y/room"), Path("/z/room/transforms.json")]) == [
        "room", "room-2", "room-3"]


def test_memory_budget_decides_how_many_run(tmp_path):
    def job(gib: float) -> Job:
        return Job(tmp_path, "j", tmp_path, int(gib * 2**30))

    running = [job(3)]
    assert fits(job(2), running, workers=4, budget=6 * 2**30)
    assert not fits(job(4), running, workers=4, budget=6 * 2**30)
    assert not fits(job(1), running, workers=1, budget=6 * 2**30)
    assert fits(job(9), [], workers=4, budget=6 * 2**30)  # too big for the budget: runs alone


def test_memory_estimate(captures):
    from core.batch.plan import WORKER_BASE_BYTES, _volume_bytes, estimate_memory
    from core.fusion.tsdf import estimate_volume_bytes

    for dims, c in (((10, 20, 30), 0), ((200, 150, 120), 1), ((7, 1, 3), 4)):
        assert _volume_bytes(list(dims), c) == estimate_volume_bytes(dims, c)
    config = ReconstructionConfig(method="geometry")
    small = estimate_memory(captures["a"], config)
    assert small > WORKER_BASE_BYTES
    # Finer voxels and a longer reach need more; an unreadable capture gets the base alone.
    for finer in (dict(voxel_size=0.02), dict(max_depth=6.0)):
        assert estimate_memory(captures["a"], ReconstructionConfig(method="geometry",
                                                                   **finer)) > small
    assert estimate_memory(captures["a"] / "nowhere", config) == WORKER_BASE_BYTES
    # The batch process itself stays light: planning imports no torch.
    probe = subprocess.run([sys.executable, "-c", (
        "import sys; from pathlib import Path; import core.cli.batch; "
        "from core.batch.plan import estimate_memory; from core.config import "
        "ReconstructionConfig as C; estimate_memory(Path(sys.argv[1]), C()); "
        "assert 'torch' not in sys.modules"), str(captures["a"])],
        capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr


@pytest.mark.slow
def test_ray_tasks_on_a_local_ray(repo_root, captures, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    # No cluster to join: the batch starts a local Ray of its own.
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = batch(repo_root, captures["a"], captures["bad"], "--out", out, "--ray", "auto",
                 *GEOMETRY, env=env)
    assert proc.returncode == 1, proc.stderr
    data = json.loads((out / "batch.json").read_text())
    assert data["runner"] == "ray"
    got = rows(out)
    assert got["a"]["status"] == "done" and got["a"]["planes"] >= 5
    assert got["bad"]["status"] == "failed" and "frame-000003.depth.png" in got["bad"]["error"]


CLUSTER = """
import sys, ray
ctx = ray.init(num_cpus=2, include_dashboard=False)
print(ctx.address_info["gcs_address"], flush=True)
sys.stdin.read()  # until the test closes our stdin
ray.shutdown()
"""


@pytest.mark.slow
def test_same_command_joins_an_existing_ray_cluster(repo_root, captures, tmp_path):
    """``--ray ADDRESS``: a cluster another process runs; the core package is shipped to it."""
    pytest.importorskip("ray")
    cluster = subprocess.Popen([sys.executable, "-c", CLUSTER], cwd=tmp_path,
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=subprocess.DEVNULL, text=True)
    try:
        address = cluster.stdout.readline().strip()
        assert address, "the Ray cluster did not start"
        out = tmp_path / "out"
        proc = batch(repo_root, captures["a"], "--out", out, "--ray", address, *GEOMETRY)
        assert proc.returncode == 0, proc.stderr
        assert rows(out)["a"]["status"] == "done"
    finally:
        cluster.stdin.close()
        cluster.wait(timeout=120)


def test_a_killed_workers_staging_is_removed_and_older_ones_kept(tmp_path):
    from core.batch.job import _remove_new_staging, _staging

    out = tmp_path / "room"
    out.mkdir()
    (tmp_path / ".room.staging-old").mkdir()
    before = set(_staging(out))
    for p in (tmp_path / ".room.staging-new", out / ".staging-x", tmp_path / ".other.staging"):
        p.mkdir()
    _remove_new_staging(out, before)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.staging", ".room.staging-old",
                                                          "room"]
    assert not list(out.iterdir())
