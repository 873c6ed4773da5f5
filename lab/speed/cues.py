"""Where one keyframe's training-free cues spend their CPU: process time per part.

``python -m lab.speed.cues CAPTURE [--frames N] [--rounds R]`` loads ``N`` evenly spaced frames
of a capture (sensor depth, the pipeline's keyframe resolution), brings each to the cue
resolution as :func:`core.embeddings.airplanes.compute_cues` does, and times the parts of
:class:`core.cues.training_free.TrainingFreeCues` one after the other with ``time.process_time``
(one thread, so a part's CPU is its own): the normal map, SLIC, the region merge (SLIC's labels
handed to :func:`~core.cues.training_free.segment_planes` as ``initial``, which gives the same
segments), the planar probability, and the whole call for comparison (the parts compute the
colour's Lab twice, in SLIC and in the merge). The parts call the provider's own functions, so
they time the product's code, not a copy of it.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from core.cues.base import CUE_SIZE, check_inputs, resize_inputs
from core.cues.normals import normals_from_depth, weighted_points
from core.cues.training_free import (
    TrainingFreeCues,
    TrainingFreeParams,
    planar_probability,
    segment_planes,
    superpixels,
)
from core.imageio import fit_width

from .inputs import Frames, load_frames

PARTS = ("normals", "slic", "merge", "planar_probability", "whole call")


def cue_inputs(frames: Frames, width: int = CUE_SIZE[0]) -> list[tuple]:
    """(colour, depth, K) of every frame at the cue resolution, as the pipeline hands them over."""
    if frames.colors is None:
        raise ValueError(f"{frames.capture.root}: the frames were loaded without colour")
    out = []
    for c, d, K in zip(frames.colors, frames.depth.depths, frames.depth.Ks):
        h, w = d.shape
        out.append(check_inputs(*resize_inputs(c, d, K, fit_width((w, h), width))))
    return out


def time_parts(inputs: list[tuple], params: TrainingFreeParams | None = None,
               rounds: int = 3) -> dict[str, list[float]]:
    """Per part, the CPU milliseconds of every frame (median over ``rounds``), after one
    untimed pass; also checks that the parts' segments are the whole call's."""
    p = params or TrainingFreeParams()
    provider = TrainingFreeCues(p)
    for f in inputs:
        provider(*f)
    per = {k: np.zeros((rounds, len(inputs))) for k in PARTS}
    for r in range(rounds):
        for i, (color, depth, K) in enumerate(inputs):
            t0 = time.process_time()
            prepared = weighted_points(depth, K)
            normals, nvalid = normals_from_depth(depth, K, p.normal_window, p.normal_step,
                                                 prepared=prepared)
            t1 = time.process_time()
            labels = superpixels(color, depth, normals, p)
            t2 = time.process_time()
            seg = segment_planes(color, depth, K, p, normals, nvalid, initial=labels)
            t3 = time.process_time()
            planar_probability(depth, K, normals, nvalid, seg, p, prepared)
            t4 = time.process_time()
            whole = provider(color, depth, K)
            t5 = time.process_time()
            if not np.array_equal(whole.segments, seg):
                raise AssertionError(f"frame {i}: the parts' segments differ from the call's")
            for k, dt in zip(PARTS, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                per[k][r, i] = 1000 * dt
    return {k: np.median(v, 0).tolist() for k, v in per.items()}


def table(parts: dict[str, list[float]]) -> str:
    """Markdown: per part, the median and mean ms per frame and the share of the parts' sum."""
    total = sum(np.mean(parts[k]) for k in PARTS[:-1])
    rows = ["| part | median ms | mean ms | share |", "|---|---|---|---|"]
    for k in PARTS:
        share = "" if k == "whole call" else f"{100 * np.mean(parts[k]) / total:.0f}%"
        rows.append(f"| {k} | {np.median(parts[k]):.1f} | {np.mean(parts[k]):.1f} | {share} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lab.speed.cues",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("capture", type=Path)
    ap.add_argument("--frames", type=int, default=20, help="evenly spaced frames (default 20)")
    ap.add_argument("--rounds", type=int, default=3, help="timed passes, median (default 3)")
    a = ap.parse_args(argv)
    import torch  # the pipeline's cue stage runs with torch imported and one thread of it

    torch.set_num_threads(1)
    parts = time_parts(cue_inputs(load_frames(a.capture, a.frames)), rounds=a.rounds)
    print(table(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
