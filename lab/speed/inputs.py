"""The speed benchmark's inputs: evenly spaced frames of a capture, preloaded, and the npz files
handed to the peer process (arrays only, read back with ``allow_pickle=False``)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from core.capture import Capture
from core.config import ReconstructionConfig
from core.depth.keyframes import DepthFrames, load_keyframe_depth
from core.depth.sensor import load_color_for_depth
from core.keyframes import select_keyframes
from core.readers import read_capture


@dataclass
class Frames:
    """Preloaded frames of one capture: depth at the working resolution, and colour for the cues."""

    capture: Capture
    depth: DepthFrames
    colors: list[np.ndarray] | None

    def __len__(self) -> int:
        return len(self.depth.depths)


def evenly_spaced(n_total: int, n: int | None) -> list[int]:
    """``n`` frame indices spread evenly over ``n_total`` (all of them for None or n >= total)."""
    if n is None or n >= n_total:
        return list(range(n_total))
    return np.unique(np.linspace(0, n_total - 1, max(1, n)).round().astype(int)).tolist()


def load_frames(path: str | Path, n: int | None = None, keyframes: bool = False,
                colors: bool = True, config: ReconstructionConfig | None = None) -> Frames:
    """Frames of the capture at ``path``: ``n`` evenly spaced ones (None: all), or with
    ``keyframes`` the pipeline's keyframe selection (``config``'s rule and maximum)."""
    config = config or ReconstructionConfig()
    capture = read_capture(path)
    if keyframes:
        keep = select_keyframes(capture.poses(), config.keyframe_translation,
                                config.keyframe_rotation, config.max_keyframes)
    else:
        keep = evenly_spaced(len(capture.frames), n)
    sub = capture.subset(keep)
    # The pipeline's sensor-depth path; the benchmark measures sensor depth only.
    depth = load_keyframe_depth(capture, keep, replace(config, depth="sensor"))
    rgb = None
    if colors:
        size = (depth.depths.shape[2], depth.depths.shape[1])
        rgb = [load_color_for_depth(f, size) for f in sub.frames]
    return Frames(sub, depth, rgb)


def write_depth_npz(path: Path, frames: DepthFrames) -> Path:
    np.savez(path, depths=frames.depths.astype(np.float32), Ks=frames.Ks.astype(np.float64),
             poses=frames.poses.astype(np.float64))
    return path


def write_points_npz(path: Path, points: np.ndarray, normals: np.ndarray) -> Path:
    np.savez(path, points=np.asarray(points, np.float32), normals=np.asarray(normals, np.float32))
    return path


def read_labels_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k].astype(np.int64) for k in data.files}
