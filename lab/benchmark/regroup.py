"""``python -m lab.benchmark.regroup RESULTS CACHE [--scenes 1000,1001] [--points N]``: regroup
saved AirPlanes results with the occlusion join off, on, and on with the global refit (the
default), both methods, and score each.

``RESULTS`` holds AirPlanes result folders named like the scenes in ``CACHE`` (the benchmark's
``--results DIR/<split>/airplanes``); their ``mesh.ply`` keeps the TSDF mesh with normals and
embeddings, which is all grouping needs (the geometry-only mesh is the same mesh). Before and after
come from one mesh, so the comparison is free of the MLP's and the machine's noise. Prints one
line per scene and variant (VOI, RI, SC, planar chamfer, and the share of the visible GT floor in
the floor's largest predicted plane), then the means.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from core.config import ReconstructionConfig
from core.depth.keyframes import load_keyframe_depth
from core.fusion.meshing import mesh_edges
from core.keyframes import select_keyframes
from core.planes.grouping import group_planes
from core.planes.planarize import planarize
from core.readers import read_capture
from core.results.ply import read_ply, write_ply
from lab.evaluate.scene import evaluate_scene
from lab.evaluate.segmentation import transfer_labels

# (method, name, config overrides): the join off, the join alone, the defaults (join + refit)
STEPS = (("join off", {"join_max_gap": 0.0, "refit_rounds": 0}), ("join", {"refit_rounds": 0}),
         ("join + refit", {}))
VARIANTS = tuple((m, name, over) for m in ("geometry", "embedding") for name, over in STEPS)


def keyframe_views(scene: Path, config: ReconstructionConfig):
    """The keyframe depths the pipeline would fuse for ``scene``."""
    capture = read_capture(scene)
    keep = select_keyframes(capture.poses(), config.keyframe_translation,
                            config.keyframe_rotation, config.max_keyframes)
    return load_keyframe_depth(capture, keep, config)


def floor_share(scene: Path, planar) -> float:
    """Share of the visible GT floor vertices whose nearest predicted vertex is on the floor's
    most common predicted plane."""
    gv, _, ga = read_ply(scene / "gt" / "planes_mesh.ply")
    planes = json.loads((scene / "gt" / "planes.json").read_text())["planes"]
    sel = np.isin(ga["plane_id"].astype(int), [p["id"] for p in planes if p["kind"] == "floor"])
    if "visible" in ga:
        sel &= ga["visible"].astype(bool)
    lab = transfer_labels(gv[sel], planar.vertices, planar.plane_id)
    lab = lab[lab >= 0]
    return float(np.bincount(lab).max() / sel.sum()) if len(lab) else 0.0


def score(result: Path, scene: Path, method: str, overrides: dict, views, points: int) -> dict:
    v, f, a = read_ply(result / "mesh.ply")
    normals = np.stack([a["nx"], a["ny"], a["nz"]], 1)
    emb = None
    if method == "embedding":
        emb = np.stack([a[k] for k in sorted(k for k in a if k.startswith("emb_"))], 1)
    config = ReconstructionConfig(**overrides)
    labels = group_planes(v, normals, mesh_edges(f), method, emb, config.grouping_params(),
                          views=views, join=config.join_params())
    planar = planarize(v, f, normals, labels)
    with tempfile.TemporaryDirectory() as tmp:
        write_ply(Path(tmp) / "planar_mesh.ply", planar.vertices, planar.faces,
                  {"plane_id": planar.plane_id.astype(np.int32)})
        r = evaluate_scene(tmp, scene, n_points=points)
    return {"VOI": r["segmentation"]["voi"], "RI": r["segmentation"]["ri"],
            "SC": r["segmentation"]["sc"], "planar_chamfer": r["planar"]["chamfer"],
            "floor": floor_share(scene, planar)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.benchmark.regroup", description=__doc__)
    p.add_argument("results", type=Path)
    p.add_argument("cache", type=Path, help="the split's scene folder (CACHE/<split>)")
    p.add_argument("--scenes", default="", help="comma-separated seeds (default: all found)")
    p.add_argument("--points", type=int, default=50_000, help="points sampled per mesh")
    p.add_argument("--steps", default=",".join(name for name, _ in STEPS),
                   help="comma-separated, from: " + ", ".join(name for name, _ in STEPS))
    args = p.parse_args(argv)
    seeds = set(filter(None, args.scenes.split(",")))
    steps = [s.strip() for s in args.steps.split(",")]
    unknown = sorted(set(steps) - {name for name, _ in STEPS})
    if unknown:
        p.error(f"--steps: unknown {', '.join(unknown)}")
    rows: dict[str, list[dict]] = {}
    for scene in sorted(d for d in args.cache.iterdir() if d.is_dir()):
        result = args.results / scene.name
        if (seeds and scene.name.split("-")[0] not in seeds) or not (result / "mesh.ply").is_file():
            continue
        views = keyframe_views(scene, ReconstructionConfig())
        for method, step, overrides in VARIANTS:
            if step not in steps:
                continue
            name = f"{method} {step}"
            m = score(result, scene, method, overrides, views, args.points)
            rows.setdefault(name, []).append(m)
            print(scene.name, name, " ".join(f"{k}={x:.3f}" for k, x in m.items()), flush=True)
    for name, rr in rows.items():
        mean = " ".join(f"{k}={np.mean([r[k] for r in rr]):.3f}" for k in rr[0])
        print(f"MEAN {name} ({len(rr)} scenes) {mean}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
