"""Keyframe depth at the working resolution, from the sensor or from multi-view stereo."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture import Capture
from ..config import ReconstructionConfig
from ..errors import CaptureError, MemoryBudgetError
from ..imageio import working_size
from ..runtime import map_threads
from .completion.params import NONE, STEREO
from .sensor import depth_intrinsics, load_depth


@dataclass
class DepthFrames:
    """Keyframe depth at the working resolution, with matching intrinsics and poses."""

    depths: np.ndarray  # (N, H, W) float32 metres, 0 invalid
    Ks: np.ndarray  # (N, 3, 3)
    poses: np.ndarray  # (N, 4, 4) camera-to-world
    names: list[str]
    color_camera: bool = False  # depth in the colour camera's pixels (MVS), not the depth sensor's
    # (N, H, W) uint8 per-pixel source for stereo depth (core.depth.completion: NONE, STEREO,
    # COMPLETED); None for sensor depth.
    source: np.ndarray | None = None

    def source_counts(self) -> dict | None:
        """{"none", "stereo", "completed"} pixel counts (report.json), None for sensor depth."""
        if self.source is None:
            return None
        from .completion import source_counts

        return source_counts(self.source)


def depth_source(capture: Capture, requested: str) -> str:
    """"sensor" or "mvs" for ``requested`` (auto: sensor when every frame has depth)."""
    if requested == "auto":
        return "sensor" if capture.has_depth else "mvs"
    if requested == "sensor" and not capture.has_depth:
        missing = next(f.name for f in capture.frames if f.depth_path is None)
        raise CaptureError(
            f"{capture.root}: --depth sensor, but frame {missing} has no depth image; use "
            "--depth mvs (or auto) to compute depth from the colour images")
    return requested


def load_keyframe_depth(capture: Capture, keep: list[int], config: ReconstructionConfig,
                        progress=None, device: str = "cpu") -> DepthFrames:
    """Depth of the keyframes ``keep`` of ``capture`` at the working resolution: the sensor's,
    or multi-view stereo's (from all frames' colour) per ``config.depth``."""
    if depth_source(capture, config.depth) == "mvs":
        return mvs_keyframe_depth(capture, keep, config, progress, device)
    keyframes = capture.subset(keep)
    size = working_size(keyframes.frames[0], config.max_width)
    n = len(keyframes.frames)
    need = n * size[0] * size[1] * 4
    if need > config.memory_budget_bytes() / 2:
        raise MemoryBudgetError(
            f"{n} keyframes of {size[0]}x{size[1]} depth need {need / 2**30:.1f} GiB; "
            "lower --max-keyframes or --max-width")
    depths = np.empty((n, size[1], size[0]), np.float32)
    Ks = np.empty((n, 3, 3))
    loaded = map_threads(lambda f: load_depth(keyframes, f, size, config.min_depth_confidence),
                         keyframes.frames)
    for i, (frame, depth) in enumerate(zip(keyframes.frames, loaded)):  # in keyframe order
        depths[i] = depth
        Ks[i] = depth_intrinsics(frame, size)
        if progress is not None and i % 8 == 0:
            progress.update(i / n, f"depth {i + 1}/{n}")
    return DepthFrames(depths, Ks, keyframes.poses(), [f.name for f in keyframes.frames])


def mvs_keyframe_depth(capture: Capture, keep: list[int], config: ReconstructionConfig,
                       progress=None, device: str = "cpu") -> DepthFrames:
    from .mvs.capture_depth import capture_mvs

    complete = config.depth_completion != "off"
    share = 0.8 if complete else 1.0  # of the depth stage's progress bar: stereo, completion
    result, Ks, size = capture_mvs(capture, keep, config.mvs_width, device,
                                   config.memory_budget_bytes(),
                                   None if progress is None else
                                   lambda f, m: progress.update(share * f, m))
    poses = capture.poses()[keep]
    depths, source = result.depths, np.where(result.mask, STEREO, NONE).astype(np.uint8)
    seconds = dict(result.seconds)
    if complete:
        done = complete_keyframes(capture, keep, result.depths, Ks, poses, size, device,
                                  config.memory_budget_bytes(), progress)
        depths, source = done.depths, done.source
        seconds["completion"] = done.seconds
        for key in ("per_keyframe", "cpu_per_keyframe"):
            seconds[f"with_completion_{key}"] = result.seconds[key] + done.seconds[key]
    if progress is not None:
        progress.extra["mvs"] = seconds
    return DepthFrames(depths, Ks, poses, [capture.frames[i].name for i in keep],
                       color_camera=True, source=source)


def complete_keyframes(capture: Capture, keep: list[int], depths: np.ndarray, Ks: np.ndarray,
                       poses: np.ndarray, size: tuple[int, int], device: str,
                       budget: int | None = None, progress=None):
    """Planar completion (core/depth/completion) of the keyframes' confident stereo depth, each
    checked against the neighbouring keyframes the stereo's consistency test uses."""
    from dataclasses import replace

    from ..imageio import load_color
    from .completion import complete_depths
    from .mvs.neighbours import select_sources
    from .mvs.params import MVSParams

    mvs = MVSParams()
    near = select_sources(np.arange(len(keep)), Ks, poses, size,
                          replace(mvs, n_sources=mvs.consistency_views, min_baseline=0.0))
    update = None if progress is None else lambda f, m: progress.update(0.8 + 0.2 * f, m)
    return complete_depths(depths, lambda i: load_color(capture.frames[keep[i]], size), Ks, poses,
                           near, (mvs.min_depth, mvs.max_depth), device=device, progress=update,
                           memory_budget_bytes=budget)
