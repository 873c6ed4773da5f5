"""ScanNet's exported sensor stream (what ``SensReader`` writes from a ``.sens`` file).

::

    color/N.jpg                      colour, e.g. 1296x968
    depth/N.png                      16-bit millimetres, 0 invalid, e.g. 640x480 (optional)
    pose/N.txt                       4x4 camera-to-world, metres, OpenCV camera axes
    intrinsic/intrinsic_color.txt    4x4, K in the top-left 3x3, for the colour images
    intrinsic/intrinsic_depth.txt    4x4, the same for the depth images

Poses are already in this project's convention, so nothing is converted. ScanNet writes ``-inf``
(or NaN) poses where tracking was lost: those frames are skipped and listed in
``metadata["skipped_frames"]`` with a line in ``metadata["warnings"]``; a capture whose poses are
all bad is an error. When the scene's ``<scene>.txt`` holds an ``axisAlignment`` matrix (it takes
the scan to ScanNet's z-up, axis-aligned frame), it is recorded as ``metadata["axis_alignment"]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .common import check_size, image_size, listing, read_matrix

LOOKS_FOR = "color/, pose/ and intrinsic/ folders (ScanNet export: color/N.jpg, pose/N.txt)"
_COLOR_SUFFIXES = (".jpg", ".jpeg", ".png")


def looks_like(path: Path) -> bool:
    return path.is_dir() and all((path / d).is_dir() for d in ("color", "pose", "intrinsic"))


def _intrinsics(path: Path) -> np.ndarray:
    m = read_matrix(path, (4, 4))
    return m[:3, :3].copy()


def _axis_alignment(root: Path) -> list | None:
    for txt in sorted(root.glob("*.txt")):
        try:
            for line in txt.read_text(encoding="utf-8", errors="replace").splitlines():
                if line.strip().startswith("axisAlignment"):
                    values = [float(v) for v in line.split("=", 1)[1].split()]
                    if len(values) == 16:
                        return np.reshape(values, (4, 4)).tolist()
        except (OSError, ValueError):
            continue
    return None


def read(path: Path) -> Capture:
    colors = sorted(
        ((int(p.stem), p) for p in (path / "color").iterdir()
         if p.suffix.lower() in _COLOR_SUFFIXES and p.stem.isdigit()),
        key=lambda item: item[0])
    if not colors:
        raise CaptureError(f"{path / 'color'}: no N.jpg colour images")
    K = _intrinsics(path / "intrinsic" / "intrinsic_color.txt")
    color_size = image_size(colors[0][1])
    validate_intrinsics(K, color_size, str(path / "intrinsic" / "intrinsic_color.txt"))

    has_depth = (path / "depth").is_dir() and any((path / "depth").glob("*.png"))
    depth_K = depth_size = None
    if has_depth:
        depth_K = _intrinsics(path / "intrinsic" / "intrinsic_depth.txt")
        first = path / "depth" / f"{colors[0][0]}.png"
        depth_size = image_size(first)
        validate_intrinsics(depth_K, depth_size, str(path / "intrinsic" / "intrinsic_depth.txt"))

    frames, skipped = [], []
    for index, color_path in colors:
        name = str(index)
        pose_path = path / "pose" / f"{index}.txt"
        if not pose_path.is_file():
            raise CaptureError(f"frame {name}: missing pose file {pose_path}")
        pose = read_matrix(pose_path, (4, 4))
        if not np.all(np.isfinite(pose)):  # lost tracking: ScanNet writes -inf
            skipped.append(name)
            continue
        pose = validate_pose(pose, str(pose_path))
        depth_path = None
        if has_depth:
            depth_path = path / "depth" / f"{index}.png"
            if not depth_path.is_file():
                raise CaptureError(f"frame {name}: missing depth image {depth_path}")
        frames.append(Frame(name=name, color_path=color_path, K=K, cam_to_world=pose,
                            color_size=color_size, depth_path=depth_path, depth_K=depth_K,
                            depth_size=depth_size))
    if not frames:
        raise CaptureError(
            f"{path / 'pose'}: every one of the {len(colors)} poses is invalid (-inf or NaN: "
            "tracking was lost for the whole scan)")
    for frame in frames:  # image headers only: mixed resolutions fail here, naming the file
        check_size(frame.color_path, color_size)
        if has_depth:
            check_size(frame.depth_path, depth_size, "depth image")
    metadata: dict = {"metric": True, "warnings": [], "skipped_frames": skipped}
    if skipped:
        metadata["warnings"].append(
            f"skipped {len(skipped)} of {len(colors)} frames whose pose is invalid (-inf/NaN, lost "
            f"tracking): {listing(skipped)}")
    alignment = _axis_alignment(path)
    if alignment is not None:
        metadata["axis_alignment"] = alignment
    return Capture(root=path, format="scannet", frames=frames, depth_scale=0.001,
                   depth_invalid=(0,), metadata=metadata)
