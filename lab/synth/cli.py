"""``python -m lab synth OUT --seed N [--preset NAME] [--depth-noise] [--frames N] [--size WxH]
[--samples S] [--renderer cycles|raster] [--color-format png|jpg] [--gt-spacing M] [--threads T]``

Writes one synthetic room with exact ground truth to OUT (see docs/CONTRACTS.md). Progress goes
to stderr; the last line on stdout is the report as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

from core.errors import AirPlanesError

from .generate import RENDERERS, generate_scene
from .presets import PRESETS


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 320x240, got {text!r}") from None
    if w < 16 or h < 12:
        raise argparse.ArgumentTypeError("size must be at least 16x12")
    return w, h


def _ranged(kind: type, low: float, high: float):
    """An argparse type: a ``kind`` number from ``low`` to ``high``, refused at parse time."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"a number expected, got {text!r}") from None
        if not low <= value <= high:  # also refuses nan
            raise argparse.ArgumentTypeError(f"must be from {low} to {high}, not {text}")
        return value

    parse.__name__ = kind.__name__
    return parse


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab synth", description=__doc__.split("\n\n")[1])
    p.add_argument("out", help="scene folder to write (replaced if it holds an earlier scene)")
    p.add_argument("--seed", type=_ranged(int, 0, 2**32 - 1), required=True)
    p.add_argument("--preset", choices=PRESETS, default="default",
                   help="room recipe; default picks one at random by seed")
    p.add_argument("--depth-noise", action="store_true",
                   help="Kinect-like sensor noise on the capture's depth (clean depth in "
                        "gt/depth_clean)")
    p.add_argument("--frames", type=_ranged(int, 2, 2000), default=60,
                   help="number of frames, 2 to 2000 (40-120 suggested)")
    p.add_argument("--size", type=_size, default=(320, 240),
                   help="image size WxH (default 320x240)")
    p.add_argument("--samples", type=_ranged(int, 1, 4096), default=8,
                   help="Cycles samples per pixel, denoised with OpenImageDenoise (default 8)")
    p.add_argument("--renderer", choices=RENDERERS, default="cycles",
                   help="cycles (bpy, CPU) or raster (numpy shading, no bpy, ~10x faster)")
    p.add_argument("--color-format", choices=("png", "jpg"), default="png")
    p.add_argument("--gt-spacing", type=_ranged(float, 0.002, 0.5), default=0.02,
                   help="ground-truth mesh vertex spacing (m, 0.002 to 0.5)")
    p.add_argument("--threads", type=_ranged(int, 1, 256), default=2,
                   help="Cycles CPU threads, 1 to 256 (default 2)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)

    def progress(fraction: float, message: str) -> None:
        print(f"[{fraction * 100:5.1f}%] {message}", file=sys.stderr, flush=True)

    try:
        report = generate_scene(args.out, args.seed, preset=args.preset, frames=args.frames,
                                size=args.size, depth_noise=args.depth_noise,
                                samples=args.samples, renderer=args.renderer,
                                color_format=args.color_format, gt_spacing=args.gt_spacing,
                                threads=args.threads, progress=progress)
    except (AirPlanesError, RuntimeError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(report))
    return 0
