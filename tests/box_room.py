"""A box room with a table, ray-cast analytically, written in the 7-Scenes frame layout.

Known planes (n . x + d = 0, z up): floor z=0, ceiling z=2.5, walls x=0, x=4, y=0, y=3, and the
table top z=0.75 over [1.5, 2.5] x [1.0, 1.8]. Small and exact so that core stages can be checked
against numbers, independent of the synthetic-scene generator.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ROOM = np.array([4.0, 3.0, 2.5])
TABLE_MIN = np.array([1.5, 1.0, 0.0])
TABLE_MAX = np.array([2.5, 1.8, 0.75])
PLANES = {  # name: (normal, d) with the normal facing into the room
    "floor": ((0, 0, 1), 0.0), "ceiling": ((0, 0, -1), 2.5), "wall_x0": ((1, 0, 0), 0.0),
    "wall_x4": ((-1, 0, 0), 4.0), "wall_y0": ((0, 1, 0), 0.0), "wall_y3": ((0, -1, 0), 3.0),
    "table_top": ((0, 0, 1), -0.75),
}
SIZE = (160, 120)
K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes) at ``eye`` looking at ``target`` with z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose


def _slab_hits(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray, inside: bool):
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    if inside:  # leaving the room's box
        return tmax
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def render_depth(pose: np.ndarray) -> np.ndarray:
    """Z-depth (metres) of the room and table for one camera, shape (h, w)."""
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays_cam = np.stack(
        [(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1
    )
    d = rays_cam @ pose[:3, :3].T
    o = np.broadcast_to(pose[:3, 3], d.shape)
    t = np.minimum(_slab_hits(o, d, np.zeros(3), ROOM, True),
                   _slab_hits(o, d, TABLE_MIN, TABLE_MAX, False))
    return (t * rays_cam[..., 2]).astype(np.float32)  # ray t with z_cam = 1 per unit -> z-depth


def camera_path(n: int) -> list[np.ndarray]:
    """Cameras on a circle around the table, looking across it at the far walls and the floor."""
    poses = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([2.0 + 0.9 * np.cos(a), 1.5 + 0.6 * np.sin(a), 1.6])
        target = np.array([2.0 - 2.0 * np.cos(a + 0.3), 1.5 - 1.4 * np.sin(a + 0.3), 0.2])
        poses.append(look_at(eye, target))
    return poses


def write_box_room_capture(root: Path, n_frames: int = 24) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    np.savetxt(root / "camera-intrinsics.txt", K)
    rng = np.random.default_rng(0)
    for i, pose in enumerate(camera_path(n_frames)):
        name = f"frame-{i:06d}"
        depth = render_depth(pose)
        mm = np.where(np.isfinite(depth), np.round(depth * 1000), 0).astype(np.uint16)
        cv2.imwrite(str(root / f"{name}.depth.png"), mm)
        shade = (np.clip(mm / 5000.0, 0, 1) * 200).astype(np.uint8)
        color = np.dstack([shade, shade, rng.integers(0, 60, shade.shape, dtype=np.uint8)])
        cv2.imwrite(str(root / f"{name}.color.png"), color)
        np.savetxt(root / f"{name}.pose.txt", pose)
    return root
