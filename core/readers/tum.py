"""TUM RGB-D benchmark sequences (``rgbd_dataset_freiburgN_*``), as the benchmark's "File
Formats" page describes them.

::

    rgb.txt          "timestamp filename" per line (rgb/<timestamp>.png), '#' comments
    depth.txt        the same for depth/<timestamp>.png: 16-bit, 5000 units per metre, 0 = none
    groundtruth.txt  "timestamp tx ty tz qx qy qz qw": the colour camera's optical centre in the
                     motion-capture world (camera-to-world, metres, quaternion scalar last)

Association: colour and depth are paired by nearest timestamp, at most 0.02 s apart, each used
once (the benchmark's ``associate.py``); the pose of a colour image is interpolated between the
two trajectory samples around its timestamp (at most 0.1 s apart). Frames without depth or
without a pose are skipped and listed in ``metadata["skipped_frames"]``. The depth images are
registered to the colour camera, so both share K.

Intrinsics are not in the files; they are the benchmark's published calibration of the sensor the
folder name says (``freiburg1``, ``freiburg2``, ``freiburg3``), with its distortion (d0..d4 =
OpenCV's k1 k2 p1 p2 k3) undistorted into the cache; for another name, ROS's default Kinect
calibration (525, 525, 319.5, 239.5), with a warning. The optical axes are OpenCV's already.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache
from .capture_paths import resolve_capture_path
from .common import check_size, listing, pinhole, quat_wxyz_to_matrix
from .timed import associate, interpolate_poses, read_timed_lines
from .undistort import Distortion, Undistorter

LOOKS_FOR = "rgb.txt + groundtruth.txt (TUM RGB-D sequence)"
DEPTH_SCALE = 1.0 / 5000.0
MAX_DEPTH_DIFFERENCE = 0.02  # s, associate.py's default
MAX_POSE_GAP = 0.1  # s, between the trajectory samples a colour image's pose comes from
# Published calibration of the benchmark's sensors: (fx, fy, cx, cy), (d0, d1, d2, d3, d4).
CALIBRATION = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), (0.0, 0.0, 0.0, 0.0, 0.0)),
}
ROS_DEFAULT = ((525.0, 525.0, 319.5, 239.5), (0.0, 0.0, 0.0, 0.0, 0.0))
CALIBRATED_SIZE = (640, 480)


def looks_like(path: Path) -> bool:
    return path.is_dir() and (path / "rgb.txt").is_file() and (path / "groundtruth.txt").is_file()


def _calibration(root: Path) -> tuple[tuple, tuple, str | None]:
    name = root.resolve().name.lower()
    found = re.search(r"freiburg[123]", name)
    if found:
        intr, dist = CALIBRATION[found.group(0)]
        return intr, dist, None
    return (*ROS_DEFAULT, f"{root.name}: no freiburg1/2/3 in the folder name, so ROS's default "
                          "Kinect intrinsics (525, 525, 319.5, 239.5) are used")


def _trajectory(path: Path) -> tuple[np.ndarray, np.ndarray]:
    rows = read_timed_lines(path, 8, "timestamp tx ty tz qx qy qz qw")
    rows.sort(key=lambda r: r[0])
    stamps = np.array([r[0] for r in rows])
    poses = np.empty((len(rows), 4, 4))
    for k, (_, fields, number) in enumerate(rows):
        try:
            tx, ty, tz, qx, qy, qz, qw = (float(v) for v in fields)
        except ValueError:
            raise CaptureError(f"{path}, line {number}: expected numbers") from None
        if not np.isfinite([tx, ty, tz, qx, qy, qz, qw]).all() or (qx, qy, qz, qw) == (0,) * 4:
            raise CaptureError(f"{path}, line {number}: not a valid pose")
        poses[k] = np.eye(4)
        poses[k, :3, :3] = quat_wxyz_to_matrix((qw, qx, qy, qz))
        poses[k, :3, 3] = (tx, ty, tz)
    return stamps, poses


def _listed(root: Path, name: str) -> tuple[np.ndarray, list[str]]:
    rows = sorted(read_timed_lines(root / name, 2, "timestamp filename"), key=lambda r: r[0])
    return np.array([r[0] for r in rows]), [r[1][0] for r in rows]


def read(path: Path) -> Capture:
    root = path
    rgb_t, rgb_files = _listed(root, "rgb.txt")
    has_depth = (root / "depth.txt").is_file()
    stamps, trajectory = _trajectory(root / "groundtruth.txt")
    skipped: list[str] = []
    if has_depth:
        depth_t, depth_files = _listed(root, "depth.txt")
        pairs = associate(rgb_t, depth_t, MAX_DEPTH_DIFFERENCE)
        if not pairs:
            raise CaptureError(f"{root / 'depth.txt'}: no depth image within "
                               f"{MAX_DEPTH_DIFFERENCE} s of any colour image in rgb.txt")
        paired = {i for i, _ in pairs}
        skipped += [rgb_files[i] for i in range(len(rgb_t)) if i not in paired]
    else:
        pairs = [(i, None) for i in range(len(rgb_t))]
    poses, ok = interpolate_poses(stamps, trajectory, rgb_t[[i for i, _ in pairs]], MAX_POSE_GAP)
    if not ok.any():
        raise CaptureError(f"{root / 'groundtruth.txt'}: no pose within {MAX_POSE_GAP} s of any "
                           "colour image in rgb.txt (is it this sequence's trajectory?)")

    intr, dist_coeffs, note = _calibration(root)
    K = pinhole(*intr)
    first_posed = rgb_files[pairs[int(np.argmax(ok))][0]]
    first = resolve_capture_path(root, first_posed, str(root / "rgb.txt"))
    check_size(first, CALIBRATED_SIZE)
    validate_intrinsics(K, CALIBRATED_SIZE, f"{root} (calibration)")
    dist = Distortion("opencv", tuple(dist_coeffs))  # d0..d4 = k1 k2 p1 p2 k3
    cache = capture_cache(root)
    undistorter = Undistorter(cache)
    frames = []
    for (i, j), pose, good in zip(pairs, poses, ok):
        if not good:
            skipped.append(rgb_files[i])
            continue
        name = Path(rgb_files[i].replace("\\", "/")).stem
        color = resolve_capture_path(root, rgb_files[i], f"{root / 'rgb.txt'} ({name})")
        depth = None if j is None else resolve_capture_path(
            root, depth_files[j], f"{root / 'depth.txt'} ({name})")
        pose = validate_pose(pose, f"{root / 'groundtruth.txt'} (at {rgb_t[i]:.6f})")
        frame = Frame(name=name, color_path=color, K=K, cam_to_world=pose,
                      color_size=CALIBRATED_SIZE, depth_path=depth,
                      depth_K=K if depth is not None else None,
                      depth_size=CALIBRATED_SIZE if depth is not None else None)
        frames.append(undistorter.frame(frame, dist))
    warnings = [note] if note else []
    if skipped:
        warnings.append(f"skipped {len(skipped)} colour images without a depth image within "
                        f"{MAX_DEPTH_DIFFERENCE} s or a pose within {MAX_POSE_GAP} s: "
                        f"{listing(skipped)}")
    metadata: dict = {"metric": True, "warnings": warnings, "skipped_frames": skipped}
    if not dist.is_identity:
        metadata["undistorted"] = {"distortion": [dist.describe()], "cache": str(cache)}
    return Capture(root=root, format="tum", frames=frames, depth_scale=DEPTH_SCALE,
                   depth_invalid=(0,), metadata=metadata)
