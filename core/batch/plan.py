"""What a batch will run: the captures, their result folders, memory estimates, what to skip."""

from __future__ import annotations

import glob
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ReconstructionConfig
from ..errors import AirPlanesError

# A worker's resident memory before any capture data: Python, torch, numpy, OpenCV, scikit-image
# (the measured peak of a worker that fails on its first depth image, 0.95 GiB, rounded up).
WORKER_BASE_BYTES = 2**30
# Per keyframe pixel besides its float32 depth: colour, cue segments and embeddings, normals
# (AirPlanes methods only).
CUE_BYTES_PER_PIXEL = 48


class BatchError(AirPlanesError):
    """The batch's own command line or inputs are wrong (no captures, a bad list file)."""


@dataclass
class Job:
    """One capture of the batch."""

    capture: Path  # resolved
    name: str  # its result folder's name under the batch folder
    out: Path
    estimate: int  # bytes the worker is expected to need at its peak
    skip: bool = False  # a complete result with the same parameters is already there


def gather_captures(paths: list[str], list_file: str | None = None,
                    pattern: str | None = None) -> list[Path]:
    """The captures named on the command line, in a list file (one path a line, ``#`` comments,
    relative paths from the list's folder) and matched by a glob pattern, in that order, each
    once."""
    found = [Path(p) for p in paths]
    if list_file:
        found += _read_list(Path(list_file))
    if pattern:
        matched = sorted(glob.glob(pattern, recursive=True))
        if not matched:
            raise BatchError(f"--glob {pattern!r} matches no file or folder")
        found += [Path(p) for p in matched]
    seen, unique = set(), []
    for p in found:
        key = p.expanduser().resolve()
        if key not in seen:
            seen.add(key)
            unique.append(key)
    if not unique:
        raise BatchError("no captures given: name them, or use --list FILE or --glob PATTERN")
    return unique


def _read_list(path: Path) -> list[Path]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise BatchError(f"--list {path}: cannot read it ({exc})") from None
    out = []
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if line:
            p = Path(line).expanduser()
            out.append(p if p.is_absolute() else path.parent / p)
    return out


def unique_names(captures: list[Path]) -> list[str]:
    """A result folder name per capture: its folder's name (the parent's for a capture file such
    as ``transforms.json``), with ``-2``, ``-3``... for repeats, in order (stable across reruns of
    the same list)."""
    names, used = [], set()
    for c in captures:
        base = (c.parent.name if c.suffix else c.name) or "capture"
        name, k = base, 2
        while name in used:
            name, k = f"{base}-{k}", k + 1
        used.add(name)
        names.append(name)
    return names


def estimate_memory(capture: Path, config: ReconstructionConfig) -> int:
    """Peak bytes one worker is expected to need for ``capture``: the worker's base, the keyframe
    depth (and cue) images at the working size, and the dense TSDF volume over the cameras'
    reach (core/fusion/tsdf.py's estimate). A capture that cannot be read gets the base alone:
    its worker will fail early and say why."""
    from ..imageio import fit_width, working_size
    from ..keyframes import select_keyframes
    from ..readers import read_capture

    try:
        cap = read_capture(capture).scaled(config.scale)
        keep = select_keyframes(cap.poses(), config.keyframe_translation,
                                config.keyframe_rotation, config.max_keyframes)
    except (AirPlanesError, OSError, ValueError):
        return WORKER_BASE_BYTES
    # As core.depth.keyframes.depth_source decides (that module imports torch).
    mvs = config.depth == "mvs" or (config.depth == "auto" and not cap.has_depth)
    frame = cap.frames[0]
    w, h = fit_width(frame.color_size, config.mvs_width) if mvs else working_size(
        frame, config.max_width)
    airplanes = config.method != "geometry"
    images = len(keep) * w * h * (4 + (CUE_BYTES_PER_PIXEL if airplanes else 0))
    centres = cap.poses()[keep, :3, 3]
    extent = np.ptp(centres, axis=0) + 2 * config.max_depth
    dims = [max(1, math.ceil(e / config.fusion_voxel_size(mvs))) for e in extent]
    n_features = {"geometry": 0, "airplanes": 1}.get(config.method, 4)
    return WORKER_BASE_BYTES + images + _volume_bytes(dims, n_features)


def _volume_bytes(dims: list[int], n_features: int) -> int:
    """core.fusion.tsdf.estimate_volume_bytes, without importing torch into the batch's own
    process (seconds on a loaded machine, and memory the workers could use);
    tests/core/test_batch.py checks that the two agree."""
    return int(np.prod(dims)) * (28 + 4 * int(n_features)) + 64 * 2**20


def is_complete(out: Path, capture: Path, config: ReconstructionConfig) -> bool:
    """Whether ``out`` holds a finished result of ``capture`` made with ``config``: report.json
    present, marked complete, for the same capture and with the same parameters."""
    try:
        report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if not isinstance(report, dict) or report.get("complete") is not True:
        return False
    source = Path(str(report.get("capture", ""))).expanduser().resolve()
    if source != capture and source != capture.parent:
        return False
    return report.get("config") == json.loads(json.dumps(config.to_dict()))


def plan_jobs(captures: list[Path], out_dir: Path, config: ReconstructionConfig,
              force: bool = False) -> list[Job]:
    """One job per capture; a capture whose result is complete is marked to skip (not with
    ``force``) and gets no estimate."""
    jobs = []
    for capture, name in zip(captures, unique_names(captures)):
        out = out_dir / name
        skip = not force and is_complete(out, capture, config)
        estimate = 0 if skip else estimate_memory(capture, config)
        jobs.append(Job(capture, name, out, estimate, skip))
    return jobs
