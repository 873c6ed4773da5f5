"""``python -m lab evaluate-depth CAPTURE [CAPTURE ...] [--width 256] [--json OUT] [--align]``.

Runs the multi-view stereo (core/depth/mvs) on each capture's keyframes from its colour images alone
and scores the depth against the capture's own depth images (``gt/depth_clean`` when a synthetic
scene's depth is noisy): AbsRel, delta < 1.25, delta < 1.05 on every valid pixel and on the pixels
the confidence mask keeps, and the fraction it keeps. ``--align`` also measures the shift between
the depth images' discontinuities and the colour edges (for captures whose two sensors are not
registered, e.g. 7-Scenes) and the error that shift alone causes. Exit codes: 0 scored, 1 a capture
failed, 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from core.errors import AirPlanesError

from .depth import depth_metrics, pooled


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab evaluate-depth",
                                description="Score multi-view stereo depth against a "
                                            "capture's depth.")
    p.add_argument("captures", nargs="+", help="capture folders with depth images")
    p.add_argument("--width", type=int, default=256, help="MVS working width (default 256)")
    p.add_argument("--max-keyframes", type=int, default=0,
                   help="thin to this many keyframes (0: all)")
    p.add_argument("--max-depth", type=float, default=5.0, help="ground truth beyond is ignored")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--align", action="store_true",
                   help="also measure the depth-to-colour edge misalignment and its error")
    p.add_argument("--json", metavar="OUT", help="write every scene's metrics here")
    return p


def ground_truth(capture, keep: list[int], size: tuple[int, int]) -> np.ndarray:
    """(K, h, w) reference depth of the keyframes at ``size``: gt/depth_clean when present."""
    from core.depth.sensor import load_depth

    out = []
    for i in keep:
        frame = capture.frames[i]
        clean = Path(capture.root) / "gt" / "depth_clean" / f"{frame.name}.depth.png"
        if clean.is_file():
            frame = replace(frame, depth_path=clean)
        if frame.depth_path is None:
            raise AirPlanesError(
                f"{capture.root}: frame {frame.name} has no depth image to score against")
        out.append(load_depth(capture, frame, size))
    return np.stack(out)


def evaluate_capture(path: str, args) -> dict:
    from core.depth.mvs.capture_depth import capture_mvs
    from core.depth.mvs.stereo import to_grey
    from core.imageio import load_color
    from core.keyframes import select_keyframes
    from core.readers import read_capture

    capture = read_capture(path)
    keep = select_keyframes(capture.poses(), max_keyframes=args.max_keyframes)
    result, _, size = capture_mvs(capture, keep, args.width, args.device)
    gt = ground_truth(capture, keep, size)
    row = {"capture": str(path), "keyframes": len(keep), "size": list(size),
           **depth_metrics(result.raw, result.mask, gt, args.max_depth),
           "photometric_only": depth_metrics(result.raw, result.confident, gt, args.max_depth),
           "seconds": result.seconds}
    if args.align:
        from .depth_align import best_shift, shift_depth, shift_error

        greys = np.stack([to_grey(load_color(capture.frames[i], size)) for i in keep])
        (dx, dy), _ = best_shift(greys, gt)
        registered = np.stack([shift_depth(d, dx, dy) for d in gt])
        row["alignment"] = {"shift_px": [dx, dy], "width": size[0],
                            "shift_alone": shift_error(gt, dx, dy, args.max_depth),
                            "against_registered": depth_metrics(result.raw, result.mask, registered,
                                                                args.max_depth)}
    return row


def fmt(m: dict) -> str:
    a, k = m["all"], m["masked"]
    return (f"{a['abs_rel']:.3f} {a['delta_1.25']:.3f} {a['delta_1.05']:.3f} | "
            f"{k['abs_rel']:.3f} {k['delta_1.25']:.3f} {k['delta_1.05']:.3f} | {m['kept']:.3f}")


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    rows, failed = [], 0
    print("capture | keyframes | all: AbsRel d<1.25 d<1.05 | masked: AbsRel d<1.25 d<1.05 | kept "
          "| s/keyframe")
    for path in args.captures:
        try:
            row = evaluate_capture(path, args)
        except AirPlanesError as exc:
            print(f"{path}: {exc}", file=sys.stderr)
            failed += 1
            continue
        rows.append(row)
        print(f"{Path(path).name} | {row['keyframes']} | {fmt(row)} | "
              f"{row['seconds']['per_keyframe']:.2f}", flush=True)
        if "alignment" in row:
            al = row["alignment"]
            print(f"  depth-to-colour shift {al['shift_px']} px at width {al['width']}; that shift "
                  f"alone: {fmt(al['shift_alone'])}; MVS against the shifted depth: "
                  f"{fmt(al['against_registered'])}", flush=True)
    if rows:
        total = pooled(rows)
        n_key = sum(r["keyframes"] for r in rows)
        median = np.median([r["seconds"]["per_keyframe"] for r in rows])
        print(f"pooled ({len(rows)} captures) | {n_key} | {fmt(total)} | {median:.2f} (median)")
        if args.json:
            Path(args.json).write_text(json.dumps({"pooled": total, "captures": rows}, indent=1))
    return 1 if failed else 0
