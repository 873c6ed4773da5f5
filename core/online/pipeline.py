"""``python -m core reconstruct CAPTURE --out DIR --online``: the incremental pipeline's wiring.

Keyframes stream in (``core.online.stream``); each goes through
:class:`core.online.reconstructor.OnlineReconstructor`; every ``config.online_every`` keyframes
the planes are updated and an intermediate result folder is written, atomically
(``core.results.writer.ResultWriter``, the offline format of
``core.results.write.write_result``), to ``DIR/partials/NNNNN`` (NNNNN = keyframes so far; the
two newest are kept, so a reader never sees a folder being replaced), and a progress line with
``"partial": {"out", "keyframes", "planes"}`` says so (core/progress.py). The final result goes
to ``DIR`` as offline, and the partial folders this run wrote are removed (``partials/`` too when
the run created it and left it empty); a failed or cancelled run does the same. Nothing the run did
not write is removed: a partial name that already exists is skipped (``NNNNN.1``, ...).

Online extras in the files: each planes.json entry has ``track_id`` (stable across updates) and
its colour follows the track id; report.json has ``online`` (per-keyframe seconds, their
summary, label stability per update) and, for a partial, ``complete: false``.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from ..capture import Capture, origin_offset
from ..config import ReconstructionConfig
from ..cues import config_provider
from ..depth.sensor import depth_intrinsics, load_color_for_depth, load_depth
from ..errors import CaptureError, EmptyResultError
from ..imageio import working_size
from ..progress import Progress
from ..results.stale import clean_stale_partials, mark_owner
from ..results.write import write_result
from ..results.writer import OutputLock, ResultWriter
from ..runtime import resolve_device, torch_threads
from .reconstructor import OnlineReconstructor, Update
from .stream import StreamOptions, keyframe_stream
from .timing import summarise

STAGE_WEIGHTS = {"read": 1, "online": 20, "write": 1}
PARTIALS = "partials"
KEEP_PARTIALS = 2


def _reconstructor(config: ReconstructionConfig, provider, device: str) -> OnlineReconstructor:
    return OnlineReconstructor(config.tsdf_params(), config.online_mlp_params(device),
                               config.online_plane_params(), provider, device, config.max_depth)


def _load(sk, config: ReconstructionConfig, n: int):
    frame = sk.frame
    if frame.depth_path is None:
        raise EmptyResultError(
            f"{sk.capture.root}: frame {frame.name} has no depth image; online reconstruction "
            "needs depth")
    size = working_size(frame, config.max_width)
    try:
        depth = load_depth(sk.capture, frame, size, config.min_depth_confidence)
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


def write_update(out: Path, update: Update, capture: Capture, keep: list[int],
                 config: ReconstructionConfig, device: str, stage_seconds: dict, online: dict,
                 partial: bool) -> dict:
    """One result folder for ``update``: the offline format plus the online extras (the run
    already holds the lock on the output folder)."""
    with ResultWriter(out, lock=False) as writer:
        if partial:  # the next run removes it if a SIGKILL stopped this one (core/results/stale)
            mark_owner(writer.staging, "online-partial")
        summary = write_result(writer, capture, keep, config, update.mesh, update.planar,
                               update.embeddings, device, stage_seconds, {},
                               track_ids=update.track_ids,
                               report_extra={"complete": not partial, "partial": partial,
                                             "online": online})
        writer.commit()
    return summary


def reconstruct_online(capture_path: str | Path, out_dir: str | Path,
                       config: ReconstructionConfig, progress: Progress) -> dict:
    """Run the online pipeline (module docstring); return the final summary."""
    out_dir = Path(out_dir)
    device = resolve_device(config.device)
    partials = out_dir / PARTIALS
    created = not partials.exists()
    written: list[Path] = []
    try:
        with OutputLock(out_dir), torch_threads(1, device):  # one thread: faster when shared
            clean_stale_partials(partials)  # a SIGKILLed run's, by their markers
            return _run(capture_path, out_dir, partials, config, progress, device, written)
    finally:
        _remove_partials(partials, written, created)


def _remove_partials(partials: Path, written: list[Path], created: bool) -> None:
    """Remove the partial folders this run wrote, and ``partials`` when this run created it and
    nothing else is in it; never anything else."""
    for folder in written:
        shutil.rmtree(folder, ignore_errors=True)
    if created:
        try:
            partials.rmdir()
        except OSError:  # absent, or holds something this run did not write
            pass


def _fresh(path: Path) -> Path:
    """``path``, or ``path.1``, ``path.2``... when something not written by this run is there."""
    candidate, k = path, 0
    while candidate.exists() or candidate.is_symlink():
        k += 1
        candidate = path.with_name(f"{path.name}.{k}")
    return candidate


def _run(capture_path, out_dir: Path, partials: Path, config: ReconstructionConfig,
         progress: Progress, device: str, written: list[Path]) -> dict:
    progress.stage("read", "waiting for frames" if config.follow else "reading the capture")
    stream = keyframe_stream(capture_path, config.keyframe_translation, config.keyframe_rotation,
                             config.max_keyframes, config.scale,
                             StreamOptions(follow=config.follow, idle_timeout=config.idle_timeout))
    names: list[str] = []
    keep: list[int] = []
    rec, update, capture = None, None, None
    shift = np.zeros(3)  # re-centring (core/capture.py), from the first keyframe's position
    stability: list[dict] = []
    total = None
    for sk in stream:
        if rec is None:
            progress.stage("online", "online reconstruction")
            rec = _reconstructor(config, config_provider(config, names, sk.capture.root), device)
            shift = origin_offset(sk.frame.cam_to_world[:3, 3])
            if not config.follow:
                total = len(sk.capture.frames)
        capture = sk.capture
        names.append(sk.frame.name)
        keep.append(sk.frame_index)
        t0 = time.perf_counter()
        color, depth, K, pose = _load(sk, config, len(names) - 1)
        pose = np.array(pose, np.float64)
        pose[:3, 3] -= shift
        rec.add_keyframe(color, depth, K, pose, read_seconds=time.perf_counter() - t0)
        n = len(names)
        frac = sk.frame_index / total if total else n / (n + 10)
        progress.update(frac, f"keyframe {n} ({sk.frame.name})")
        if n % max(1, config.online_every) == 0:
            update = _update(rec, stability, n)
            if update is not None and len(update.track_ids):
                out = _fresh(partials / f"{n:05d}")
                t = time.perf_counter()
                written.append(out)
                write_update(out, update, capture.recentred(shift), keep, config,
                             device, progress.stage_seconds, _online_report(rec, stability, config),
                             partial=True)
                rec.timings[-1]["write"] = time.perf_counter() - t
                for old in written[:-KEEP_PARTIALS]:
                    shutil.rmtree(old, ignore_errors=True)
                del written[:-KEEP_PARTIALS]
                progress.partial(str(out), n, len(update.track_ids))
    if rec is None:
        raise EmptyResultError(f"{capture_path}: no keyframes arrived")
    if len(names) % max(1, config.online_every) != 0 or update is None:
        update = _update(rec, stability, len(names))
    if update is None or len(update.track_ids) == 0:
        raise EmptyResultError("no planes were found in the reconstructed mesh")
    progress.stage("write", "writing results")
    progress.end()
    summary = write_update(out_dir, update, capture.recentred(shift), keep, config, device,
                           progress.stage_seconds,
                           _online_report(rec, stability, config), partial=False)
    progress.done(str(out_dir), summary)
    return summary


def _update(rec: OnlineReconstructor, stability: list, keyframes: int) -> Update | None:
    update = rec.update()
    if update is not None:
        stability.append({"keyframes": keyframes, "planes": int(len(update.track_ids)),
                          "changed_fraction": update.changed_fraction})
    return update
