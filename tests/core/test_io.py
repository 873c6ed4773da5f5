"""PLY round trips, the atomic result writer and the progress protocol."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from core.errors import OutputError
from core.progress import Progress
from core.results.ply import read_ply, write_ply
from core.results.writer import MANIFEST, ResultWriter, clean_after_kill, recover


def test_ply_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)).astype(np.float32)
    f = rng.integers(0, 50, size=(30, 3)).astype(np.int32)
    attrs = {"plane_id": rng.integers(-1, 5, 50).astype(np.int32),
             "red": rng.integers(0, 255, 50).astype(np.uint8),
             "emb_0": rng.normal(size=50).astype(np.float32)}
    write_ply(tmp_path / "m.ply", v, f, attrs)
    v2, f2, a2 = read_ply(tmp_path / "m.ply")
    assert np.array_equal(v, v2) and np.array_equal(f, f2)
    for k in attrs:
        assert np.array_equal(attrs[k], a2[k]) and attrs[k].dtype == a2[k].dtype


def test_ply_rejects_garbage(tmp_path):
    (tmp_path / "bad.ply").write_bytes(b"hello")
    with pytest.raises(ValueError, match="not a PLY"):
        read_ply(tmp_path / "bad.ply")


def _old_result(out):
    out.mkdir()
    (out / "planes.json").write_text("old")
    (out / "report.json").write_text('{"complete": true}')
    return out


def test_result_writer_commits_atomically(tmp_path):
    out = _old_result(tmp_path / "out")
    (out / "notes.txt").write_text("mine")
    with ResultWriter(out) as w:
        w.write_json("planes.json", {"new": 1})
        w.write_json("report.json", {"complete": True})
        assert (out / "planes.json").read_text() == "old"  # nothing moved before commit
        w.commit()
    assert json.loads((out / "planes.json").read_text()) == {"new": 1}
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "notes.txt", "planes.json",
                                                     "report.json"]
    assert (out / "notes.txt").read_text() == "mine"  # not a result file: kept
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "out"]  # nothing staged


def test_result_writer_drops_old_result_files_the_new_one_lacks(tmp_path):
    out = tmp_path / "out"
    for files in ({"a.json": 1, "report.json": 2}, {"report.json": 3}):
        with ResultWriter(out) as w:
            for name, value in files.items():
                w.write_json(name, value)
            w.commit()
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "report.json"]


def test_result_writer_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with ResultWriter(out) as w:
            w.write_json("planes.json", {})
            raise RuntimeError("boom")
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == [".out.lock"]


def test_result_writer_refuses_a_file_and_a_foreign_folder(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        ResultWriter(tmp_path / "file")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "thesis.tex").write_text("x")
    with pytest.raises(OutputError, match="thesis.tex.*no AirPlanes result"):
        ResultWriter(tmp_path / "docs")
    assert (tmp_path / "docs" / "thesis.tex").read_text() == "x"


def test_a_second_writer_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    with ResultWriter(out) as first:
        with pytest.raises(OutputError, match=r"another run \(pid \d+\)"):
            ResultWriter(out)
        first.write_json("report.json", {"complete": True})
        first.commit()
    with ResultWriter(out) as again:  # released after the commit
        again.abort()


def test_recover_puts_back_what_a_killed_commit_had_moved(tmp_path):
    out = _old_result(tmp_path / "out")
    staged = tmp_path / ".out.staging-dead"
    staged.mkdir()
    (staged / "planes.json").write_text("new")
    (staged / MANIFEST).write_text(json.dumps({"files": {"planes.json": 3}}))
    (staged / "notes.txt").write_text("mine")  # carried over before the kill
    (tmp_path / ".out.old-dead").mkdir()
    with ResultWriter(out) as w:  # a new run repairs before staging
        w.abort()
    assert (out / "notes.txt").read_text() == "mine" and (out / "planes.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.lock", "out"]


def test_clean_after_kill_waits_for_no_one_and_leaves_a_held_folder_alone(tmp_path):
    out = _old_result(tmp_path / "out")
    (tmp_path / ".out.staging-dead").mkdir()
    with ResultWriter(out) as running:  # a live run holds the lock: its staging is not stale
        assert clean_after_kill(out) == [] and running.staging.exists()
        running.abort()
    (tmp_path / ".out.staging-dead").mkdir()
    assert clean_after_kill(out) == ["removed .out.staging-dead"]


def test_recover_restores_the_old_folder_moved_aside(tmp_path):
    old = _old_result(tmp_path / ".out.old-dead")
    recover(tmp_path / "out")
    assert not old.exists() and (tmp_path / "out" / "planes.json").read_text() == "old"


def test_progress_lines_are_json_and_monotonic():
    buf = io.StringIO()
    p = Progress(weights={"a": 1, "b": 3}, stream=buf)
    p.stage("a")
    p.update(0.5)
    p.stage("b")
    p.update(1.0, "b done")
    p.done("/x", {"planes": 2})
    lines = [json.loads(line) for line in buf.getvalue().splitlines()]
    values = [line["progress"] for line in lines if line["type"] == "progress"]
    assert values == sorted(values) and values[-1] == 1.0 and values[1] == 0.125
    assert lines[-1] == {"type": "done", "out": "/x", "summary": {"planes": 2}}
    assert set(p.stage_seconds) == {"a", "b"}
