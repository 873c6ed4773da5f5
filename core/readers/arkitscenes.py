"""ARKitScenes raw sequences (Apple's ARKitScenes data set, its low-resolution streams).

::

    <video_id>/<video_id>_frames/                (the folder given, or the one above it)
        lowres_wide/<video_id>_<t>.png           colour, 256 x 192, t in seconds with 3 decimals
        lowres_depth/<video_id>_<t>.png          16-bit millimetres, 0 = none, same pixels
        confidence/<video_id>_<t>.png            ARKit depth confidence 0 low, 1 medium, 2 high
        lowres_wide_intrinsics/<video_id>_<t>.pincam   "w h fx fy cx cy" (one line)
        lowres_wide.traj                         "t ax ay az tx ty tz" per line: angle-axis
                                                 rotation (radians) and translation of the
                                                 world-to-camera transform, metres

As the data set's own loader does, a frame takes the trajectory line with its timestamp, or failing
that the nearest one within 5 ms; frames without one are skipped and listed. The pose is the
inverse of the trajectory's world-to-camera transform; the camera axes are OpenCV's. A frame
without its ``.pincam`` or a malformed one is an error naming the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .common import check_size, listing, pinhole
from .timed import associate, read_timed_lines

LOOKS_FOR = "<video_id>_frames/ with lowres_wide/ and lowres_wide.traj (ARKitScenes)"
MAX_POSE_DIFFERENCE = 0.005  # s, the data set's own tolerance
_NAME = re.compile(r"^(.+)_(\d+\.\d+)\.png$", re.IGNORECASE)


def _frames_dir(path: Path) -> Path | None:
    if not path.is_dir():
        return None
    for d in (path, path / f"{path.name}_frames"):
        if (d / "lowres_wide").is_dir() and (d / "lowres_wide.traj").is_file():
            return d
    return None


def looks_like(path: Path) -> bool:
    return _frames_dir(path) is not None


def _trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = read_timed_lines(path, 7, "timestamp ax ay az tx ty tz")
    stamps = np.array([r[0] for r in rows])
    poses = np.empty((len(rows), 4, 4))
    for k, (_, fields, number) in enumerate(rows):
        try:
            v = np.array([float(x) for x in fields])
        except ValueError:
            raise CaptureError(f"{path}, line {number}: expected numbers") from None
        if not np.isfinite(v).all():
            raise CaptureError(f"{path}, line {number}: non-finite pose")
        w2c = np.eye(4)
        w2c[:3, :3] = Rotation.from_rotvec(v[:3]).as_matrix()
        w2c[:3, 3] = v[3:]
        poses[k] = np.linalg.inv(w2c)
    return stamps, poses


def _pincam(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    if not path.is_file():
        raise CaptureError(f"missing file: {path} (the frame's intrinsics)")
    try:
        v = [float(x) for x in path.read_text(encoding="utf-8").split()]
    except (OSError, ValueError, UnicodeDecodeError):
        raise CaptureError(f"{path}: expected 'w h fx fy cx cy'") from None
    if len(v) != 6:
        raise CaptureError(f"{path}: expected 6 numbers 'w h fx fy cx cy', got {len(v)}")
    size = (int(v[0]), int(v[1]))
    return validate_intrinsics(pinhole(*v[2:]), size, str(path)), size


def read(path: Path) -> Capture:
    root = _frames_dir(path)
    if root is None:
        raise CaptureError(f"{path}: no ARKitScenes lowres_wide/ with lowres_wide.traj")
    colors = []
    for p in (root / "lowres_wide").iterdir():
        m = _NAME.match(p.name)
        if m:
            colors.append((float(m.group(2)), p))
    if not colors:
        raise CaptureError(f"{root / 'lowres_wide'}: no <video_id>_<timestamp>.png images")
    colors.sort(key=lambda c: c[0])
    traj_path = root / "lowres_wide.traj"
    stamps, poses = _trajectory(traj_path)
    pairs = dict(associate(np.array([c[0] for c in colors]), stamps, MAX_POSE_DIFFERENCE))
    if not pairs:
        raise CaptureError(f"{traj_path}: no pose within {MAX_POSE_DIFFERENCE} s of any image in "
                           f"{root / 'lowres_wide'}")
    depth_dir, conf_dir = root / "lowres_depth", root / "confidence"
    has_depth = depth_dir.is_dir()
    frames, skipped = [], []
    for i, (t, color) in enumerate(colors):
        if i not in pairs:
            skipped.append(color.stem)
            continue
        K, size = _pincam(root / "lowres_wide_intrinsics" / f"{color.stem}.pincam")
        if not frames:
            check_size(color, size)
        pose = validate_pose(poses[pairs[i]], f"{traj_path} (at {stamps[pairs[i]]:.3f})")
        depth = conf = None
        if has_depth:
            depth = depth_dir / color.name
            if not depth.is_file():
                raise CaptureError(f"frame {color.stem}: missing depth image {depth}")
            conf = conf_dir / color.name if (conf_dir / color.name).is_file() else None
        frames.append(Frame(name=color.stem, color_path=color, K=K, cam_to_world=pose,
                            color_size=size, depth_path=depth,
                            depth_K=K if depth is not None else None,
                            depth_size=size if depth is not None else None,
                            confidence_path=conf))
    warnings = []
    if skipped:
        warnings.append(f"skipped {len(skipped)} images without a pose within "
                        f"{MAX_POSE_DIFFERENCE} s in lowres_wide.traj: {listing(skipped)}")
    return Capture(root=root, format="arkitscenes", frames=frames, depth_scale=0.001,
                   depth_invalid=(0,),
                   metadata={"metric": True, "warnings": warnings, "skipped_frames": skipped})
