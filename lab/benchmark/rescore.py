"""``python -m lab.benchmark.rescore RUN.json OUT.json [--results DIR] [--scenes 4000,4001]``:
regroup every scored row of a saved benchmark run with this checkout's grouping and score it again
(``--folder RESULT CAPTURE OUT`` regroups one result folder of a capture without ground truth).

A change to plane grouping (core/planes) needs no new TSDF or MLP to be measured: each result
folder's ``mesh.ply`` keeps the fused mesh with normals (and, for AirPlanes, the MLP's
embeddings), so this runs the pipeline's grouping and planarize steps on it with this checkout's
code and defaults (only ``method`` is taken from the result's report.json, and for a stereo run
its depth source and colour intrinsics), with the keyframe depths the run fused (for the
occlusion join; a stereo run's stereo is computed again) and their colour (for the colour
split), writes
the new ``planar_mesh.ply`` under ``--results`` and scores it with lab/evaluate. Before and
after come from one mesh, so the comparison is free of the MLP's and the machine's noise. Prints
and writes the benchmark's table (lab/benchmark/cli.py) with the per-kind IoU; ``seconds`` are
the regrouping's own.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .cli import format_tables, summarise
from .methods import resolve


def regroup_result(result: Path, scene: Path, out: Path, overrides: dict | None = None) -> float:
    """Group ``result``'s mesh.ply as the pipeline would now (with config ``overrides``), write
    ``out/planar_mesh.ply``; return the seconds grouping and planarize took."""
    from core.config import ReconstructionConfig
    from core.depth.keyframes import load_keyframe_depth
    from core.fusion.meshing import mesh_edges
    from core.pipeline import vertex_colors
    from core.planes.grouping import group_planes
    from core.planes.planarize import planarize
    from core.readers import read_capture
    from core.readers.color_intrinsics import with_color_intrinsics
    from core.results.ply import read_ply, write_ply

    report = json.loads((result / "report.json").read_text(encoding="utf-8"))
    # The depth the run fused is a fact of its input, not a default: a stereo run is regrouped
    # with the stereo parameters and its stereo keyframe depth (recomputed; it is deterministic).
    stereo = report.get("depth_sources") is not None
    given = {"depth": "mvs", "color_intrinsics": report["config"].get("color_intrinsics", "")}
    config = ReconstructionConfig(method=report["config"]["method"],
                                  **{**(given if stereo else {}), **(overrides or {})})
    v, f, a = read_ply(result / "mesh.ply")
    normals = np.stack([a["nx"], a["ny"], a["nz"]], 1)
    emb_keys = sorted((k for k in a if k.startswith("emb_")), key=lambda k: int(k[4:]))
    emb = np.stack([a[k] for k in emb_keys], 1) if emb_keys else None
    capture = with_color_intrinsics(read_capture(scene), config.color_intrinsics)
    capture = capture.scaled(config.scale)
    index = {fr.name: i for i, fr in enumerate(capture.frames)}
    keep = [index[n] for n in report["keyframes"]]
    views = load_keyframe_depth(capture, keep, config)
    split = config.color_split_params()
    t0 = time.perf_counter()
    colors = None if split is None else vertex_colors(capture.subset(keep), views, v)
    labels = group_planes(v, normals, mesh_edges(f),
                          method="geometry" if emb is None else "embedding", embeddings=emb,
                          params=config.grouping_params(stereo), views=views,
                          join=config.join_params(),
                          colors=colors, color_split=split)
    planar = planarize(v, f, normals, labels)
    seconds = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    write_ply(out / "planar_mesh.ply", planar.vertices, planar.faces,
              {"plane_id": planar.plane_id.astype(np.int32)})
    return seconds


def regroup_folder(result: Path, capture: Path, out: Path, overrides: dict | None = None) -> int:
    """A result folder ``out`` from ``result`` regrouped as :func:`regroup_result` does, for a
    capture without ground truth (RedKitchen): planar_mesh.ply, planes.json with the worker's
    colours by plane id, report.json copied. Returns the number of planes."""
    from core.planes.colors import plane_colors
    from core.results.ply import read_ply

    regroup_result(result, capture, out, overrides)
    _, _, a = read_ply(out / "planar_mesh.ply")
    n = int(a["plane_id"].max()) + 1 if len(a["plane_id"]) else 0
    colors = plane_colors(n)
    (out / "planes.json").write_text(json.dumps({"planes": [
        {"id": i, "color": [float(c) for c in colors[i]]} for i in range(n)]}), encoding="utf-8")
    (out / "report.json").write_bytes((result / "report.json").read_bytes())
    return n


def parse_overrides(items: list[str]) -> dict:
    """``NAME=VALUE`` pairs as config overrides; VALUE is read as JSON (numbers, true/false),
    else kept as a string. An unknown NAME fails here, naming it."""
    from core.config import ReconstructionConfig

    known = set(ReconstructionConfig.__dataclass_fields__)
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in known:
            raise SystemExit(f"--set {item!r}: expected NAME=VALUE with a ReconstructionConfig "
                             "field as NAME")
        try:
            out[name] = json.loads(value)
        except json.JSONDecodeError:
            out[name] = value
    return out


def rescore_row(row: dict, results: Path, points: int, seed: int,
                overrides: dict | None = None) -> dict:
    from ..evaluate import evaluate_scene

    out = results / row["split"] / row["method"] / Path(row["scene_dir"]).name
    new = {k: row[k] for k in ("split", "scene", "seed", "preset", "method", "variant",
                               "scene_dir")}
    new.update(result_dir=str(out), regrouped_from=row["result_dir"], ok=False, error=None)
    try:
        seconds = regroup_result(Path(row["result_dir"]), Path(row["scene_dir"]), out,
                                 overrides)
        result = evaluate_scene(out, row["scene_dir"], n_points=points, seed=seed)
    except Exception as exc:  # noqa: BLE001 - one failed row, not the run
        new["error"] = f"{type(exc).__name__}: {exc}"
        return new
    new.update(ok=True, geometry=result["geometry"], segmentation=result["segmentation"],
               planar=result["planar"], kinds=result.get("kinds"), counts=result["counts"],
               seconds=seconds, stage_seconds={"grouping+planarize": seconds})
    return new


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.benchmark.rescore", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, nargs="?", help="a benchmark --json file")
    p.add_argument("out", type=Path, nargs="?", help="JSON to write (the benchmark's layout)")
    p.add_argument("--results", type=Path, default=None,
                   help="folder for the regrouped result folders (default: beside OUT)")
    p.add_argument("--scenes", default="", help="comma-separated seeds (default: all scored)")
    p.add_argument("--folder", nargs=3, type=Path, metavar=("RESULT", "CAPTURE", "OUT"),
                   default=None,
                   help="instead of a run: regroup one result folder of CAPTURE into the folder "
                        "OUT (captures without ground truth, e.g. for lab.evaluate.overlay)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a config field for the regrouping, e.g. color_split_geometry=true "
                        "(repeatable)")
    args = p.parse_args(argv)
    overrides = parse_overrides(args.set)
    if args.folder:
        n = regroup_folder(*args.folder, overrides)
        print(f"{n} planes -> {args.folder[2]}")
        return 0
    if args.run is None or args.out is None:
        p.error("RUN and OUT are needed (or --folder RESULT CAPTURE OUT)")
    run = json.loads(args.run.read_text(encoding="utf-8"))
    results = args.results or args.out.with_suffix("")
    seeds = {int(s) for s in args.scenes.split(",") if s}
    settings = run.get("settings", {})
    points, seed = int(settings.get("points", 200_000)), int(settings.get("seed", 0))
    rows = []
    for row in run["rows"]:
        if not row.get("ok") or (seeds and row["seed"] not in seeds):
            continue
        new = rescore_row(row, results, points, seed, overrides)
        status = (f"VOI {row['segmentation']['voi']:.3f} -> {new['segmentation']['voi']:.3f}"
                  if new["ok"] else f"failed: {new['error']}")
        print(f"{row['scene']} {row['method']}: {status}", flush=True)
        rows.append(new)
    methods = resolve(",".join(dict.fromkeys(r["method"] for r in rows)))
    summary = summarise([r for r in rows], methods)
    table = format_tables(summary)
    print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({**{k: run.get(k) for k in ("split", "cache", "settings")},
                                    "regrouped_from": str(args.run), "complete": True,
                                    "methods": [m.name for m in methods], "summary": summary,
                                    "table": table, "rows": rows}, indent=2), encoding="utf-8")
    return 0 if rows and all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
