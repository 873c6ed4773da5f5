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


def test_deferred_call_wait_drops_the_error_and_leaves_no_thread():
    started = threading.Event()

    def boom():
        started.wait(5)
        raise CaptureError("bad frame")

    call = DeferredCall(boom)
    started.set()
    call.wait()  # no exception here: the caller's own error is the one that counts
    assert not call._future.running() and call._future.done()
    DeferredCall(None).wait()


def test_fit_beside_fusion_gives_the_sequential_results(tmp_path):
    """The offline pipeline's overlap (core.pipeline.overlap_fit: the TSDF, mesh and vertex
    colours in a thread while the MLP fits) gives the same mesh, vertex colours and embeddings as
    the stages one after the other."""
    from functools import partial

    from core.fusion.meshing import extract_mesh
    from core.pipeline import (
        fuse,
        fused_mesh,
        fusion_channels,
        keyframe_cues,
        mesh_smoothing,
        mlp_embed,
        mlp_embeddings,
        mlp_fit,
        overlap_fit,
        planar_keep_mask,
        vertex_colors,
    )
    from core.progress import Progress
    from core.runtime import torch_threads

    capture = _capture(tmp_path)
    keep = [0, 2, 4, 6, 8]
    config = ReconstructionConfig(depth="sensor", max_width=96, mlp_iterations=40)
    assert overlap_fit(config, "cpu") and not overlap_fit(config, "cuda")
    assert not overlap_fit(ReconstructionConfig(method="geometry"), "cpu")
    frames = load_keyframe_depth(capture, keep, config)
    kf = capture.subset(keep)
    progress = Progress(weights={}, stream=None)
    images = keyframe_images(kf, frames)
    cues, provider = keyframe_cues(kf, frames, config, progress, images)
    features = fusion_channels(frames, cues, provider, config)

    volume = fuse(frames, config, "cpu", features, progress)
    mesh = extract_mesh(volume, keep_mask=planar_keep_mask(volume, config),
                        **mesh_smoothing(config, frames))
    colors = vertex_colors(kf, frames, mesh.vertices, images)
    emb = mlp_embeddings(frames, cues, mesh.vertices, config, progress)
    assert len(mesh.vertices) > 100

    extra: dict = {}
    geometry = DeferredCall(partial(fused_mesh, frames, config, "cpu", features,
                                    partial(vertex_colors, kf, frames, images=images), extra))
    with torch_threads(1):
        trainer, timings = mlp_fit(frames, cues, config, progress)
        mesh2, colors2 = geometry.result()
    emb2 = mlp_embed(trainer, mesh2.vertices, timings, progress)
    assert np.array_equal(mesh.vertices, mesh2.vertices) and np.array_equal(mesh.faces, mesh2.faces)
    assert all(np.array_equal(a, b) for a, b in zip(colors, colors2))
    assert np.array_equal(emb, emb2)
    assert set(extra["geometry_thread"]) == {"fusion", "mesh", "vertex_colors"}
    assert {"mlp_fit", "mlp_embed", "mlp_iterations"} <= set(progress.extra["mlp"])


def test_a_fusion_failure_beside_the_fit_is_reported_as_the_fusions(repo_root, box_room_capture,
                                                                   tmp_path):
    """With the fusion in a thread beside the MLP fit, a fusion error (here: the volume over the
    memory budget) still ends the run under the fusion stage, with its message."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", str(box_room_capture),
                           "--out", str(tmp_path / "out"), "--voxel-size", "0.005",
                           "--memory-budget-gib", "0.05"],
                          cwd=repo_root, capture_output=True, text=True, timeout=600)
    last = json.loads(proc.stdout.splitlines()[-1])
    assert proc.returncode == 1 and last["type"] == "error"
    assert last["stage"] == "fusion" and "voxel" in last["message"]
