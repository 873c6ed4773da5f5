"""core.runtime's thread helpers, and the keyframe images they read: same results as one thread."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from core.capture import Capture
from core.config import ReconstructionConfig
from core.depth.keyframes import load_keyframe_depth
from core.depth.sensor import load_color_for_depth, load_depth
from core.errors import CaptureError
from core.pipeline import keyframe_images
from core.readers import read_capture
from core.runtime import DeferredCall, map_threads
from tests.box_room import write_box_room_capture


def test_map_threads_keeps_the_order_and_raises_the_first_failure():
    main = threading.get_ident()
    seen = []

    def square(x: int) -> int:
        seen.append(threading.get_ident())
        return x * x

    assert list(map_threads(square, range(20), threads=2)) == [x * x for x in range(20)]
    assert main not in seen  # the pool's threads did the work
    seen.clear()
    assert list(map_threads(square, [3], threads=2)) == [9] and seen == [main]

    def fail(x: int) -> int:
        if x in (2, 4):
            raise ValueError(str(x))
        return x

    got = []
    with pytest.raises(ValueError, match="^2$"):
        for y in map_threads(fail, range(6), threads=2):
            got.append(y)
    assert got == [0, 1]


def test_deferred_call_gives_the_result_or_the_error_of_its_thread():
    main = threading.get_ident()
    ran = []
    call = DeferredCall(lambda: ran.append(threading.get_ident()) or 42)
    assert call.result() == 42 and ran != [main]
    lazy = DeferredCall(lambda: ran.append(threading.get_ident()) or 7, background=False)
    assert len(ran) == 1  # not run before result()
    assert lazy.result() == 7 and ran[-1] == main
    assert DeferredCall(None).result() is None

    def boom():
        raise CaptureError("bad frame")

    with pytest.raises(CaptureError, match="bad frame"):
        DeferredCall(boom).result()


def _capture(tmp_path) -> Capture:
    return read_capture(write_box_room_capture(tmp_path / "room", n_frames=9))


def test_keyframe_depth_and_images_in_threads_equal_one_by_one(tmp_path):
    capture = _capture(tmp_path)
    keep = [0, 2, 3, 5, 8]
    config = ReconstructionConfig(depth="sensor", max_width=96)
    frames = load_keyframe_depth(capture, keep, config)
    kf = capture.subset(keep)
    size = (frames.depths.shape[2], frames.depths.shape[1])
    assert size[0] == 96
    for i, frame in enumerate(kf.frames):
        assert np.array_equal(frames.depths[i], load_depth(kf, frame, size))
    images = keyframe_images(kf, frames)
    assert len(images) == len(keep)
    for img, frame in zip(images, kf.frames):
        assert np.array_equal(img, load_color_for_depth(frame, size))


def test_the_first_unreadable_depth_image_is_the_one_named(tmp_path):
    capture = _capture(tmp_path)
    for i in (3, 6):  # two broken files: the error names the earlier keyframe's, as in order
        (capture.root / f"frame-{i:06d}.depth.png").write_bytes(b"not a png")
    with pytest.raises(CaptureError, match="frame-000003.depth.png"):
        load_keyframe_depth(capture, list(range(9)), ReconstructionConfig(depth="sensor"))
