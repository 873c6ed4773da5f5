"""Scaling: the stages on one capture at one size and voxel size, in a fresh process, so that its
peak resident memory (VmHWM) is that of this size alone.

``python -m lab.speed.scaling CAPTURE (--frames N | --keyframes) --voxel V --out JSON``; the
parent (cli.py) runs it once per row. Stages are timed once each (a row is a size, not a
repeated measurement); ``peak_mib`` is the process's peak after each stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from core.config import ReconstructionConfig

from . import stages
from .inputs import load_frames
from .timing import load_average, peak_rss_mib

STAGES = ("load", "fusion", "mesh", "grouping_geometry", "cues", "mlp_fit", "mlp_embed",
          "grouping_embedding")


def run(capture: str, frames: int | None, keyframes: bool, voxel: float, with_cues: bool = True,
        mlp_iterations: int = ReconstructionConfig.mlp_iterations) -> dict:
    config = ReconstructionConfig(voxel_size=voxel, mlp_iterations=mlp_iterations)
    seconds, peak = {}, {}

    def step(name, fn):
        t0 = time.perf_counter()
        out = fn()
        seconds[name], peak[name] = time.perf_counter() - t0, peak_rss_mib()
        return out

    fr = step("load", lambda: load_frames(capture, frames, keyframes, colors=with_cues,
                                          config=config))
    volume = step("fusion", lambda: stages.fuse(fr, stages.tsdf_params(voxel, 1, config)))
    mesh = step("mesh", lambda: stages.mesh(volume))  # noqa: F821 (deleted below)
    del volume
    geo = step("grouping_geometry", lambda: stages.group(mesh, None, config))
    row = {"capture": capture, "frames": len(fr), "voxel": voxel, "vertices": len(mesh.vertices),
           "planes_geometry": stages.plane_count(geo)}
    if with_cues:
        kc = step("cues", lambda: stages.cues(fr, config))
        trainer = step("mlp_fit", lambda: stages.mlp_fit(kc, fr, config))
        emb = step("mlp_embed", lambda: trainer.embed(mesh.vertices))
        lab = step("grouping_embedding", lambda: stages.group(mesh, emb, config))
        row["planes_embedding"] = stages.plane_count(lab)
    row.update(seconds=seconds, peak_mib=peak, total_s=sum(seconds.values()),
               peak_total_mib=max(peak.values()), load_average=load_average())
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.speed.scaling", description=__doc__)
    p.add_argument("capture")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--frames", type=int, help="this many evenly spaced frames")
    g.add_argument("--keyframes", action="store_true", help="the pipeline's keyframes")
    p.add_argument("--voxel", type=float, required=True, help="metres")
    p.add_argument("--mlp-iterations", type=int, default=ReconstructionConfig.mlp_iterations)
    p.add_argument("--no-cues", action="store_true", help="skip the cues, MLP and embedding rows")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    row = run(a.capture, a.frames, a.keyframes, a.voxel, not a.no_cues, a.mlp_iterations)
    a.out.write_text(json.dumps(row, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
