"""``python -m lab benchmark --split val|test [--methods a,b] [--scenes N] [--json OUT]``.

For each scene of the split and each method (methods.py): generate the scene variant if the cache
lacks it (splits.py), run the worker exactly as the add-on does (``python -m core reconstruct``
in a subprocess), score its result (lab/evaluate), and finally print a markdown table with the
paper's columns (means over scenes) plus median seconds per scene and per stage (from each
result's report.json ``stage_seconds``), then the per-plane IoU by kind of GT plane (walls, floor,
doors, posters, furniture tops: lab/evaluate/kinds.py) pooled over the scenes. ``--json`` writes
every per-scene row as well, rewritten after each row so that an interrupted run keeps its rows.

Exit codes: 0 every run scored, 1 some scene could not be generated, reconstructed or scored (its
row says why; the table counts it under "failed"), 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

from ..evaluate.kinds import format_kind_table, pool_groups
from .methods import METHODS, Method, resolve
from .splits import REPO, SPLITS, SceneGenerationError, SceneSpec, default_cache, ensure_scene

COLUMNS = [  # (header, group, key, format): the paper's Table 1
    ("chamfer ↓", "geometry", "chamfer", "{:.2f}"),
    ("F1 ↑", "geometry", "f1", "{:.2f}"),
    ("VOI ↓", "segmentation", "voi", "{:.3f}"),
    ("RI ↑", "segmentation", "ri", "{:.3f}"),
    ("SC ↑", "segmentation", "sc", "{:.3f}"),
    ("fidelity ↓", "planar", "fidelity", "{:.2f}"),
    ("accuracy ↓", "planar", "accuracy", "{:.2f}"),
    ("planar chamfer ↓", "planar", "chamfer", "{:.2f}"),
]


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab benchmark",
                                description="Run methods over a split of synthetic scenes and "
                                            "print the paper's table.")
    p.add_argument("--split", required=True, choices=sorted(SPLITS))
    p.add_argument("--methods", default=None,
                   help=f"comma-separated, from: {', '.join(METHODS)} (default: "
                        f"{','.join(m.name for m in resolve(None))})")
    p.add_argument("--scenes", type=int, default=None, help="only the split's first N scenes")
    p.add_argument("--json", metavar="OUT", help="write the summary and per-scene rows here")
    p.add_argument("--cache", type=Path, default=None,
                   help="folder of generated scenes (default: $AIRPLANES_CACHE, else "
                        "~/.cache/airplanes/synth)")
    p.add_argument("--results", type=Path, default=None,
                   help="folder for the worker's result folders (default: CACHE/results)")
    p.add_argument("--frames", type=int, default=None,
                   help="frames per generated scene (passed to the generator; default: its own)")
    p.add_argument("--synth-args", default="",
                   help="extra generator arguments, one string (e.g. \"--renderer raster\")")
    p.add_argument("--points", type=int, default=200_000, help="points sampled per mesh")
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation's point sampling")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds allowed per worker run")
    return p


def run_worker(method: Method, scene: Path, out: Path, timeout: float) -> dict:
    """Run the worker on one scene; {"ok", "error", "wall_seconds", "report"}."""
    if out.exists():
        shutil.rmtree(out)  # never score a previous run's files
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "core", "reconstruct", str(scene), "--out", str(out),
           *method.args_for(scene)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout,
                              check=False)
    except subprocess.TimeoutExpired:
        return {"ok": False, "error": f"worker timed out after {timeout:.0f} s",
                "wall_seconds": time.perf_counter() - t0, "report": None}
    wall = time.perf_counter() - t0
    last = _last_message(proc.stdout)
    report_path = out / "report.json"
    if proc.returncode != 0 or not report_path.is_file():
        why = last.get("message") if last.get("type") == "error" else None
        why = why or " | ".join((proc.stderr or "").strip().splitlines()[-3:]) or "no output"
        return {"ok": False, "error": f"worker exit {proc.returncode}: {why}", "wall_seconds": wall,
                "report": None}
    return {"ok": True, "error": None, "wall_seconds": wall,
            "report": json.loads(report_path.read_text(encoding="utf-8"))}


def _last_message(stdout: str) -> dict:
    for line in reversed((stdout or "").strip().splitlines()):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(obj, dict):
            return obj
    return {}


def benchmark_row(split: str, spec: SceneSpec, method: Method, args, cache: Path,
                  results: Path, synth_args: list[str]) -> dict:
    from ..evaluate import evaluate_scene

    row = {"split": split, "scene": spec.name, "seed": spec.seed, "preset": spec.preset,
           "method": method.name, "variant": method.variant, "ok": False, "error": None}
    try:
        scene = ensure_scene(cache, split, spec, method.variant == "noisy", args.frames,
                             synth_args, log=log)
    except SceneGenerationError as exc:
        row["error"] = str(exc)
        return row
    out = results / split / method.name / scene.name
    row.update(scene_dir=str(scene), result_dir=str(out))
    run = run_worker(method, scene, out, args.timeout)
    row["wall_seconds"] = run["wall_seconds"]
    if not run["ok"]:
        row["error"] = run["error"]
        return row
    report = run["report"]
    stages = {k: float(v) for k, v in (report.get("stage_seconds") or {}).items()}
    total = float(report.get("total_seconds", sum(stages.values())))
    row.update(stage_seconds=stages, seconds=total)
    try:
        result = evaluate_scene(out, scene, n_points=args.points, seed=args.seed)
    except Exception as exc:  # noqa: BLE001 - a scoring failure fails this row, not the run
        row["error"] = f"evaluation failed: {type(exc).__name__}: {exc}"
        return row
    row.update(ok=True, geometry=result["geometry"], segmentation=result["segmentation"],
               planar=result["planar"], kinds=result.get("kinds"), counts=result["counts"],
               eval_seconds=result["seconds"])
    return row


def summarise(rows: list[dict], methods: list[Method]) -> dict:
    """Per method: means of the table's metrics over scored scenes, medians of the seconds."""
    out = {}
    for m in methods:
        mine = [r for r in rows if r["method"] == m.name]
        ok = [r for r in mine if r["ok"]]
        entry = {"scenes": len(mine), "scored": len(ok), "failed": len(mine) - len(ok)}
        for _, group, key, _ in COLUMNS:
            values = [r[group][key] for r in ok]
            entry[f"{group}.{key}"] = statistics.fmean(values) if values else None
        secs = [r["seconds"] for r in ok]
        entry["median_seconds"] = statistics.median(secs) if secs else None
        stages: dict[str, list[float]] = {}
        for r in ok:
            for name, s in r["stage_seconds"].items():
                stages.setdefault(name, []).append(s)
        entry["median_stage_seconds"] = {k: statistics.median(v) for k, v in stages.items()}
        entry["kinds"] = pool_groups([r.get("kinds") for r in ok])
        out[m.name] = entry
    return out


def _cell(value, fmt: str) -> str:
    return "–" if value is None else fmt.format(value)


def format_tables(summary: dict) -> str:
    head = ["method", "scenes"] + [c[0] for c in COLUMNS] + ["s / scene"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, e in summary.items():
        scenes = f"{e['scored']}" + (f" ({e['failed']} failed)" if e["failed"] else "")
        cells = [name, scenes] + [_cell(e[f"{g}.{k}"], f) for _, g, k, f in COLUMNS]
        cells.append(_cell(e["median_seconds"], "{:.1f}"))
        lines.append("| " + " | ".join(cells) + " |")
    stages: list[str] = []
    for e in summary.values():
        stages += [s for s in e["median_stage_seconds"] if s not in stages]
    if stages:
        lines += ["", "Median seconds per stage:", "",
                  "| method | " + " | ".join(stages) + " |", "|" + "---|" * (len(stages) + 1)]
        for name, e in summary.items():
            st = e["median_stage_seconds"]
            lines.append(f"| {name} | " + " | ".join(_cell(st.get(s), "{:.2f}") for s in stages)
                         + " |")
    kinds = {name: e["kinds"] for name, e in summary.items() if e.get("kinds")}
    if kinds:
        lines += ["", "Per-plane IoU by kind of GT plane (mean over all scenes' planes):", "",
                  format_kind_table(kinds)]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        methods = resolve(args.methods)
    except KeyError as exc:
        parser.error(str(exc.args[0]))
    if not methods:
        parser.error("no methods to run")
    specs = SPLITS[args.split]
    if args.scenes is not None:
        if args.scenes < 1:
            parser.error("--scenes must be at least 1")
        specs = specs[:args.scenes]
    cache = (args.cache or default_cache()).expanduser().resolve()
    results = (args.results or cache / "results").expanduser().resolve()
    synth_args = shlex.split(args.synth_args)

    rows = []
    t0 = time.perf_counter()
    doc = {"split": args.split, "methods": [m.name for m in methods],
           "scenes": [s.name for s in specs], "cache": str(cache), "results": str(results),
           "settings": {"frames": args.frames, "synth_args": synth_args,
                        "points": args.points, "seed": args.seed}}
    for i, spec in enumerate(specs):
        for method in methods:
            log(f"[{args.split} {i + 1}/{len(specs)}] {spec.name}: {method.name}")
            row = benchmark_row(args.split, spec, method, args, cache, results, synth_args)
            if row["ok"]:
                log(f"  chamfer {row['geometry']['chamfer']:.2f} cm, VOI "
                    f"{row['segmentation']['voi']:.3f}, {row['seconds']:.1f} s")
            else:
                log(f"  failed: {row['error']}")
            rows.append(row)
            if args.json:  # rewritten after every row: an interrupted run keeps the rows done
                _write_json(args.json, doc, rows, methods, t0, complete=False)

    summary = summarise(rows, methods)
    table = format_tables(summary)
    print(f"Split {args.split}, {len(specs)} scenes"
          + (f", {args.frames} frames each" if args.frames else "")
          + ". Distances in cm, F1 in %; means over scenes.\n")
    print(table)
    if args.json:
        _write_json(args.json, doc, rows, methods, t0, complete=True)
    return 0 if all(r["ok"] for r in rows) else 1


def _write_json(path: str, doc: dict, rows: list[dict], methods: list[Method], t0: float,
                complete: bool) -> None:
    """The run's JSON so far (``complete`` false while scenes remain), replaced atomically."""
    summary = summarise(rows, methods)
    full = {**doc, "complete": complete, "seconds": time.perf_counter() - t0,
            "summary": summary, "table": format_tables(summary), "rows": rows}
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".partial")
    tmp.write_text(json.dumps(full, indent=2), encoding="utf-8")
    tmp.replace(out)
