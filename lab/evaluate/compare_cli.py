"""``python -m lab compare-planes REFERENCE RESULT [--threshold 0.10] [--json OUT]``.

Scores one result folder's planes against another's of the same capture (for a real room, a
colour-only run against its sensor-depth run): plane area and count of each, the area share, and
accuracy / completion / chamfer (cm) and precision / recall / F1 (%) at the threshold between
their planar meshes. Exit codes: 0 scored, 1 a folder lacks its planar mesh, 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.errors import AirPlanesError

from .compare import N_POINTS, THRESHOLD_M, compare_results


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab compare-planes",
                                description="Score a result's planes against another result's.")
    p.add_argument("reference", type=Path, help="result folder taken as the reference")
    p.add_argument("result", type=Path, help="result folder to score")
    p.add_argument("--threshold", type=float, default=THRESHOLD_M,
                   help=f"precision / recall distance in metres (default {THRESHOLD_M})")
    p.add_argument("--points", type=int, default=N_POINTS,
                   help=f"points drawn on each planar mesh (default {N_POINTS})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, metavar="OUT", help="also write the numbers here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        r = compare_results(args.reference, args.result, args.threshold, args.points, args.seed)
    except AirPlanesError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    g = r["geometry"]
    print(f"reference: {r['reference']['planes']} planes, {r['reference']['area_m2']:.2f} m2")
    print(f"result:    {r['result']['planes']} planes, {r['result']['area_m2']:.2f} m2 "
          f"({100 * r['area_share']:.1f}% of the reference)")
    print(f"accuracy {g['accuracy']:.2f} cm, completion {g['completion']:.2f} cm, chamfer "
          f"{g['chamfer']:.2f} cm; precision {g['precision']:.1f}%, recall {g['recall']:.1f}%, "
          f"F1 {g['f1']:.1f}% at {100 * args.threshold:g} cm")
    if args.json:
        tmp = args.json.with_name(args.json.name + ".tmp")
        tmp.write_text(json.dumps(r, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
