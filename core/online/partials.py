"""An online run's partial results, made and written off the keyframe path.

Every K keyframes the pipeline asks for a planes update (``OnlineReconstructor.request_update``):
the update and the writing of its partial folder run in the reconstructor's planes thread, in
order, while the next keyframes are fused, cued and trained on. After each keyframe the pipeline
calls :meth:`Partials.announce`: the partials finished since are announced (a progress line with
``partial``) in order, and all but the ``keep`` newest announced folders are removed, so a reader
never sees a folder being replaced. Each update equals the one made in line at that keyframe
(the reconstructor's copy of the TSDF, the MLP as trained up to that keyframe, updates in order),
so the final result is the same; only when it appears changes.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

from ..progress import Progress
from .reconstructor import OnlineReconstructor, Update

Writer = Callable[[Path, Update, list[dict]], None]  # (folder, update, stability so far)


def fresh(path: Path) -> Path:
    """``path``, or ``path.1``, ``path.2``... when something not written by this run is there."""
    candidate, k = path, 0
    while candidate.exists() or candidate.is_symlink():
        k += 1
        candidate = path.with_name(f"{path.name}.{k}")
    return candidate


def record_stability(stability: list[dict], update: Update | None, keyframes: int) -> None:
    """Append one update's label stability entry (nothing for no update)."""
    if update is not None:
        stability.append({"keyframes": keyframes, "planes": int(len(update.track_ids)),
                          "changed_fraction": update.changed_fraction})


class Partials:
    """The planes updates of one run in flight, their folders, and what has been announced.

    ``written`` is the run's list of folders it created (the pipeline removes them at the end);
    ``stability`` the label stability entries, in update order; ``last`` the last announced
    update (None before the first, or when the last found no surface).
    """

    def __init__(self, rec: OnlineReconstructor, folder: Path, written: list[Path],
                 progress: Progress, keep: int = 2):
        self.rec, self.folder, self.written = rec, folder, written
        self.progress, self.keep = progress, max(1, int(keep))
        self.stability: list[dict] = []
        self.last: Update | None = None
        self._pending: list[tuple[int, Future]] = []
        self._announced: list[Path] = []

    def request(self, keyframes: int, write: Writer) -> None:
        """Queue the planes update after ``keyframes`` keyframes and the writing of its folder."""

        def then(update: Update | None):  # in the planes thread, updates in order
            record_stability(self.stability, update, keyframes)
            if update is None or len(update.track_ids) == 0:
                return update, None
            out = fresh(self.folder / f"{keyframes:05d}")
            self.written.append(out)
            t = time.perf_counter()
            write(out, update, list(self.stability))
            self.rec.timings[keyframes - 1]["write"] = time.perf_counter() - t
            return update, out

        self._pending.append((keyframes, self.rec.request_update(then)))

    def announce(self, wait: bool = False) -> Update | None:
        """Announce the finished partials in order (all of them with ``wait``); re-raises an
        update's error. Returns :attr:`last`."""
        while self._pending and (wait or self._pending[0][1].done()):
            keyframes, future = self._pending.pop(0)
            self.last, out = future.result()
            if out is None:
                continue
            self._announced.append(out)
            self.progress.partial(str(out), keyframes, len(self.last.track_ids))
            for old in self._announced[:-self.keep]:
                shutil.rmtree(old, ignore_errors=True)
                self.written.remove(old)
            del self._announced[:-self.keep]
        return self.last
