"""``python -m lab evaluate-cues SCENE... [--step 10] [--cues default|oracle] [--set N=V]
[--json OUT]``.

Runs a cue provider on every ``--step``-th frame of synthetic scenes (at the pipeline's cue
resolution) and scores its 2-D plane segments against the scenes' GT instance masks
(:mod:`lab.evaluate.cues`): purity of the GT planes (all, seen whole, cut apart by an occluder),
segment precision, and per plane kind the share of pixels in a segment of their own. Exit codes:
0 scored, 1 a scene failed, 2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

from core.errors import AirPlanesError

from .cues import CueScores, add_frame


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab evaluate-cues",
                                description="Score 2-D plane segments against GT instance masks.")
    p.add_argument("scenes", nargs="+", help="synthetic scene folders (with gt/instances)")
    p.add_argument("--step", type=int, default=10, help="score every N-th frame (default 10)")
    p.add_argument("--cues", choices=("default", "oracle"), default="default")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a TrainingFreeParams field for --cues default, e.g. far_color_tol=0 "
                        "(repeatable; values are JSON)")
    p.add_argument("--kinds", type=int, default=12, help="plane kinds listed per scene")
    p.add_argument("--json", metavar="OUT", help="write every scene's scores here")
    return p


def provider_params(pairs: list[str]) -> dict:
    """``["far_color_tol=0", ...]`` -> ``{"far_color_tol": 0}``; unknown names are refused."""
    from dataclasses import fields

    from core.cues.training_free import TrainingFreeParams

    known = {f.name for f in fields(TrainingFreeParams)}
    out = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or name not in known:
            raise ValueError(f"--set {pair!r}: expected NAME=VALUE with NAME one of "
                             f"{', '.join(sorted(known))}")
        out[name] = json.loads(value)
    return out


def score_scene(scene: Path, step: int, cues: str, params: dict | None = None) -> CueScores:
    from core.cues import make_provider
    from core.cues.base import CUE_SIZE, resize_inputs
    from core.cues.oracle import OracleCues, read_instance_mask
    from core.depth.sensor import depth_intrinsics, load_depth
    from core.imageio import fit_width, load_color
    from core.readers import read_capture

    capture = read_capture(scene)
    planes_file = scene / "gt" / "planes.json"
    if not planes_file.is_file():
        raise AirPlanesError(f"{scene}: no gt/planes.json (not a synthetic scene?)")
    kinds = {int(p["id"]): str(p["kind"]) for p in json.loads(planes_file.read_text())["planes"]}
    picked = list(range(0, len(capture.frames), max(1, step)))
    names = [capture.frames[i].name for i in picked]
    provider = (OracleCues.from_scene(scene, names) if cues == "oracle"
                else make_provider(cues, **(params or {})))
    scores = CueScores()
    for n, i in enumerate(picked):
        frame = capture.frames[i]
        size = frame.depth_size or frame.color_size
        c, d, K = resize_inputs(load_color(frame, size), load_depth(capture, frame, size),
                                depth_intrinsics(frame, size), fit_width(size, CUE_SIZE[0]))
        segments = provider(c, d, K, index=n).segments
        gt = read_instance_mask(scene / "gt" / "instances" / f"{frame.name}.png")
        gt = cv2.resize(gt.astype("int32"), segments.shape[::-1], interpolation=cv2.INTER_NEAREST)
        add_frame(scores, segments, gt, kinds)
    return scores


def _line(name: str, s: CueScores, kinds: int) -> str:
    head = (f"{name}: purity {s.purity:.3f} (seen whole {s.purity_whole:.3f}, cut apart "
            f"{s.purity_cut:.3f} on {100 * s.cut_share:.0f}% of plane pixels), "
            f"precision {s.precision:.3f}")
    owned = ", ".join(f"{k} {o:.2f}" for k, (_, o) in list(s.owned().items())[:kinds])
    return f"{head}\n  owned: {owned}"


def main(argv: list[str]) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        params = provider_params(args.set)
    except ValueError as exc:
        print(exc, file=sys.stderr)
        return 2
    results, total, failed = {}, CueScores(), False
    for scene in map(Path, args.scenes):
        try:
            s = score_scene(scene, args.step, args.cues, params)
        except (AirPlanesError, OSError, KeyError, ValueError) as exc:
            print(f"{scene}: {exc}", file=sys.stderr)
            failed = True
            continue
        print(_line(scene.name, s, args.kinds), flush=True)
        results[scene.name] = s.summary()
        total.add(s)
    if len(results) > 1:
        print(_line("all scenes", total, args.kinds))
        results["all"] = total.summary()
    if args.json:
        tmp = Path(args.json).with_suffix(".tmp")
        tmp.write_text(json.dumps(results, indent=1))
        tmp.replace(args.json)
    return 1 if failed or not results else 0
