"""PLY round trips, the atomic result writer and the progress protocol."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from core.progress import Progress
from core.results.ply import read_ply, write_ply
from core.results.writer import ResultWriter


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


def test_result_writer_commits_atomically(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "planes.json").write_text("old")
    with ResultWriter(out) as w:
        w.write_json("planes.json", {"new": 1})
        w.write_json("report.json", {"complete": True})
        assert (out / "planes.json").read_text() == "old"  # nothing moved before commit
        w.commit()
    assert json.loads((out / "planes.json").read_text()) == {"new": 1}
    assert sorted(p.name for p in out.iterdir()) == ["planes.json", "report.json"]


def test_result_writer_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with ResultWriter(out) as w:
            w.write_json("planes.json", {})
            raise RuntimeError("boom")
    assert list(out.iterdir()) == []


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
