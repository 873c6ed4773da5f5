"""Keyframe depth at the working resolution, from the sensor or from multi-view stereo."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..capture import Capture
from ..config import ReconstructionConfig
from ..errors import CaptureError, MemoryBudgetError
from ..imageio import working_size
from .sensor import depth_intrinsics, load_depth


@dataclass
class DepthFrames:
    """Keyframe depth at the working resolution, with matching intrinsics and poses."""

    depths: np.ndarray  # (N, H, W) float32 metres, 0 invalid
    Ks: np.ndarray  # (N, 3, 3)
    poses: np.ndarray  # (N, 4, 4) camera-to-world
    names: list[str]
    color_camera: bool = False  # depth in the colour camera's pixels (MVS), not the depth sensor's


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
    for i, frame in enumerate(keyframes.frames):  # one image file per step
        depths[i] = load_depth(keyframes, frame, size, config.min_depth_confidence)
        Ks[i] = depth_intrinsics(frame, size)
        if progress is not None and i % 8 == 0:
            progress.update(i / n, f"depth {i + 1}/{n}")
    return DepthFrames(depths, Ks, keyframes.poses(), [f.name for f in keyframes.frames])


def mvs_keyframe_depth(capture: Capture, keep: list[int], config: ReconstructionConfig,
                       progress=None, device: str = "cpu") -> DepthFrames:
    from .mvs.capture_depth import capture_mvs

    result, Ks, _ = capture_mvs(capture, keep, config.mvs_width, device,
                                config.memory_budget_bytes(),
                                None if progress is None else progress.update)
    if progress is not None:
        progress.extra["mvs"] = result.seconds
    return DepthFrames(result.depths, Ks, capture.poses()[keep],
                       [capture.frames[i].name for i in keep], color_camera=True)
