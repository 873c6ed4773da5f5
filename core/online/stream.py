"""Keyframes in capture order, from a finished capture or from a folder that grows.

- A finished capture: the offline keyframes (``core.keyframes.select_keyframes`` over all poses,
  ``--max-keyframes`` thinning included), so online and offline runs see the same keyframes.
- ``follow=True``: the folder is re-read (any format ``core.readers`` knows) whenever its file
  count changes; the newest frame is held back until a newer one appears or the folder has been
  quiet for ``settle_s`` (a writer may still be writing it); each new frame is a keyframe when the
  camera moved enough since the last one (the same rule, applied to the pair). The stream ends
  after ``idle_timeout`` seconds without a new frame, or at ``max_keyframes``. A capture error
  that outlasts the idle timeout (a frame whose pose never appears) is raised, naming the file.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame
from ..errors import CaptureError
from ..keyframes import select_keyframes
from ..readers import read_capture


@dataclass
class StreamOptions:
    follow: bool = False
    idle_timeout: float = 10.0  # seconds without a new frame that end a followed stream
    poll_s: float = 0.2
    settle_s: float = 0.5  # how long the newest frame must stay unchanged before it is read


@dataclass(frozen=True)
class StreamedKeyframe:
    capture: Capture  # the capture as read when this keyframe arrived (depth scale, root)
    frame: Frame
    frame_index: int  # position among all frames of the capture


def _is_keyframe(last: np.ndarray, pose: np.ndarray, translation: float,
                 rotation_deg: float) -> bool:
    return len(select_keyframes(np.stack([last, pose]), translation, rotation_deg)) == 2


def _file_count(path: Path) -> int:
    try:
        return sum(1 for _ in os.scandir(path))
    except OSError:
        return -1


def keyframe_stream(path: str | Path, translation: float, rotation_deg: float,
                    max_keyframes: int = 0, scale: float = 1.0,
                    options: StreamOptions | None = None,
                    clock: Callable[[], float] = time.monotonic,
                    sleep: Callable[[float], None] = time.sleep) -> Iterator[StreamedKeyframe]:
    """Yield keyframes as they become available (see the module docstring)."""
    opts = options or StreamOptions()
    path = Path(path).expanduser()
    if not opts.follow:
        capture = read_capture(path).scaled(scale)
        keep = select_keyframes(capture.poses(), translation, rotation_deg, max_keyframes)
        for i in keep:
            yield StreamedKeyframe(capture, capture.frames[i], i)
        return
    yield from _follow(path, translation, rotation_deg, max_keyframes, scale, opts, clock, sleep)


def _follow(path: Path, translation: float, rotation_deg: float, max_keyframes: int,
            scale: float, opts: StreamOptions, clock, sleep) -> Iterator[StreamedKeyframe]:
    consumed, emitted = 0, 0
    last_pose = None
    seen_count, changed_at, last_new = None, clock(), clock()
    capture, error = None, None
    while True:
        count = _file_count(path)
        now = clock()
        if count != seen_count:
            seen_count, changed_at = count, now
            try:
                capture, error = read_capture(path).scaled(scale), None
            except CaptureError as exc:  # not yet a capture, or a frame half written
                error = exc
        quiet = now - changed_at >= opts.settle_s
        ready = 0 if capture is None else len(capture.frames) - (0 if quiet else 1)
        if ready > consumed:
            for i in range(consumed, ready):  # frames, not pixels: each one is a keyframe test
                frame = capture.frames[i]
                if last_pose is None or _is_keyframe(last_pose, frame.cam_to_world, translation,
                                                     rotation_deg):
                    last_pose = frame.cam_to_world
                    emitted += 1
                    yield StreamedKeyframe(capture, frame, i)
                    if max_keyframes and emitted >= max_keyframes:
                        return
            consumed, last_new = ready, clock()
        elif now - last_new >= opts.idle_timeout:
            if error is not None:
                raise error
            if capture is None:
                raise CaptureError(f"{path}: no capture appeared within {opts.idle_timeout:g} s")
            return
        sleep(opts.poll_s)
