"""``python -m core texture RESULT_DIR [--texel 0.01]``: photo textures for a finished result.

Reads the result's capture (named in report.json) and keyframes, bakes one PNG per plane and
``textures.json`` (docs/CONTRACTS.md) into the folder atomically; earlier textures stay until the
new ones are complete. Prints the worker's JSON lines (core/progress.py); exit 0 done, 1 failed
(the last line names the file or setting at fault), 2 bad command line.
"""

from __future__ import annotations

import argparse
import dataclasses

from ..config import ReconstructionConfig, check_value, config_fields, field_option, range_text
from ..errors import AirPlanesError
from ..progress import Progress


def _texel_field() -> dataclasses.Field:
    """The config field ``texel``: its help, unit and allowed range are the flag's."""
    return next(f for f in config_fields() if f.name == "texel")


def build_parser() -> argparse.ArgumentParser:
    f = _texel_field()
    p = argparse.ArgumentParser(prog="python -m core texture",
                                description="Bake photo textures for a result folder's planes.")
    p.add_argument("result", help="result folder written by `python -m core reconstruct`")
    p.add_argument("--texel", type=float, default=None, metavar="M",
                   help=f"{field_option(f).help} ({range_text(f)}; default: the result's, "
                        f"else {ReconstructionConfig().texel:g})")
    return p


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    problem = "" if args.texel is None else check_value(_texel_field(), args.texel)
    if problem:
        parser.error(problem)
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
