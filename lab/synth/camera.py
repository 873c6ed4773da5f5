"""Intrinsics and a handheld-like camera walk through a room's free floor space.

The walk: waypoints drawn in the free space (inside the room, at least ``clearance`` from walls
and anything standing on the floor, each reachable from the last in a straight line), smoothed by
a cubic B-spline whose every sample is checked against the free space again. Heading: at stations
every ~0.5 m, candidate yaws are scored by a coarse ray cast (the share of rays that land on
surfaces 0.5-4 m away) and chosen by dynamic programming with a penalty on turning, then
interpolated smoothly; pitch and roll wander slowly. Frames are taken so that consecutive ones are
about 10 cm or 10 degrees apart (the keyframe rule of core/keyframes.py), then a small per-frame
jitter is added, as a hand would.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import distance_transform_edt

from .builders import GRID, FloorGrid
from .raycast import Geometry, cast
from .scene import Scene

STEP_M, STEP_DEG = 0.10, 10.0


def intrinsics(size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Pinhole K with fx = fy for a 60-70 degree horizontal field of view and the principal point
    within ~1.5 px of the image centre (OpenCV pixel centres)."""
    w, h = size
    hfov = np.deg2rad(rng.uniform(60.0, 70.0))
    f = (w / 2) / np.tan(hfov / 2)
    cx = (w - 1) / 2 + rng.uniform(-1.5, 1.5) * w / 320
    cy = (h - 1) / 2 + rng.uniform(-1.5, 1.5) * h / 240
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def look_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world rotation (OpenCV axes) looking along ``yaw`` (radians from +x, about +z),
    tilted up by ``pitch`` and rolled by ``roll`` about the viewing direction."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    fwd = np.array([np.cos(yaw) * cp, np.sin(yaw) * cp, sp])
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    cr, sr = np.cos(roll), np.sin(roll)
    right, down = cr * right + sr * down, -sr * right + cr * down
    return np.column_stack([right, down, fwd])


def free_space(scene: Scene) -> tuple[FloorGrid, np.ndarray]:
    """The floor grid and, per cell, the distance (m) to the nearest wall or obstacle."""
    grid = FloorGrid(scene.floor_boxes)
    for poly in scene.obstacles:
        grid.take(poly)
    free = grid.inside & ~grid.taken
    padded = np.pad(free, 1)  # outside the grid is not free
    dist = distance_transform_edt(padded)[1:-1, 1:-1] * GRID
    return grid, dist


def _clearance_at(grid: FloorGrid, dist: np.ndarray, xy: np.ndarray) -> np.ndarray:
    i = np.clip(((xy[..., 0] - grid.x0) / GRID).astype(int), 0, dist.shape[0] - 1)
    j = np.clip(((xy[..., 1] - grid.y0) / GRID).astype(int), 0, dist.shape[1] - 1)
    return dist[i, j]


def _waypoints(grid, dist, clearance, length, rng) -> np.ndarray | None:
    ok = np.argwhere(dist >= clearance)
    if len(ok) < 4:
        return None
    cells = np.stack([grid.cx[ok[:, 0], ok[:, 1]], grid.cy[ok[:, 0], ok[:, 1]]], axis=1)
    pts = [cells[rng.integers(len(cells))]]
    heading = rng.uniform(0, 2 * np.pi)
    total = 0.0
    for _ in range(200):
        if total >= length:
            break
        cand = cells[rng.integers(len(cells), size=40)]
        d = np.linalg.norm(cand - pts[-1], axis=1)
        keep = (d > 0.6) & (d < 2.2)
        best, best_score = None, -np.inf
        for c, dd in zip(cand[keep], d[keep]):
            seg = pts[-1] + np.linspace(0, 1, max(int(dd / 0.03), 2))[:, None] * (c - pts[-1])
            if np.any(_clearance_at(grid, dist, seg) < clearance):
                continue
            turn = np.abs(np.angle(np.exp(1j * (np.arctan2(*(c - pts[-1])[::-1]) - heading))))
            revisit = (min(np.linalg.norm(np.array(pts[:-1]) - c, axis=1).min(), 1.5)
                       if len(pts) > 1 else 1.5)
            score = -turn + revisit + rng.uniform(0, 0.5)
            if score > best_score:
                best, best_score = c, score
        if best is None:
            # Dead end: turn round.
            heading += np.pi
            if len(pts) > 1:
                pts.append(pts[-2])
                total += np.linalg.norm(pts[-1] - pts[-2])
            continue
        heading = np.arctan2(best[1] - pts[-1][1], best[0] - pts[-1][0])
        total += np.linalg.norm(best - pts[-1])
        pts.append(best)
    return np.array(pts) if total >= length else None


def _bspline(ctrl: np.ndarray, per_segment: int = 200) -> np.ndarray:
    """Dense samples of the uniform cubic B-spline with clamped ends through ``ctrl`` (k, 2)."""
    P = np.concatenate([ctrl[:1], ctrl[:1], ctrl, ctrl[-1:], ctrl[-1:]])
    t = np.linspace(0, 1, per_segment, endpoint=False)[:, None]
    b0, b1 = (1 - t) ** 3 / 6, (3 * t ** 3 - 6 * t ** 2 + 4) / 6
    b2, b3 = (-3 * t ** 3 + 3 * t ** 2 + 3 * t + 1) / 6, t ** 3 / 6
    out = [b0 * P[i] + b1 * P[i + 1] + b2 * P[i + 2] + b3 * P[i + 3] for i in range(len(P) - 3)]
    return np.concatenate(out + [ctrl[-1:]])


def _smooth_noise(rng, s: np.ndarray, amplitude: float, wavelength: float,
                  terms: int = 3) -> np.ndarray:
    out = np.zeros_like(s)
    for k in range(terms):
        lam = wavelength * rng.uniform(0.6, 1.6)
        out += np.sin(2 * np.pi * s / lam + rng.uniform(0, 2 * np.pi)) / terms
    return amplitude * out


def _view_score(geom: Geometry, K: np.ndarray, size, pos, yaw, pitch) -> float:
    w, h = size
    s = 24.0 / w
    Ks = np.diag([s, s, 1.0]) @ K
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = look_rotation(yaw, pitch, 0.0), pos
    hits = cast(geom, Ks, pose, (24, max(int(round(h * s)), 8)), shading=False)
    d = hits.depth
    good = np.mean((d >= 0.5) & (d <= 4.0))
    near = np.mean(d < 0.5)
    # Prefer looking into the room (a median of 1.5-3 m) at several things over a blank wall.
    depth_term = np.clip((np.median(d) - 0.8) / 1.6, 0.0, 1.0)
    variety = min(len(np.unique(geom.keys[hits.surface[hits.surface >= 0]])), 8) / 8
    return float(good - 2.0 * near + 0.5 * depth_term + 0.5 * variety)


def camera_path(scene: Scene, geom: Geometry, K: np.ndarray, size: tuple[int, int], frames: int,
                rng: np.random.Generator, clearance: float = 0.45,
                height: tuple[float, float] = (1.25, 1.6),
                pitch: tuple[float, float] = (-22.0, -10.0), sway: float = 30.0) -> np.ndarray:
    """(frames, 4, 4) camera-to-world poses (OpenCV axes): a handheld walk at ``height`` (m,
    capped 0.5 m under the ceiling), pitched ``pitch`` degrees, the head swaying ``sway``
    degrees around the chosen headings (the ``varied`` preset draws these, lab/synth/varied.py)."""
    grid, dist = free_space(scene)
    length = STEP_M * 1.5 * frames + 1.0  # the spline cuts corners; frames stop when enough
    path = None
    for attempt in range(60):
        c = clearance * (1.0 - 0.04 * (attempt // 10))  # relax slowly if the room is tight
        ctrl = _waypoints(grid, dist, c, length, rng)
        if ctrl is None:
            continue
        dense = _bspline(ctrl)
        if np.all(_clearance_at(grid, dist, dense) >= c * 0.9):
            path = dense
            break
    if path is None:
        raise RuntimeError("no camera path fits in the room's free space")
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    keep = np.concatenate([[True], seg > 1e-6])
    path, s = path[keep], s[keep]

    height = rng.uniform(min(height[0], scene.height - 0.6), min(height[1], scene.height - 0.5))
    z = height + _smooth_noise(rng, s, 0.08, 2.5) + 0.01 * np.sin(2 * np.pi * s / 0.7)
    base_pitch = np.deg2rad(rng.uniform(*pitch))
    pitch = base_pitch + np.deg2rad(_smooth_noise(rng, s, 8.0, 3.0))
    roll = np.deg2rad(_smooth_noise(rng, s, 2.5, 2.0))

    # Heading: dynamic programming over stations.
    stations = np.linspace(0, s[-1], max(int(s[-1] / 0.5), 2) + 1)
    cand = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    pos_at = lambda q: np.append(np.array([np.interp(q, s, path[:, 0]),
                                           np.interp(q, s, path[:, 1])]),
                                 np.interp(q, s, z))
    scores = np.array([[_view_score(geom, K, size, pos_at(q), y,
                                    np.interp(q, s, pitch)) for y in cand]
                       for q in stations])
    turn = np.abs(np.angle(np.exp(1j * (cand[:, None] - cand[None, :]))))
    cost = -scores[0].copy()
    back = np.zeros((len(stations), len(cand)), int)
    for k in range(1, len(stations)):
        total = cost[:, None] + 0.6 * turn + 2.0 * (turn > np.deg2rad(100))
        back[k] = np.argmin(total, axis=0)
        cost = total[back[k], np.arange(len(cand))] - scores[k] + rng.uniform(0, 0.05, len(cand))
    idx = [int(np.argmin(cost))]
    for k in range(len(stations) - 1, 0, -1):
        idx.append(back[k][idx[-1]])
    yaw_st = np.unwrap(cand[idx[::-1]] + rng.uniform(-0.15, 0.15, len(stations)))
    # Looking around: a slow sway of the head on top of the chosen headings.
    yaw = (PchipInterpolator(stations, yaw_st)(s)
           + np.deg2rad(_smooth_noise(rng, s, sway, 3.0, terms=2)))

    # Frames every ~10 cm or ~10 degrees.
    rots = np.stack([look_rotation(a, b, c) for a, b, c in zip(yaw, pitch, roll)])
    pos = np.column_stack([path, z])
    dpos = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    cosang = (np.einsum("nij,nij->n", rots[:-1], rots[1:]) - 1) / 2
    dang = np.rad2deg(np.arccos(np.clip(cosang, -1, 1)))
    metric = np.concatenate([[0.0], np.cumsum(np.maximum(dpos / STEP_M, dang / STEP_DEG))])
    step = 1.1  # a little over one keyframe step, so that the jitter rarely undoes it
    if metric[-1] < step * (frames - 1):
        step = metric[-1] / (frames - 1)
    picks = np.searchsorted(metric, step * np.arange(frames))
    picks = np.clip(picks, 0, len(s) - 1)

    poses = np.zeros((frames, 4, 4))
    for k, i in enumerate(picks):
        jit = np.deg2rad(rng.normal(0, 0.3, 3))
        R = look_rotation(yaw[i] + jit[0], pitch[i] + jit[1], roll[i] + jit[2])
        poses[k, :3, :3] = R
        poses[k, :3, 3] = pos[i] + rng.normal(0, 0.003, 3)
        poses[k, 3, 3] = 1.0
    return poses
