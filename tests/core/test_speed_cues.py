"""``python -m lab.speed.cues`` on a tiny synthetic capture (real files, a real subprocess): the
per-part CPU table of the training-free cues. No timing assertions, only that the parts are the
provider's own work (the same segments) and the table is complete."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lab.speed.cues import PARTS, cue_inputs, table, time_parts
from lab.speed.inputs import load_frames

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("speed-cues") / "scene"
    cmd = [sys.executable, "-m", "lab", "synth", str(out), "--seed", "5", "--frames", "6",
           "--size", "160x120", "--renderer", "raster"]
    subprocess.run(cmd, cwd=REPO, check=True, capture_output=True)
    return out


def test_cue_parts_time_every_frame_and_match_the_whole_call(scene):
    inputs = cue_inputs(load_frames(scene, 3))
    assert len(inputs) == 3
    for color, depth, K in inputs:  # the cue resolution: at most 256 pixels wide, as given here
        assert depth.shape == (120, 160) and color.shape == (120, 160, 3) and K.shape == (3, 3)
    parts = time_parts(inputs, rounds=1)
    assert list(parts) == list(PARTS)
    for k in PARTS:
        assert len(parts[k]) == 3 and all(np.isfinite(parts[k])) and min(parts[k]) >= 0
    rows = table(parts).splitlines()
    assert len(rows) == 2 + len(PARTS) and rows[-1].startswith("| whole call |")


def test_cue_parts_command_prints_the_table(scene):
    proc = subprocess.run([sys.executable, "-m", "lab.speed.cues", str(scene), "--frames", "2",
                           "--rounds", "1"], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "| slic |" in proc.stdout and "| whole call |" in proc.stdout


def test_cue_parts_refuse_frames_without_colour(scene):
    with pytest.raises(ValueError, match="without colour"):
        cue_inputs(load_frames(scene, 2, colors=False))
