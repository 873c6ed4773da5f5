"""The 7-Scenes / 3DMatch frame layout.

``frame-NNNNNN.color.(jpg|png)``, ``frame-NNNNNN.depth.png`` (16-bit millimetres, 0 and 65535
invalid), ``frame-NNNNNN.pose.txt`` (4x4 camera-to-world, OpenCV axes) and one
``camera-intrinsics.txt`` (3x3 K) in one folder. Colour and depth share the intrinsics; a depth
image of another size gets K scaled to it.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..depth.sensor import check_aspect
from ..errors import CaptureError
from .common import image_size, listing, read_matrix

LOOKS_FOR = "frame-NNNNNN.color.jpg|png + frame-NNNNNN.pose.txt files and camera-intrinsics.txt"
_COLOR = re.compile(r"^(frame-\d+)\.color\.(jpg|jpeg|png)$", re.IGNORECASE)


def looks_like(path: Path) -> bool:
    return path.is_dir() and (path / "camera-intrinsics.txt").is_file() and any(
        _COLOR.match(p.name) for p in path.iterdir())


def read(path: Path) -> Capture:
    K = read_matrix(path / "camera-intrinsics.txt", (3, 3))
    colors = sorted((m.group(1), p) for p in path.iterdir() if (m := _COLOR.match(p.name)))
    if not colors:
        raise CaptureError(f"{path}: no frame-NNNNNN.color.* images")
    # Sizes from the first frame; every frame is checked again when it is loaded.
    color_size = image_size(colors[0][1])
    validate_intrinsics(K, color_size, str(path / "camera-intrinsics.txt"))
    first_depth = path / f"{colors[0][0]}.depth.png"
    depth_size = image_size(first_depth) if first_depth.is_file() else None
    if depth_size is not None:  # depth shares K, scaled: stretched to another aspect it is wrong
        check_aspect(first_depth, depth_size, color_size, "depth image")
    frames = []
    for name, color_path in colors:
        pose_path = path / f"{name}.pose.txt"
        if not pose_path.is_file():
            raise CaptureError(f"frame {name}: missing pose file {pose_path}")
        pose = validate_pose(read_matrix(pose_path, (4, 4)), str(pose_path))
        depth_path = path / f"{name}.depth.png"
        has_depth = depth_size is not None
        if has_depth and not depth_path.is_file():
            raise CaptureError(f"frame {name}: missing depth image {depth_path}")
        frames.append(Frame(
            name=name, color_path=color_path, K=K, cam_to_world=pose, color_size=color_size,
            depth_path=depth_path if has_depth else None,
            depth_K=scale_intrinsics(K, color_size, depth_size) if has_depth else None,
            depth_size=depth_size,
        ))
    return Capture(root=path, format="7scenes", frames=frames, depth_scale=0.001,
                   metadata=_without_colour(path, {name for name, _ in colors}))


def _without_colour(path: Path, names: set[str]) -> dict:
    """Frames that have a pose but no colour image are left out: say so (report.json too)."""
    lost = sorted(p.name[:-len(".pose.txt")] for p in path.glob("frame-*.pose.txt")
                  if p.name[:-len(".pose.txt")] not in names)
    if not lost:
        return {}
    return {"skipped_frames": lost, "warnings": [
        f"skipped {len(lost)} frames that have a pose but no colour image "
        f"(frame-NNNNNN.color.png|jpg): {listing(lost)}"]}
