"""``python -m core reconstruct CAPTURE --out DIR --online``: the incremental pipeline's wiring.

Keyframes stream in (``core.online.stream``); each goes through
:class:`core.online.reconstructor.OnlineReconstructor`; every ``config.online_every`` keyframes
the planes are updated and an intermediate result folder is written, both in a background thread
that no keyframe waits for (``core.online.partials``), atomically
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
from ..readers.color_intrinsics import with_color_intrinsics
from ..results.stale import clean_stale_partials, mark_owner
from ..results.write import write_result
from ..results.writer import OutputLock, ResultWriter
from ..runtime import resolve_device, torch_threads
from .partials import Partials, record_stability
from .reconstructor import OnlineReconstructor, Update
from .stream import StreamOptions, keyframe_stream
from .timing import summarise

STAGE_WEIGHTS = {"read": 1, "online": 20, "write": 1}
PARTIALS = "partials"
KEEP_PARTIALS = 2


def _reconstructor(config: ReconstructionConfig, provider, device: str) -> OnlineReconstructor:
    return OnlineReconstructor(config.tsdf_params(), config.online_mlp_params(device),
                               config.online_plane_params(), provider, device, config.max_depth)


def _load(capture: Capture, frame_index: int, config: ReconstructionConfig, n: int):
    frame = capture.frames[frame_index]
    if frame.depth_path is None:
        raise EmptyResultError(
            f"{capture.root}: frame {frame.name} has no depth image; online reconstruction "
            "needs depth")
    size = working_size(frame, config.max_width)
    try:
        depth = load_depth(capture, frame, size, config.min_depth_confidence)
        color = load_color_for_depth(frame, size)
    except CaptureError as exc:
        raise CaptureError(f"keyframe {n + 1} (frame {frame.name}): {exc}") from None
    return color, depth, depth_intrinsics(frame, size), frame.cam_to_world


def _online_report(timings: list[dict], stability: list, config: ReconstructionConfig) -> dict:
    changed = [s["changed_fraction"] for s in stability if s["changed_fraction"] is not None]
    return {"every": config.online_every, "keyframe_seconds": timings,
            "summary_ms": summarise(timings),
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
    recs: list[OnlineReconstructor] = []
    try:
        with OutputLock(out_dir), torch_threads(1, device):  # one thread: faster when shared
            clean_stale_partials(partials)  # a SIGKILLed run's, by their markers
            try:
                return _run(capture_path, out_dir, partials, config, progress, device, written,
                            recs)
            finally:
                for rec in recs:  # its planes thread may still be writing a partial
                    _close_quietly(rec)
    finally:
        _remove_partials(partials, written, created)


def _close_quietly(rec: OnlineReconstructor) -> None:
    """Stop the reconstructor's threads; an error there after the run's own is not raised."""
    try:
        rec.close()
    except Exception:  # noqa: BLE001 - the run's own error (or result) is the one to report
        pass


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


def _run(capture_path, out_dir: Path, partials: Path, config: ReconstructionConfig,
         progress: Progress, device: str, written: list[Path],
         recs: list[OnlineReconstructor]) -> dict:
    progress.stage("read", "waiting for frames" if config.follow else "reading the capture")
    pubs: list[Partials] = []

    def idle(seconds: float) -> None:  # a followed folder waiting for frames: announce meanwhile
        for pub in pubs:
            pub.announce()
        time.sleep(seconds)

    stream = keyframe_stream(capture_path, config.keyframe_translation, config.keyframe_rotation,
                             config.max_keyframes, config.scale,
                             StreamOptions(follow=config.follow, idle_timeout=config.idle_timeout),
                             sleep=idle)
    names: list[str] = []
    keep: list[int] = []
    rec, update, capture, pub, read = None, None, None, None, None
    shift = np.zeros(3)  # re-centring (core/capture.py), from the first keyframe's position
    total = None
    for sk in stream:
        if rec is None:
            progress.stage("online", "online reconstruction")
            rec = _reconstructor(config, config_provider(config, names, sk.capture.root), device)
            recs.append(rec)
            pub = Partials(rec, partials, written, progress, KEEP_PARTIALS)
            pubs.append(pub)
            shift = origin_offset(sk.frame.cam_to_world[:3, 3])
            if not config.follow:
                total = len(sk.capture.frames)
        if sk.capture is not read:  # a followed folder is read again as it grows
            read, capture = sk.capture, with_color_intrinsics(sk.capture, config.color_intrinsics)
        names.append(sk.frame.name)
        keep.append(sk.frame_index)
        t0 = time.perf_counter()
        color, depth, K, pose = _load(capture, sk.frame_index, config, len(names) - 1)
        pose = np.array(pose, np.float64)
        pose[:3, 3] -= shift
        rec.add_keyframe(color, depth, K, pose, read_seconds=time.perf_counter() - t0)
        n = len(names)
        frac = sk.frame_index / total if total else n / (n + 10)
        progress.update(frac, f"keyframe {n} ({sk.frame.name})")
        if n % max(1, config.online_every) == 0:  # in the planes thread, off the keyframe path
            pub.request(n, _partial_writer(rec, n, capture.recentred(shift), list(keep), config,
                                           device, dict(progress.stage_seconds)))
        pub.announce()
    if rec is None:
        raise EmptyResultError(f"{capture_path}: no keyframes arrived")
    update = pub.announce(wait=True)
    stability = pub.stability
    if len(names) % max(1, config.online_every) != 0 or update is None:
        update = _update(rec, stability, len(names))
    rec.close()
    if update is None or len(update.track_ids) == 0:
        raise EmptyResultError("no planes were found in the reconstructed mesh")
    progress.stage("write", "writing results")
    progress.end()
    summary = write_update(out_dir, update, capture.recentred(shift), keep, config, device,
                           progress.stage_seconds,
                           _online_report(rec.timings, stability, config), partial=False)
    progress.done(str(out_dir), summary)
    return summary


def _update(rec: OnlineReconstructor, stability: list, keyframes: int) -> Update | None:
    update = rec.update()
    record_stability(stability, update, keyframes)
    return update


def _partial_writer(rec: OnlineReconstructor, keyframes: int, capture: Capture, keep: list[int],
                    config: ReconstructionConfig, device: str, stage_seconds: dict):
    """The writer of the partial folder after ``keyframes`` keyframes (core.online.partials),
    with what the run knew then."""

    def write(out: Path, update: Update, stability: list[dict]) -> None:
        timings = [dict(t) for t in rec.timings[:keyframes]]
        write_update(out, update, capture, keep, config, device, stage_seconds,
                     _online_report(timings, stability, config), partial=True)

    return write
