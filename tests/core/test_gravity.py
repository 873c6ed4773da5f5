"""Gravity from cameras and floors, Z-up alignment, metric scale, and the kinds of planes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.capture import Capture, Frame
from core.planes.kinds import (
    capture_up,
    estimate_up,
    metric_scale,
    plane_kind,
    plane_kinds,
    room_heights,
    z_up_alignment,
)
from tests.box_room import PLANES, camera_path


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1, 1))))


def _hand_held(up, n=40, pitch_deg=(-35, 5), yaw_deg=(0, 360), roll_sd=2.0, seed=0):
    """Camera-to-world poses (OpenCV axes) in a world whose up is ``up``: yaw anywhere, mostly
    pitched down (people film tables and floors), little roll."""
    rng = np.random.default_rng(seed)
    to_world = Rotation.align_vectors([up], [[0, 0, 1.0]])[0]  # z-up frame -> world
    poses = []
    for _ in range(n):
        yaw, pitch = np.radians(rng.uniform(*yaw_deg)), np.radians(rng.uniform(*pitch_deg))
        roll = np.radians(rng.normal(0, roll_sd))
        fwd = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
        right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd], axis=1) @ Rotation.from_rotvec([0, 0, roll]).as_matrix()
        T = np.eye(4)
        T[:3, :3] = to_world.as_matrix() @ R
        T[:3, 3] = rng.normal(size=3)
        poses.append(T)
    return np.stack(poses)


@pytest.mark.parametrize("up", [[0, 0, 1.0], [0, 1.0, 0], [0.3, -0.5, 0.81]])
def test_up_from_hand_held_cameras(up):
    up = np.asarray(up) / np.linalg.norm(up)
    poses = _hand_held(up, yaw_deg=(0, 120))
    assert _angle_deg(estimate_up(poses), up) < 2.0
    # The plain mean of the camera up axes is tilted by the shared downward pitch.
    naive = -poses[:, :3, 1].mean(axis=0)
    assert _angle_deg(naive / np.linalg.norm(naive), up) > 5.0
    # All around the room the pitch cancels out; a few portrait (rolled) cameras are ignored.
    poses = _hand_held(up)
    portrait = _hand_held(up, n=25, roll_sd=0.0, seed=1)
    portrait[:, :3, :2] = portrait[:, :3, 1::-1] * [1, -1]  # rolled 90 degrees about z
    assert _angle_deg(estimate_up(np.concatenate([poses, portrait])), up) < 2.0


def test_up_when_every_camera_faces_one_way():
    up = np.array([0, 0, 1.0])
    poses = _hand_held(up, pitch_deg=(-5, 5), yaw_deg=(80, 100), roll_sd=0.5)
    assert _angle_deg(estimate_up(poses), up) < 5.0


def test_up_from_the_box_room_path():
    assert _angle_deg(estimate_up(np.stack(camera_path(24))), [0, 0, 1]) < 1.0


def test_floor_normal_refines_and_outliers_are_ignored():
    up = np.array([0.1, 0.2, 0.97])
    up /= np.linalg.norm(up)
    poses = _hand_held(up, pitch_deg=(-60, -30), yaw_deg=(0, 40))  # biased camera estimate
    rough = estimate_up(poses)
    wall = np.cross(up, [1.0, 0, 0])
    wall /= np.linalg.norm(wall)
    refined = estimate_up(poses, floor_normal_candidates=[wall, -up])
    assert np.allclose(refined, up) and refined @ rough > 0
    assert np.allclose(estimate_up(poses, floor_normal_candidates=[wall]), rough)


def test_up_prior_and_capture_up():
    poses = _hand_held(np.array([0, 0, 1.0]), n=5)
    frames = [Frame(str(i), Path(f"{i}.jpg"), np.eye(3), T, (4, 3)) for i, T in enumerate(poses)]
    cap = Capture(root=Path("."), format="arkit", frames=frames, metadata={"up": [0, 1.0, 0]})
    assert np.allclose(capture_up(cap), [0, 1, 0])
    cap.metadata = {}
    assert capture_up(cap)[2] > 0.99


@pytest.mark.parametrize("up", [[0, 0, 1.0], [0, 0, -1.0], [0, 1.0, 0], [0.6, -0.48, 0.64]])
def test_z_up_alignment(up):
    T = z_up_alignment(up)
    R = T[:3, :3]
    assert np.allclose(R @ np.asarray(up) / np.linalg.norm(up), [0, 0, 1])
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(T[3], [0, 0, 0, 1]) and np.allclose(T[:3, 3], 0)


def test_metric_scale_from_the_capture():
    f = Frame("0", Path("0.jpg"), np.eye(3), np.eye(4), (4, 3), depth_path=Path("0.png"))
    assert metric_scale(Capture(Path("."), "scannet", [f], metadata={"metric": True})) == 1.0
    assert metric_scale(Capture(Path("."), "nerfstudio", [f], metadata={"metric": None})) == 1.0
    assert metric_scale(Capture(Path("."), "colmap", [f], metadata={"metric": False})) is None
    no_depth = Frame("0", Path("0.jpg"), np.eye(3), np.eye(4), (4, 3))
    assert metric_scale(Capture(Path("."), "nerfstudio", [no_depth])) is None


def _box_room_planes():
    """The box room's planes (normals into the room), a second floor piece, a shelf underside,
    a ramp and a small low step, with centroids and areas."""
    names, normals, centroids, areas = [], [], [], []
    geometry = {  # name: (centroid, area)
        "floor": ((2, 1.5, 0), 12.0), "ceiling": ((2, 1.5, 2.5), 12.0),
        "wall_x0": ((0, 1.5, 1.25), 7.5), "wall_x4": ((4, 1.5, 1.25), 7.5),
        "wall_y0": ((2, 0, 1.25), 10.0), "wall_y3": ((2, 3, 1.25), 10.0),
        "table_top": ((2, 1.4, 0.75), 0.8),
    }
    for name, (n, _) in PLANES.items():
        names.append(name)
        normals.append(n)
        centroids.append(geometry[name][0])
        areas.append(geometry[name][1])
    extra = {
        "floor_piece": ((0, 0, 1), (3.5, 2.5, 0.03), 0.1),
        "shelf_underside": ((0, 0, -1), (0.2, 1.5, 1.8), 0.3),
        "ramp": ((0, np.sin(0.5), np.cos(0.5)), (1, 1, 0.2), 1.0),
        "tilted_wall": ((np.cos(0.1), 0, np.sin(0.1)), (0.1, 1, 1), 1.0),
    }
    for name, (n, c, a) in extra.items():
        names.append(name)
        normals.append(n)
        centroids.append(c)
        areas.append(a)
    return names, np.asarray(normals, float), np.asarray(centroids, float), np.asarray(areas)


EXPECTED = {"floor": "floor", "ceiling": "ceiling", "wall_x0": "wall", "wall_x4": "wall",
            "wall_y0": "wall", "wall_y3": "wall", "table_top": "table_top",
            "floor_piece": "floor", "shelf_underside": "horizontal", "ramp": "other",
            "tilted_wall": "wall"}


@pytest.mark.parametrize("seed", [None, 3])
def test_plane_kinds_in_a_box_room(seed):
    names, normals, centroids, areas = _box_room_planes()
    up = np.array([0, 0, 1.0])
    if seed is not None:  # the same room in an arbitrary world frame, lifted off the origin
        R = Rotation.random(random_state=seed).as_matrix()
        normals, centroids, up = normals @ R.T, centroids @ R.T + [5, -3, 7], R @ up
    kinds = plane_kinds(normals, centroids, areas, up)
    assert dict(zip(names, kinds.tolist())) == EXPECTED
    floor, ceiling = room_heights(normals, centroids, areas, up)
    offset = float(np.dot([5, -3, 7], up)) if seed is not None else 0.0
    assert np.isclose(floor - offset, 0.0) and np.isclose(ceiling - offset, 2.5)


def test_plane_kind_single():
    up = [0, 0, 1.0]
    assert plane_kind([0, 0, 1], [0, 0, 0], up) == "floor"
    assert plane_kind([0, 0, 1], [0, 0, 0.75], up, floor_height=0.0) == "table_top"
    assert plane_kind([0, 0, 1], [0, 0, 1.6], up, floor_height=0.0) == "horizontal"  # a shelf
    assert plane_kind([0, 0, -1], [0, 0, 2.5], up, floor_height=0.0) == "ceiling"
    assert plane_kind([0, 0, -1], [0, 0, 1.0], up, floor_height=0.0) == "horizontal"
    assert plane_kind([0, 0, -1], [0, 0, 2.4], up, 0.0, ceiling_height=2.5) == "ceiling"
    assert plane_kind([1, 0, 0.2], [0, 0, 1], up) == "wall"  # 11 degrees off vertical
    assert plane_kind([1, 0, 1], [0, 0, 1], up) == "other"


def test_plane_kinds_without_a_floor():
    normals = np.array([[1.0, 0, 0], [0, 0, 1.0]])
    kinds = plane_kinds(normals, np.zeros((2, 3)), np.array([5.0, 0.01]), [0, 0, 1])
    assert kinds.tolist() == ["wall", "horizontal"]  # too small to be a floor
    kinds = plane_kinds(normals, np.zeros((2, 3)), np.array([5.0, 1.0]), [0, 0, 1])
    assert kinds.tolist() == ["wall", "floor"]
    kinds = plane_kinds(np.array([[1.0, 0, 0]]), np.zeros((1, 3)), np.array([5.0]), [0, 0, 1])
    assert kinds.tolist() == ["wall"]
    assert plane_kinds(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [0, 0, 1]).shape == (0,)
