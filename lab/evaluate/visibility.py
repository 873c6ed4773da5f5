"""Which predicted points the input cameras saw: a depth test against every GT frame.

A point is *visible* when, for at least one frame of the GT capture, it lies in front of the
camera (z > 0), projects inside the image, the GT depth there is valid (> 0), and the point is no
farther than that depth plus ``margin``. The GT depth of a frame is ``gt/depth_clean/`` when the
scene has it (noisy-depth scenes), else the capture's own depth. To be lenient at depth edges the
depth map is max-filtered over 3x3 pixels first, and ``margin`` (10 cm by default: the band a
reconstruction error just behind a seen surface lives in, close to the 12 cm TSDF truncation that
the visibility volumes of TransformerFusion / SimpleRecon keep behind surfaces) keeps a surface
reconstructed slightly too deep "visible". So observed free space and the seen surfaces count;
what lies behind the seen surfaces, outside every frustum or beyond every valid depth does not.

This replaces the reference code's voxel visibility volume with the same question asked of the
frames directly: no voxel-size parameter, exact frusta, vectorised over points, one frame at a time.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from core.capture import Capture
from core.depth.sensor import depth_intrinsics, load_depth

MARGIN_M = 0.10


DepthFrame = tuple[np.ndarray, np.ndarray, np.ndarray]  # depth (h, w) m, K 3x3, cam_to_world 4x4


def visible_in_frames(points: np.ndarray, frames: Iterable[DepthFrame],
                      margin: float = MARGIN_M) -> np.ndarray:
    """(N,) bool: seen by at least one of ``frames`` (see the module docstring)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    seen = np.zeros(len(points), bool)
    for depth, K, pose in frames:
        todo = np.flatnonzero(~seen)
        if len(todo) == 0:
            break
        h, w = depth.shape
        depth = cv2.dilate(depth.astype(np.float32), np.ones((3, 3), np.uint8))  # 3x3 max filter
        R, t = pose[:3, :3], pose[:3, 3]
        cam = (points[todo] - t) @ R  # world -> camera: R^T (p - t), row vectors
        z = cam[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = np.rint(K[0, 0] * cam[:, 0] / zs + K[0, 2])  # OpenCV: pixel centres at integers
        v = np.rint(K[1, 1] * cam[:, 1] / zs + K[1, 2])
        inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(len(todo), np.float32)
        d[inside] = depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        seen[todo] = inside & (d > 0) & (z <= d + margin)
    return seen


def gt_depth_frames(capture: Capture) -> Iterable[DepthFrame]:
    """(depth, K, pose) per frame of a GT scene folder: clean depth when the scene keeps it."""
    clean_dir = Path(capture.root) / "gt" / "depth_clean"
    for frame in capture.frames:
        clean = clean_dir / f"{frame.name}.depth.png"
        if clean.is_file():
            frame = replace(frame, depth_path=clean)
        if frame.depth_path is None:
            continue
        depth = load_depth(capture, frame)
        K = depth_intrinsics(frame, (depth.shape[1], depth.shape[0]))
        yield depth, K, frame.cam_to_world


def has_gt_depth(capture: Capture) -> bool:
    clean_dir = Path(capture.root) / "gt" / "depth_clean"
    return capture.has_depth or (clean_dir.is_dir() and any(clean_dir.glob("*.depth.png")))
