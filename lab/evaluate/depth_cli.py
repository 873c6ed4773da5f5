"""``python -m lab evaluate-depth CAPTURE [CAPTURE ...] [--width 256] [--json OUT] [--align]``.

Runs the multi-view stereo (core/depth/mvs) on each capture's keyframes from its colour images alone
and scores the depth against the capture's own depth images (``gt/depth_clean`` when a synthetic
scene's depth is noisy): AbsRel, delta < 1.25, delta < 1.05 on every valid pixel and on the pixels
the confidence mask keeps, and the fraction it keeps; then (``--completion on``, the default) the
planar completion's depth, over all pixels and split by source (stereo, completed).
``--depth-bins 0,1,2,3,4,5`` also splits these by the reference depth (metres: each source's
share of a bin's pixels and its AbsRel). ``--color-intrinsics`` replaces the colour camera's
intrinsics, as reconstruct's flag does (the reference depth is reprojected into the colour
camera's pixels). ``--align`` also measures the shift between the depth images' discontinuities
and the colour edges (for captures whose two sensors are not registered, e.g. 7-Scenes) and the
error that shift alone causes. Exit codes: 0 scored, 1 a capture failed, 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from core.errors import AirPlanesError

from .depth import binned_errors, depth_errors, depth_metrics, pooled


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
    p.add_argument("--completion", choices=("on", "off"), default="on",
                   help="also score the planar completion (core/depth/completion), split by "
                        "source (default on)")
    p.add_argument("--color-intrinsics", default="", metavar="FX,FY,CX,CY",
                   help="replace the colour camera's intrinsics, as reconstruct's flag does "
                        "(the reference depth is reprojected into the colour camera's pixels)")
    p.add_argument("--depth-bins", default="", metavar="E0,E1,...",
                   help="also score per reference-depth bin between these edges, in metres "
                        "(e.g. 0,1,2,3,4,5)")
    p.add_argument("--json", metavar="OUT", help="write every scene's metrics here")
    return p


def ground_truth(capture, keep: list[int], size: tuple[int, int]) -> np.ndarray:
    """(K, h, w) reference depth of the keyframes at ``size`` in the colour camera's pixels:
    gt/depth_clean when present."""
    from core.depth.sensor import load_depth_in_color

    out = []
    for i in keep:
        frame = capture.frames[i]
        clean = Path(capture.root) / "gt" / "depth_clean" / f"{frame.name}.depth.png"
        if clean.is_file():
            frame = replace(frame, depth_path=clean)
        if frame.depth_path is None:
            raise AirPlanesError(
                f"{capture.root}: frame {frame.name} has no depth image to score against")
        out.append(load_depth_in_color(capture, frame, size))
    return np.stack(out)


def evaluate_capture(path: str, args) -> dict:
    from core.depth.mvs.capture_depth import capture_mvs
    from core.depth.mvs.stereo import to_grey
    from core.imageio import load_color
    from core.keyframes import select_keyframes
    from core.readers import read_capture
    from core.readers.color_intrinsics import with_color_intrinsics

    capture = with_color_intrinsics(read_capture(path), args.color_intrinsics)
    keep = select_keyframes(capture.poses(), max_keyframes=args.max_keyframes)
    result, Ks, size = capture_mvs(capture, keep, args.width, args.device)
    gt = ground_truth(capture, keep, size)
    row = {"capture": str(path), "keyframes": len(keep), "size": list(size),
           **depth_metrics(result.raw, result.mask, gt, args.max_depth),
           "photometric_only": depth_metrics(result.raw, result.confident, gt, args.max_depth),
           "seconds": result.seconds}
    edges = args.depth_edges
    if edges:
        valid = (gt > 0) & (gt <= args.max_depth) & np.isfinite(gt)
        row["by_depth"] = binned_errors(result.raw, gt, {"all": valid,
                                                         "stereo": valid & result.mask}, edges)
    if args.completion == "on":
        row["completion"] = completion_metrics(capture, keep, result, Ks, size, gt, args)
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


def completion_metrics(capture, keep, result, Ks, size, gt, args) -> dict:
    """The completed depth against ``gt``: over every valid pixel (a pixel without depth is a
    miss), over the pixels with depth, and per source (stereo, completed); the share of valid
    pixels each covers, and the completion's seconds."""
    from core.depth.completion import COMPLETED, STEREO
    from core.depth.keyframes import complete_keyframes

    done = complete_keyframes(capture, keep, result.depths, Ks, capture.poses()[keep], size,
                              args.device)
    valid = (gt > 0) & (gt <= args.max_depth) & np.isfinite(gt)
    parts = {"all": valid, "with_depth": valid & (done.source > 0),
             "stereo": valid & (done.source == STEREO),
             "completed": valid & (done.source == COMPLETED)}
    n = max(int(valid.sum()), 1)
    out = {**{k: {**depth_errors(done.depths, gt, m), "share": float(m.sum() / n)}
              for k, m in parts.items()}, "seconds": done.seconds}
    edges = args.depth_edges
    if edges:
        out["by_depth"] = binned_errors(done.depths, gt, {k: parts[k] for k in
                                                          ("all", "stereo", "completed")}, edges)
    return out


def parse_bins(text: str) -> list[float]:
    """``--depth-bins``'s edges (increasing metres), [] when not given."""
    if not text:
        return []
    try:
        edges = [float(e) for e in text.split(",")]
    except ValueError:
        raise SystemExit(f"--depth-bins: not numbers: {text!r}") from None
    if len(edges) < 2 or any(b <= a for a, b in zip(edges, edges[1:])):
        raise SystemExit(f"--depth-bins: need two or more increasing edges, got {text!r}")
    return edges


def pooled_bins(rows: list[list[dict]]) -> list[dict]:
    """Pixel-weighted means of several captures' :func:`binned_errors` (same edges)."""
    out = []
    for parts in zip(*rows):
        row: dict = {"lo": parts[0]["lo"], "hi": parts[0]["hi"]}
        names = [k for k in parts[0] if k not in ("lo", "hi")]
        n_bin = sum(p[names[0]]["pixels"] for p in parts)
        for k in names:
            w = np.array([p[k]["pixels"] for p in parts], float)
            row[k] = {m: float(np.nansum([p[k][m] * wi for p, wi in zip(parts, w)]) / w.sum())
                      if w.sum() else float("nan") for m in ("abs_rel", "delta_1.05")}
            row[k].update(pixels=int(w.sum()), share=float(w.sum() / max(n_bin, 1)))
        out.append(row)
    return out


def fmt_bins(bins: list[dict]) -> str:
    """One line per depth bin: each source's share of the bin's pixels and its AbsRel."""
    lines = []
    for b in bins:
        cells = [f"{k} {b[k]['share']:.3f} AbsRel {b[k]['abs_rel']:.3f}"
                 for k in b if k not in ("lo", "hi", "all")]
        lines.append(f"    {b['lo']:g}-{b['hi']:g} m ({b['all']['pixels']} px): "
                     + " | ".join(cells))
    return "\n".join(lines)


def fmt_completion(c: dict) -> str:
    return " | ".join(f"{k} {c[k]['share']:.3f} of pixels, AbsRel {c[k]['abs_rel']:.3f}, "
                      f"d<1.05 {c[k]['delta_1.05']:.3f}"
                      for k in ("with_depth", "stereo", "completed", "all"))


def pooled_completion(rows: list[dict]) -> dict:
    """Pixel-weighted means of the completion metrics of several captures."""
    out = {}
    for k in ("all", "with_depth", "stereo", "completed"):
        w = np.array([r["completion"][k]["pixels"] for r in rows], float)
        n_all = np.array([r["completion"]["all"]["pixels"] for r in rows], float)
        out[k] = {m: float(np.nansum([r["completion"][k][m] * wi for r, wi in zip(rows, w)])
                           / max(w.sum(), 1)) for m in ("abs_rel", "delta_1.25", "delta_1.05")}
        out[k].update(pixels=int(w.sum()), share=float(w.sum() / max(n_all.sum(), 1)))
    return out


def fmt(m: dict) -> str:
    a, k = m["all"], m["masked"]
    return (f"{a['abs_rel']:.3f} {a['delta_1.25']:.3f} {a['delta_1.05']:.3f} | "
            f"{k['abs_rel']:.3f} {k['delta_1.25']:.3f} {k['delta_1.05']:.3f} | {m['kept']:.3f}")


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:  # checked before any capture is read (exit 2, as for other bad flags)
        args.depth_edges = parse_bins(args.depth_bins)
    except SystemExit as exc:
        parser.error(str(exc))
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
        if "by_depth" in row:
            print(f"  stereo by reference depth:\n{fmt_bins(row['by_depth'])}", flush=True)
        if "by_depth" in row.get("completion", {}):
            print(f"  with completion by reference depth:\n"
                  f"{fmt_bins(row['completion']['by_depth'])}", flush=True)
        if "completion" in row:
            print(f"  with planar completion ({row['completion']['seconds']['per_keyframe']:.2f} "
                  f"s/keyframe): {fmt_completion(row['completion'])}", flush=True)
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
        if all("completion" in r for r in rows):
            total["completion"] = pooled_completion(rows)
            print(f"  pooled with planar completion: {fmt_completion(total['completion'])}")
        if all("by_depth" in r for r in rows):
            total["by_depth"] = pooled_bins([r["by_depth"] for r in rows])
            print(f"  pooled stereo by reference depth:\n{fmt_bins(total['by_depth'])}")
            if all("by_depth" in r.get("completion", {}) for r in rows):
                total["completion"]["by_depth"] = pooled_bins(
                    [r["completion"]["by_depth"] for r in rows])
                print(f"  pooled with completion by reference depth:\n"
                      f"{fmt_bins(total['completion']['by_depth'])}")
        if args.json:
            Path(args.json).write_text(json.dumps({"pooled": total, "captures": rows}, indent=1))
    return 1 if failed else 0
