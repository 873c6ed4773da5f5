"""``python -m core reconstruct CAPTURE --out DIR --online``: the incremental pipeline's wiring.

Keyframes stream in (``core.online.stream``); each goes through
:class:`core.online.reconstructor.OnlineReconstructor`; every ``config.online_every`` keyframes
the planes are updated and an intermediate result folder is written, atomically
(``core.output.ResultWriter``, the offline format of ``core.pipeline.write_results``), to
``DIR/partials/NNNNN`` (NNNNN = keyframes so far; the two newest are kept, so a reader never
sees a folder being replaced), and a progress line with ``"partial": {"out", "keyframes",
"planes"}`` says so (core/progress.py). The final result goes to ``DIR`` as offline, with
``partials/`` removed; a failed or cancelled run removes ``partials/`` too.

Online extras in the files: each planes.json entry has ``track_id`` (stable across updates) and
its colour follows the track id; report.json has ``online`` (per-keyframe seconds, their
summary, label stability per update) and, for a partial, ``complete: false``.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from ..capture import Capture
from ..colors import plane_colors
from ..config import ReconstructionConfig
from ..errors import CaptureError, EmptyResultError
from ..images import depth_intrinsics, load_color_for_depth, load_depth, working_size
from ..output import ResultWriter
from ..pipeline import grouping_params, resolve_device, write_results
from ..progress import Progress
from ..tsdf import TSDFParams
from .meanshift import MeanShiftParams
from .planes import OnlinePlaneParams
from .reconstructor import OnlineReconstructor, Update
from .stream import StreamOptions, keyframe_stream
from .timing import summarise

STAGE_WEIGHTS = {"read": 1, "online": 20, "write": 1}
PARTIALS = "partials"
KEEP_PARTIALS = 2


def _provider(config: ReconstructionConfig, names: list[str], root: Path):
    from ..cues import make_provider

    if config.cues != "oracle":
        return make_provider(config.cues, weights=config.weights)
    from ..cues.oracle import OracleCues, read_instance_mask

    folder = Path(config.instances) if config.instances else root / "gt" / "instances"
    return OracleCues(lambda i: read_instance_mask(folder / f"{names[i]}.png"))


def _reconstructor(config: ReconstructionConfig, provider, device: str) -> OnlineReconstructor:
    from ..embedding_mlp import MLPParams

    tsdf = TSDFParams(voxel_size=config.voxel_size, trunc_voxels=config.trunc_voxels,
                      max_depth=config.max_depth, weight_cap=config.weight_cap)
    if config.memory_budget_gib is not None:
        tsdf.memory_budget_bytes = int(config.memory_budget_gib * 2**30)
    mlp = MLPParams(n_frequencies=config.mlp_frequencies, seed=config.seed,
                    max_depth=config.max_depth, device=device)
    if config.online_mlp_frames is not None:  # a cheaper schedule: fewer frames per iteration
        n = max(2, int(config.online_mlp_frames))
        mlp.all_frames_below, mlp.recent_frames = n, max(1, n // 5)
        mlp.older_frames = n - mlp.recent_frames
    grouping = grouping_params(config)
    grouping.merge_embedding_distance = config.meanshift_merge_distance
    planes = OnlinePlaneParams(meanshift=MeanShiftParams(bandwidth=config.meanshift_bandwidth),
                               grouping=grouping)
    return OnlineReconstructor(tsdf, mlp, planes, provider, device, config.max_depth)


def _load(sk, config: ReconstructionConfig, n: int):
    frame = sk.frame
    if frame.depth_path is None:
        raise EmptyResultError(
            f"{sk.capture.root}: frame {frame.name} has no depth image; online reconstruction "
            "needs depth")
    size = working_size(frame, config.max_width)
    try:
        depth = load_depth(sk.capture, frame, size)
        color = load_color_for_depth(frame, size)
    except CaptureError as exc:
        raise CaptureError(f"keyframe {n + 1} (frame {frame.name}): {exc}") from None
    return color, depth, depth_intrinsics(frame, size), frame.cam_to_world


def _online_report(rec: OnlineReconstructor, stability: list, config: ReconstructionConfig) -> dict:
    changed = [s["changed_fraction"] for s in stability if s["changed_fraction"] is not None]
    return {"every": config.online_every, "keyframe_seconds": rec.timings,
            "summary_ms": summarise(rec.timings),
            "label_stability": {
                "updates": stability,
                "median_changed_fraction": float(np.median(changed)) if changed else None,
                "mean_changed_fraction": float(np.mean(changed)) if changed else None}}


def _patch_json(path: Path, patch) -> None:
    doc = json.loads(path.read_text(encoding="utf-8"))
    patch(doc)
    path.write_text(json.dumps(doc, indent=2), encoding="utf-8")


def write_update(out: Path, update: Update, capture: Capture, keep: list[int],
                 config: ReconstructionConfig, device: str, stage_seconds: dict, online: dict,
                 partial: bool) -> dict:
    """One result folder for ``update`` (offline format plus the online extras)."""
    quiet = Progress(weights={}, stream=None, stage_seconds=dict(stage_seconds))
    with ResultWriter(out) as writer:
        summary = write_results(writer, capture, keep, config, update.mesh, update.planar,
                                update.embeddings, device, quiet)
        colors = plane_colors(int(update.track_ids.max()) + 1 if len(update.track_ids) else 0)

        def planes(doc):
            for entry in doc["planes"]:
                track = int(update.track_ids[entry["id"]])
                entry["track_id"], entry["color"] = track, colors[track].tolist()

        def report(doc):
            doc.update(complete=not partial, partial=partial, online=online)

        _patch_json(writer.path("planes.json"), planes)
        _patch_json(writer.path("report.json"), report)
        writer.commit()
    return summary


def reconstruct_online(capture_path: str | Path, out_dir: str | Path,
                       config: ReconstructionConfig, progress: Progress) -> dict:
    """Run the online pipeline (module docstring); return the final summary."""
    import torch

    out_dir = Path(out_dir)
    device = resolve_device(config.device)
    partials = out_dir / PARTIALS
    threads = torch.get_num_threads()
    if device == "cpu":
        torch.set_num_threads(1)  # small ops; on a shared 2-core machine one thread is faster
    try:
        return _run(capture_path, out_dir, partials, config, progress, device)
    finally:
        torch.set_num_threads(threads)
        shutil.rmtree(partials, ignore_errors=True)


def _run(capture_path, out_dir: Path, partials: Path, config: ReconstructionConfig,
         progress: Progress, device: str) -> dict:
    progress.stage("read", "waiting for frames" if config.follow else "reading the capture")
    stream = keyframe_stream(capture_path, config.keyframe_translation, config.keyframe_rotation_deg,
                             config.max_keyframes, config.scale,
                             StreamOptions(follow=config.follow, idle_timeout=config.idle_timeout))
    names: list[str] = []
    keep: list[int] = []
    rec, update, capture = None, None, None
    stability: list[dict] = []
    written: list[Path] = []
    total = None
    for sk in stream:
        if rec is None:
            progress.stage("online", "online reconstruction")
            rec = _reconstructor(config, _provider(config, names, Path(sk.capture.root)), device)
            if not config.follow:
                total = len(sk.capture.frames)
        capture = sk.capture
        names.append(sk.frame.name)
        keep.append(sk.frame_index)
        t0 = time.perf_counter()
        color, depth, K, pose = _load(sk, config, len(names) - 1)
        rec.add_keyframe(color, depth, K, pose, read_seconds=time.perf_counter() - t0)
        n = len(names)
        frac = sk.frame_index / total if total else n / (n + 10)
        progress.update(frac, f"keyframe {n} ({sk.frame.name})")
        if n % max(1, config.online_every) == 0:
            update = _update(rec, stability, n)
            if update is not None and len(update.track_ids):
                out = partials / f"{n:05d}"
                t = time.perf_counter()
                write_update(out, update, capture, keep, config,
                             device, progress.stage_seconds, _online_report(rec, stability, config),
                             partial=True)
                rec.timings[-1]["write"] = time.perf_counter() - t
                written.append(out)
                for old in written[:-KEEP_PARTIALS]:
                    shutil.rmtree(old, ignore_errors=True)
                written = written[-KEEP_PARTIALS:]
                progress.partial(str(out), n, len(update.track_ids))
    if rec is None:
        raise EmptyResultError(f"{capture_path}: no keyframes arrived")
    if len(names) % max(1, config.online_every) != 0 or update is None:
        update = _update(rec, stability, len(names))
    if update is None or len(update.track_ids) == 0:
        raise EmptyResultError("no planes were found in the reconstructed mesh")
    progress.stage("write", "writing results")
    progress.end()
    summary = write_update(out_dir, update, capture, keep, config, device, progress.stage_seconds,
                           _online_report(rec, stability, config), partial=False)
    progress.done(str(out_dir), summary)
    return summary


def _update(rec: OnlineReconstructor, stability: list, keyframes: int) -> Update | None:
    update = rec.update()
    if update is not None:
        stability.append({"keyframes": keyframes, "planes": int(len(update.track_ids)),
                          "changed_fraction": update.changed_fraction})
    return update
