"""``python -m core reconstruct CAPTURE --out DIR [options]``: the worker the Blender side starts.

Every option is a field of :class:`core.config.ReconstructionConfig`; this module only turns the
fields into argparse arguments and back. Progress and the final ``done``/``error`` line follow
core/progress.py. Exit codes: 0 done, 1 failed (the last stdout line says why), 2 bad command
line, 130 interrupted or cancelled.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import signal
import sys
import traceback

from ..config import (
    ReconstructionConfig,
    check_value,
    cli_flag,
    config_fields,
    field_option,
    field_type,
    range_text,
)
from ..errors import AirPlanesError
from ..progress import Progress
from ..results.writer import os_error_text

GROUPS = {  # argparse group titles, in the order the help lists them
    "method": "method", "capture": "capture", "keyframes": "keyframes", "depth": "depth",
    "fusion": "TSDF fusion", "embeddings": "per-scene embedding MLP",
    "grouping": "plane grouping (RANSAC)", "online": "online mode", "texture": "photo textures",
}


class Cancelled(Exception):
    pass


def _on_sigterm(signum, frame):  # turn SIGTERM into an exception so staging folders are removed
    raise Cancelled("cancelled")


def _parse_value(f: dataclasses.Field):
    """An argparse ``type`` that parses and range-checks field ``f``'s value."""
    kind = field_type(f)

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{'an integer' if kind is int else 'a number'} expected, got {text!r}") from None
        problem = check_value(f, value)
        if problem:
            raise argparse.ArgumentTypeError(problem.split(" ", 1)[1])
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def _help(f: dataclasses.Field, default: object) -> str:
    opt = field_option(f)
    text = opt.help
    if opt.choices:
        text += "; " + "; ".join(f"{v}: {d}" for v, _, d in opt.choices)
    extra = range_text(f) if field_type(f) in (int, float) else ""
    if default is None:
        extra = ", ".join(x for x in (extra, f"default: {opt.none_means}") if x)
    elif not isinstance(default, bool) and default != "":
        extra = ", ".join(x for x in (extra, f"default: {default:g}" if isinstance(
            default, float) else f"default: {default}") if x)
    return f"{text} ({extra})" if extra else text


def add_config_arguments(parser: argparse.ArgumentParser,
                         names: tuple[str, ...] | None = None) -> None:
    """One argument per config field (or per field in ``names``), grouped by stage, named and
    checked as the field says."""
    default = ReconstructionConfig()
    groups = {key: parser.add_argument_group(title) for key, title in GROUPS.items()}
    for f in config_fields():
        if names is not None and f.name not in names:
            continue
        opt, kind, value = field_option(f), field_type(f), getattr(default, f.name)
        group = groups[opt.group]
        kw = dict(dest=f.name, default=value, help=_help(f, value))
        if kind is bool:
            group.add_argument(cli_flag(f), action=argparse.BooleanOptionalAction, **kw)
        elif opt.choices:
            group.add_argument(cli_flag(f), choices=[c[0] for c in opt.choices], **kw)
        elif kind is str:
            group.add_argument(cli_flag(f), metavar=opt.path.upper() or "TEXT", **kw)
        else:
            group.add_argument(cli_flag(f), type=_parse_value(f), metavar=opt.unit.upper()
                               or ("N" if kind is int else "X"), **kw)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core reconstruct",
                                description="Reconstruct planes from a posed capture.")
    p.add_argument("capture", help="capture folder or file (see the README's formats table)")
    p.add_argument("--out", required=True, help="result folder (created; results replace old ones)")
    add_config_arguments(p)
    return p


def config_from_args(args: argparse.Namespace) -> ReconstructionConfig:
    return ReconstructionConfig(**{f.name: getattr(args, f.name) for f in config_fields()})


def parse_config(argv: list[str]) -> tuple[argparse.Namespace, ReconstructionConfig]:
    """The command line ``argv`` as (namespace, config); a bad line exits with status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.online and args.method != "airplanes") or (args.follow and not args.online):
        parser.error("--online needs --method airplanes, and --follow needs --online")
    try:
        return args, config_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))


def main(argv: list[str]) -> int:
    args, config = parse_config(argv)
    progress = Progress(weights=_weights(config))
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        # Imported here: this module's parser also serves the Blender side, which has no OpenCV.
        from ..readers.common import outside_paths_allowed

        if config.online:
            from ..online.pipeline import reconstruct_online as reconstruct
        else:
            from ..pipeline import reconstruct
        gc.freeze()  # the modules' objects live until exit: later collections skip them

        with outside_paths_allowed(config.allow_outside_paths):
            reconstruct(args.capture, args.out, config, progress)
        return 0
    except (Cancelled, KeyboardInterrupt):
        progress.error("cancelled")
        return 130
    except AirPlanesError as exc:
        progress.error(str(exc))
        return 1
    except MemoryError:
        progress.error("out of memory: try a larger --voxel-size, a smaller --max-depth or "
                       "fewer --max-keyframes")
        return 1
    except OSError as exc:  # permissions, a full disk, a vanished file: say which and why
        progress.error(os_error_text(exc))
        return 1
    except RecursionError:
        progress.error(f"{args.capture}: a capture file is nested too deeply to read")
        return 1
    except Exception as exc:  # an unexpected bug: still one error line, details on stderr
        traceback.print_exc(file=sys.stderr)
        progress.error(f"internal error: {type(exc).__name__}: {exc}")
        return 1


def _weights(config: ReconstructionConfig) -> dict[str, float]:
    if config.online:
        from ..online.pipeline import STAGE_WEIGHTS

        return STAGE_WEIGHTS
    from ..pipeline import stage_weights

    return stage_weights(config)
