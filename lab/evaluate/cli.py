"""``python -m lab evaluate PRED_DIR GT_DIR [--json OUT] [--seed S]``: score one result.

Prints the metrics (distances in cm, precision / recall / F1 in %), then the per-plane IoU by kind
of GT plane (kinds.py), and optionally writes them as JSON. Exit codes: 0 scored, 1 a folder lacks
what the evaluation needs, 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.errors import AirPlanesError
from core.results.writer import _json_default

ROWS = [  # (group, key, label, format)
    ("geometry", "accuracy", "accuracy (cm)", "{:.2f}"),
    ("geometry", "completion", "completion (cm)", "{:.2f}"),
    ("geometry", "chamfer", "chamfer (cm)", "{:.2f}"),
    ("geometry", "precision", "precision (%)", "{:.2f}"),
    ("geometry", "recall", "recall (%)", "{:.2f}"),
    ("geometry", "f1", "F1 (%)", "{:.2f}"),
    ("segmentation", "voi", "VOI", "{:.3f}"),
    ("segmentation", "ri", "RI", "{:.3f}"),
    ("segmentation", "sc", "SC", "{:.3f}"),
    ("planar", "fidelity", "planar fidelity (cm)", "{:.2f}"),
    ("planar", "accuracy", "planar accuracy (cm)", "{:.2f}"),
    ("planar", "chamfer", "planar chamfer (cm)", "{:.2f}"),
]


def build_parser() -> argparse.ArgumentParser:
    from .scene import N_POINTS
    from .visibility import MARGIN_M

    p = argparse.ArgumentParser(prog="python -m lab evaluate",
                                description="Score a result folder against a synthetic scene's GT.")
    p.add_argument("pred_dir",
                   help="result folder of `python -m core reconstruct` (planar_mesh.ply)")
    p.add_argument("gt_dir", help="scene folder of `python -m lab synth` (capture + gt/)")
    p.add_argument("--json", metavar="OUT", help="also write the metrics to this JSON file")
    p.add_argument("--seed", type=int, default=0, help="seed of the point sampling")
    p.add_argument("--points", type=int, default=N_POINTS, help="points sampled on each mesh")
    p.add_argument("--visibility-margin", type=float, default=MARGIN_M,
                   help="metres behind the GT depth that still count as seen")
    return p


def format_metrics(result: dict) -> str:
    lines = [f"{label:<22} {fmt.format(result[group][key])}" for group, key, label, fmt in ROWS]
    c, s = result["counts"], result["settings"]
    lines.append(f"{'GT planes seen':<22} {c['gt_planes_seen']}")
    lines.append(f"{'predicted planes':<22} {c['pred_planes']}")
    lines.append(f"{'visibility':<22} {s['visibility']} "
                 f"({result['geometry']['pred_points_visible']}/{result['geometry']['pred_points']}"
                 " predicted points seen)")
    if result.get("kinds"):
        from .kinds import format_kind_table

        lines += ["", format_kind_table({"this result": result["kinds"]["groups"]})]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    from .scene import evaluate_scene

    try:
        result = evaluate_scene(args.pred_dir, args.gt_dir, n_points=args.points, seed=args.seed,
                                margin=args.visibility_margin)
    except AirPlanesError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(format_metrics(result))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2, default=_json_default), encoding="utf-8")
    return 0
