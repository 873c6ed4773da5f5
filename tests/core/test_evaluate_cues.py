"""Scoring 2-D plane segments against GT instance masks (lab/evaluate/cues.py, evaluate-cues)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lab.evaluate.cues import CueScores, add_frame

REPO = Path(__file__).resolve().parents[2]


def _frame():
    """A 100x100 frame: a wall (GT 0) cut in two by a non-planar column, a floor (GT 1) below."""
    gt = np.zeros((100, 100), np.int64)
    gt[:, 40:60] = -1      # a chair in front of the wall
    gt[70:] = 1            # the floor, seen whole
    return gt


def test_purity_precision_and_cut_planes():
    gt = _frame()
    seg = np.where(gt == 1, 2, 0).astype(np.int32)
    seg[:70, 60:] = 1      # the right part of the wall: a segment of its own
    seg[:70, 40:60] = 3    # the chair: its own segment
    s = CueScores()
    add_frame(s, seg, gt, {0: "wall", 1: "floor"})
    wall = 70 * 80
    assert s.plane_pixels == wall + 3000
    assert s.cut_pixels == wall                               # two pieces of 2800 pixels
    assert s.purity_cut == pytest.approx(0.5)                 # the wall in two segments
    assert s.purity_whole == pytest.approx(1.0)
    assert s.precision == pytest.approx(1.0)                  # no segment mixes labels
    owned = s.owned()
    assert owned["wall"][1] == pytest.approx(1.0) and owned["floor"][1] == pytest.approx(1.0)
    # one segment for everything: perfect purity, poor precision, the floor owns nothing
    s2 = CueScores()
    add_frame(s2, np.zeros_like(seg), gt, {0: "wall", 1: "floor"})
    assert s2.purity == pytest.approx(1.0)
    assert s2.precision == pytest.approx(wall / 10000)
    assert s2.owned()["floor"][1] == 0.0


def test_small_planes_and_sizes():
    gt = np.full((100, 100), -1, np.int64)
    gt[:5, :5] = 0         # 0.25% of the image: under min_plane_fraction, left out of purity
    s = CueScores()
    add_frame(s, np.zeros((100, 100), np.int32), gt, {0: "poster"})
    assert s.plane_pixels == 0
    assert s.owned()["poster"][1] == 0.0  # its segment is mostly non-planar background
    empty = CueScores()  # a frame without a single segment pixel (no valid depth) adds nothing
    add_frame(empty, np.full((100, 100), -1, np.int32), gt, {0: "poster"})
    assert empty.segment_pixels == 0 and empty.plane_pixels == 0 and not empty.owned()
    with pytest.raises(ValueError, match="differ in size"):
        add_frame(s, np.zeros((10, 10), np.int32), gt, {})


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cues") / "office"
    cmd = [sys.executable, "-m", "lab", "synth", str(out), "--seed", "3", "--preset", "office",
           "--frames", "6", "--size", "160x120", "--renderer", "raster", "--gt-spacing", "0.04"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out


def _run(*args):
    return subprocess.run([sys.executable, "-m", "lab", "evaluate-cues", *map(str, args)],
                          cwd=REPO, capture_output=True, text=True, timeout=600)


def test_cli_oracle_is_perfect_and_training_free_is_scored(tiny_scene, tmp_path):
    proc = _run(tiny_scene, "--step", "2", "--cues", "oracle", "--json", tmp_path / "o.json")
    assert proc.returncode == 0, proc.stderr[-2000:]
    oracle = json.loads((tmp_path / "o.json").read_text())["office"]
    assert oracle["purity"] == 1.0 and oracle["precision"] == 1.0
    assert all(v["owned"] == 1.0 for v in oracle["owned"].values())
    proc = _run(tiny_scene, "--step", "2", "--json", tmp_path / "d.json")
    assert proc.returncode == 0, proc.stderr[-2000:]
    default = json.loads((tmp_path / "d.json").read_text())["office"]
    assert 0.5 < default["purity"] < 1.0 and 0.5 < default["precision"] < 1.0
    assert "purity" in proc.stdout and "owned: wall" in proc.stdout


def test_cli_names_a_folder_that_is_not_a_scene(tmp_path):
    proc = _run(tmp_path / "nowhere")
    assert proc.returncode == 1
    assert "nowhere" in proc.stderr


def test_cli_sets_provider_parameters(tiny_scene):
    proc = _run(tiny_scene, "--step", "3", "--set", "no_such_field=1")
    assert proc.returncode == 2 and "no_such_field" in proc.stderr
    off = _run(tiny_scene, "--step", "3", "--set", "far_color_tol=0", "--set", "texture_ratio=0")
    assert off.returncode == 0, off.stderr[-2000:]
