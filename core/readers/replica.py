"""Replica scenes in the NICE-SLAM layout (also used by iMAP, Co-SLAM, SplaTAM, vMAP...).

::

    <scene>/traj.txt                  one line per frame: 16 numbers, the row-major 4x4
                                      camera-to-world matrix (OpenCV camera axes, metres)
    <scene>/results/frameNNNNNN.jpg   colour, line i of traj.txt <-> frame i
    <scene>/results/depthNNNNNN.png   16-bit depth, 6553.5 units per metre, 0 = none
    cam_params.json (optional)        {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}},
                                      in the scene folder or the one above it

Without ``cam_params.json`` the intrinsics are NICE-SLAM's ``configs/Replica/replica.yaml``
(1200 x 680, fx = fy = 600, cx 599.5, cy 339.5, png_depth_scale 6553.5), with a warning. NICE-SLAM
flips the y and z camera axes after reading (to OpenGL, for its renderer): the file itself holds
OpenCV axes, taken as they are. A frame number without a line in traj.txt is an error naming both.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .common import check_size, number, pinhole, read_json

LOOKS_FOR = "traj.txt + results/frameNNNNNN.jpg (Replica, NICE-SLAM layout)"
DEFAULT_CAMERA = {"w": 1200, "h": 680, "fx": 600.0, "fy": 600.0, "cx": 599.5, "cy": 339.5,
                  "scale": 6553.5}
_COLOR = re.compile(r"^frame(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)


def looks_like(path: Path) -> bool:
    return path.is_dir() and (path / "traj.txt").is_file() and (path / "results").is_dir()


def _camera(root: Path) -> tuple[dict, str | None]:
    for folder in (root, root.parent):
        p = folder / "cam_params.json"
        if p.is_file():
            data = read_json(p)
            cam = data.get("camera", data)
            if not isinstance(cam, dict):
                raise CaptureError(f"{p}: 'camera' must be an object")
            return {k: number(cam, k, str(p)) for k in DEFAULT_CAMERA}, None
    return dict(DEFAULT_CAMERA), ("no cam_params.json: NICE-SLAM's Replica intrinsics (1200x680, "
                                  "f 600, depth 6553.5 per metre) are assumed")


def _trajectory(path: Path) -> np.ndarray:
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise CaptureError(f"{path}: cannot read 16 numbers per line ({exc})") from None
    if values.shape[1] != 16:
        raise CaptureError(f"{path}: expected 16 numbers (a 4x4 matrix) per line, got "
                           f"{values.shape[1]}")
    return values.reshape(-1, 4, 4)


def read(path: Path) -> Capture:
    root = path
    results = root / "results"
    colors = sorted((int(m.group(1)), p) for p in results.iterdir() if (m := _COLOR.match(p.name)))
    if not colors:
        raise CaptureError(f"{results}: no frameNNNNNN.jpg colour images")
    traj_path = root / "traj.txt"
    traj = _trajectory(traj_path)
    cam, note = _camera(root)
    size = (int(cam["w"]), int(cam["h"]))
    K = validate_intrinsics(pinhole(cam["fx"], cam["fy"], cam["cx"], cam["cy"]), size,
                            f"{root} (camera)")
    if cam["scale"] <= 0:
        raise CaptureError(f"{root}: depth scale must be positive, got {cam['scale']}")
    depths = {i: results / f"depth{p.stem[5:]}.png" for i, p in colors}
    has_depth = [d.is_file() for d in depths.values()]
    if any(has_depth) and not all(has_depth):
        missing = next(d for d, h in zip(depths.values(), has_depth) if not h)
        raise CaptureError(f"{results}: missing depth image {missing.name} (some frames have one)")
    check_size(colors[0][1], size)
    frames = []
    for i, color in colors:
        if i >= len(traj):
            raise CaptureError(f"{traj_path}: {len(traj)} poses, but {color.name} needs line "
                               f"{i + 1}")
        pose = validate_pose(traj[i], f"{traj_path}, line {i + 1}")
        depth = depths[i] if all(has_depth) else None
        frames.append(Frame(name=color.stem, color_path=color, K=K, cam_to_world=pose,
                            color_size=size, depth_path=depth,
                            depth_K=K if depth is not None else None,
                            depth_size=size if depth is not None else None))
    return Capture(root=root, format="replica", frames=frames, depth_scale=1.0 / cam["scale"],
                   depth_invalid=(0,),
                   metadata={"metric": True, "warnings": [note] if note else []})
