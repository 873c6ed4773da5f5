"""``python -m lab speed`` end to end on a tiny synthetic capture (real worker subprocesses, real
files), the Open3D peer when an interpreter with open3d is found, and the cue threads' results.
No timing assertions: only that the command runs and writes well-formed results."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from lab.speed.inputs import evenly_spaced, load_frames
from lab.speed.peer import Open3DPeer

REPO = Path(__file__).resolve().parents[2]
PEER_CANDIDATES = [os.environ.get("AIRPLANES_PEER_PYTHON", ""),
                   str(REPO / ".venv-peers/bin/python")]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("speed") / "scene"
    cmd = [sys.executable, "-m", "lab", "synth", str(out), "--seed", "5", "--frames", "10",
           "--size", "80x60", "--renderer", "raster"]
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)
    return out


def run_speed(scene: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "lab", "speed", "--capture", str(scene), "--gt-scenes",
           str(scene), "--sizes", "3,6", "--voxels", "0.08", "--repeats", "1",
           "--mlp-iterations", "3", "--offline-keyframes", "4", "--online-keyframes", "5",
           "--out", str(out), *extra]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)


def test_speed_end_to_end_without_peer(scene, tmp_path):
    proc = run_speed(scene, tmp_path / "out", "--sections", "tsdf,stages,quality,offline,scaling")
    assert proc.returncode == 0, proc.stderr
    assert "Open3D rows skipped: no --peer-python given" in proc.stderr
    result = json.loads((tmp_path / "out" / "speed.json").read_text())
    assert result["peer"].startswith("skipped")
    assert {r["tool"] for r in result["tsdf"]} == {"product"}
    assert [r["threads"] for r in result["tsdf"]] == [1, "default"]
    for r in result["tsdf"]:
        assert r["frames"] == 10 and r["vertices"] > 0 and r["median_s"] > 0
    assert {r["tool"] for r in result["grouping"]} == {
        "product geometry-only", "product embedding RANSAC",
        "product embedding RANSAC, RANSAC step alone"}
    stages = [r["stage"] for r in result["stages"]]
    assert stages[:4] == ["marching cubes (extract_mesh)", "2-D cues (training-free)",
                          "MLP fit (offline schedule)", "MLP evaluation on the vertices"]
    for row in result["quality"]:
        assert row["scene"] == "scene"
        assert 0 <= row["ri"] <= 1 and 0 <= row["sc"] <= 1 and math.isfinite(row["voi"])
    frames = [r["frames"] for r in result["scaling"]]
    assert frames[:2] == [3, 6] and len(result["scaling"]) == 3  # 2 sizes + the GT scene
    for row in result["scaling"]:
        assert "error" not in row, row
        assert row["peak_total_mib"] > 0 and row["seconds"]["fusion"] > 0
    assert "error" not in result["offline"], result["offline"]
    assert result["offline"]["counts"]["keyframes"] <= 4
    md = (tmp_path / "out" / "speed.md").read_text()
    assert md == proc.stdout
    for title in ("## TSDF fusion", "## Stages alone", "## Grouping speed and quality",
                  "## Scaling", "## Whole offline reconstruction"):
        assert title in md
    png = cv2.imread(str(tmp_path / "out" / "speed-scaling.png"))
    assert png is not None and png.shape[0] > 100 and png.shape[1] > 2 * png.shape[0]


def test_online_section_before_and_now(scene, tmp_path):
    """The online section: the three variants' per-keyframe stage times and wall times."""
    proc = run_speed(scene, tmp_path / "out", "--sections", "online")
    assert proc.returncode == 0, proc.stderr
    online = json.loads((tmp_path / "out" / "speed.json").read_text())["online"]
    assert 1 <= online["keyframes"] <= 5
    assert set(online["variants"]) == {"before", "overlap", "product"}
    for name, summary in online["variants"].items():
        assert summary["mlp"]["median_ms"] > 0 and summary["wall"]["median_ms"] > 0, name
        assert summary["mesh"]["p95_ms"] > 0  # the last block ends with a planes update
        assert online["planes"][name] >= 0
    assert online["variants"]["before"]["wait"]["p95_ms"] < 1  # nothing to wait for before
    # In the product the planes update runs beside the keyframes: it has a latency of its own,
    # and no keyframe's wall time holds it.
    product = online["variants"]["product"]
    assert product["latency"]["p95_ms"] >= product["clustering"]["p95_ms"] > 0
    assert online["variants"]["overlap"]["latency"]["p95_ms"] > 0
    assert "## Online mode per keyframe" in proc.stdout


def test_missing_peer_interpreter_is_reported(tmp_path):
    peer, why = Open3DPeer.find(tmp_path / "no-such-python", tmp_path)
    assert peer is None and "not found" in why
    peer, why = Open3DPeer.find(sys.executable, tmp_path)  # .venv has no open3d
    assert peer is None and "cannot import open3d" in why


def _peer_python() -> str | None:
    for p in PEER_CANDIDATES:
        if p and Path(p).exists():
            return p
    return None


@pytest.mark.skipif(_peer_python() is None, reason="no peer interpreter (python3 tools/speed.py)")
def test_open3d_peer_through_files(scene, tmp_path):
    peer, why = Open3DPeer.find(_peer_python(), tmp_path)
    if peer is None:
        pytest.skip(why)
    frames = load_frames(scene, colors=False)
    r = peer.tsdf(frames.depth, "scene", 0.08, 0.24, 3.0, repeats=1)
    assert r["frames"] == len(frames) and r["vertices"] > 0 and r["median_s"] > 0
    pts = np.random.default_rng(0).uniform(-1, 1, (600, 3))
    pts[:300, 2] = 0  # a plane of 300 points among 300 scattered ones
    nrm = np.tile([0.0, 0.0, 1.0], (600, 1))
    report, labels = peer.grouping(pts, nrm, "points", 1, 0.01, 200, 100, 5)
    assert labels["segment_plane"].shape == (600,) and labels["patches"].shape == (600,)
    assert (labels["segment_plane"][:300] == 0).mean() > 0.95
    assert report["segment_plane"]["planes"] >= 1


def test_evenly_spaced():
    assert evenly_spaced(10, None) == list(range(10))
    assert evenly_spaced(10, 20) == list(range(10))
    assert evenly_spaced(334, 4) == [0, 111, 222, 333]


def test_cue_threads_give_the_same_cues(scene):
    from core.cues import make_provider
    from core.embeddings.airplanes import AirplanesParams, compute_cues

    frames = load_frames(scene)
    d = frames.depth
    provider = make_provider("default")
    one, two = (compute_cues(frames.colors, d.depths, d.Ks, provider,
                             AirplanesParams(cue_threads=t)) for t in (1, 2))
    for a, b in zip(one.cues, two.cues):
        assert np.array_equal(a.embedding, b.embedding)
        assert np.array_equal(a.planar_prob, b.planar_prob)
    assert np.array_equal(one.depths, two.depths)
