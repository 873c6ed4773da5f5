"""``python -m core texture RESULT_DIR [--texel 0.01]``: photo textures for a finished result.

Reads the result's capture (named in report.json) and keyframes, bakes one PNG per plane and
``textures.json`` (docs/CONTRACTS.md) into the folder atomically; earlier textures stay until the
new ones are complete. Prints the worker's JSON lines (core/progress.py); exit 0 done, 1 failed
(the last line names the file or setting at fault), 2 bad command line.
"""

from __future__ import annotations

import argparse

from ..config import ReconstructionConfig
from ..errors import AirPlanesError
from ..progress import Progress


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core texture",
                                description="Bake photo textures for a result folder's planes.")
    p.add_argument("result", help="result folder written by `python -m core reconstruct`")
    p.add_argument("--texel", type=float, default=None, metavar="M",
                   help=f"metres per texel (default: the result's, else "
                        f"{ReconstructionConfig().texel})")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if args.texel is not None and not 0.001 <= args.texel <= 0.5:
        build_parser().error(f"--texel {args.texel}: must be within 0.001..0.5 metres")
    progress = Progress(weights={"texture": 1.0})
    progress.stage("texture", "baking photo textures")
    try:
        from ..texture.result import bake_result

        doc = bake_result(args.result, args.texel, progress.update)
    except AirPlanesError as exc:
        progress.error(str(exc))
        return 1
    except (ValueError, OSError) as exc:
        progress.error(str(exc))
        return 1
    except MemoryError:
        progress.error("out of memory while baking textures: use a larger --texel")
        return 1
    progress.done(args.result, {"planes": len(doc["planes"]), "megabytes": doc["megabytes"],
                                "seconds": doc["seconds"], "views": doc["views"]})
    return 0
