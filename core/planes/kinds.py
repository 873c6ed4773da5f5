"""Up axis, Z-up alignment, metric scale, and the semantic kind of planes.

Gravity comes from the cameras and, when given, the floor:

- People hold cameras upright (little roll) but pitch them freely (down at tables, up at shelves).
  So the camera *right* axes (OpenCV +x) are close to horizontal whatever the pitch, and the up
  vector is the direction most perpendicular to all of them: the smallest eigenvector of their
  scatter. A weak pull toward the robust mean of the camera *up* axes (OpenCV -y in world, tilted
  by any shared pitch) gives its sign and decides what the right axes leave open (every camera
  facing one way). Cameras held rolled by more than 30 degrees (portrait, upside down) are left
  out and the estimate refit.
- A floor normal, when a candidate agrees with the camera estimate, is far more precise than any
  camera average and replaces it.

Kinds of planes (``n . x + d = 0`` with normals facing free space, as the planarizer makes them):
``horizontal`` when ``|n . up| > cos 15 deg``, ``wall`` when ``|n . up| < sin 15 deg``, else
``other``; among the horizontal ones, ``floor`` is the lowest large upward-facing plane (and any
upward-facing plane at its height), ``ceiling`` the highest large downward-facing one above it
(and any downward-facing plane at its height); upward-facing planes 0.35-1.25 m above the floor
are ``table_top`` (tables, desks, counters); the other horizontals (shelves, the underside of
things) stay ``horizontal``. Heights are in world units: the default
tolerances assume metres.
"""

from __future__ import annotations

import numpy as np

COS_HORIZONTAL = float(np.cos(np.deg2rad(15.0)))  # |n . up| above this: horizontal
SIN_WALL = float(np.sin(np.deg2rad(15.0)))  # |n . up| below this: a wall
# Up-facing planes this high above the floor are table, desk and counter tops (metres).
TABLE_TOP_HEIGHTS = (0.35, 1.25)
KINDS = ("floor", "ceiling", "wall", "table_top", "horizontal", "other")


# Kinds that say nothing a name should carry: such planes are named by id.
_UNNAMED_KINDS = {"", "other", "unknown", "none"}


def kind_name(kind: str, plane_id: int) -> str:
    """A plane's display name: "Floor", "Wall", "Table top" from its kind, else "Plane.007" from
    its id. Repeats are numbered by the caller (Blender does it itself: Wall, Wall.001...)."""
    text = str(kind).replace("_", " ").strip()
    if text.lower() in _UNNAMED_KINDS:
        return f"Plane.{int(plane_id):03d}"
    return text.capitalize()


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def robust_mean_direction(vectors: np.ndarray, cone_deg: float = 30.0, iterations: int = 5
                          ) -> np.ndarray:
    """Mean direction of unit ``vectors`` (N, 3), refit on those within ``cone_deg`` of it."""
    v = _unit(vectors)
    mean = _unit(v.mean(axis=0))
    cos_cone = np.cos(np.deg2rad(cone_deg))
    for _ in range(iterations):
        inliers = v @ mean > cos_cone
        if not inliers.any():
            break
        new = _unit(v[inliers].mean(axis=0))
        if np.allclose(new, mean):
            break
        mean = new
    return mean


def camera_up_vectors(poses: np.ndarray) -> np.ndarray:
    """Each camera's up axis in world: -y of OpenCV camera axes, i.e. -R[:, 1]. (N, 3)."""
    return -np.asarray(poses, dtype=np.float64)[:, :3, 1]


# Weight of "up is near the mean camera up axis" against "up is across every camera's right axis":
# about sin^2 of the roll people hold a camera with (3 degrees). It decides only the directions
# the right axes leave open (all cameras facing one way); elsewhere the right axes win.
_MEAN_UP_WEIGHT = 0.003


def _up_from_cameras(poses: np.ndarray, rolled_deg: float = 30.0) -> np.ndarray:
    rights = _unit(poses[:, :3, 0])
    ups = camera_up_vectors(poses)
    up = robust_mean_direction(ups)
    sin_rolled = np.sin(np.deg2rad(rolled_deg))
    for _ in range(3):  # fit without the cameras held rolled (portrait, upside down), refit
        keep = np.abs(rights @ up) < sin_rolled
        if not keep.any():
            keep[:] = True
        mean_up = robust_mean_direction(ups[keep])
        M = rights[keep].T @ rights[keep] / keep.sum()
        M += _MEAN_UP_WEIGHT * (np.eye(3) - np.outer(mean_up, mean_up))
        up = np.linalg.eigh(M)[1][:, 0]
        up = up * (1.0 if up @ mean_up >= 0 else -1.0)
    return up


def estimate_up(capture_poses: np.ndarray, floor_normal_candidates=None, prior=None,
                max_floor_angle_deg: float = 20.0) -> np.ndarray:
    """World up vector (unit, (3,)) from camera-to-world ``capture_poses`` (N, 4, 4), OpenCV axes.

    ``prior``: an up vector the format already defines (``Capture.metadata["up"]``), used in
    place of the camera estimate. ``floor_normal_candidates`` (M, 3): plane normals in order of
    preference (largest first); the first within ``max_floor_angle_deg`` of the estimate (either
    sign) replaces it, oriented to agree with it.
    """
    poses = np.asarray(capture_poses, dtype=np.float64)
    if prior is not None:
        up = _unit(prior)
    else:
        if poses.ndim != 3 or len(poses) == 0:
            raise ValueError("estimate_up needs at least one camera pose")
        up = _up_from_cameras(poses)
    if floor_normal_candidates is not None and len(floor_normal_candidates):
        cands = _unit(np.asarray(floor_normal_candidates, dtype=np.float64).reshape(-1, 3))
        agree = np.abs(cands @ up) > np.cos(np.deg2rad(max_floor_angle_deg))
        if agree.any():
            floor = cands[np.argmax(agree)]
            up = floor * np.sign(floor @ up)
    return up


def z_up_alignment(up) -> np.ndarray:
    """4x4 rotation taking ``up`` to +Z by the smallest rotation (180 deg about X for -Z)."""
    u = _unit(up)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    s, c = np.linalg.norm(v), float(u @ z)
    T = np.eye(4)
    if s < 1e-12:
        T[:3, :3] = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
        return T
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    T[:3, :3] = np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)
    return T


def capture_up(capture, floor_normal_candidates=None) -> np.ndarray:
    """Up vector of a :class:`core.capture.Capture`: its format's own when it has one."""
    return estimate_up(capture.poses(), floor_normal_candidates, prior=capture.metadata.get("up"))


def metric_scale(capture) -> float | None:
    """Metres per world unit of ``capture`` when known, else None.

    Known when the format says its poses are metric (``metadata["metric"] is True``), or when it
    does not say and the capture has depth: depth is in metres (``depth_scale``) and fusion needs
    poses in the same units. COLMAP's depth shares its arbitrary scale, so it says False.
    """
    metric = capture.metadata.get("metric")
    if metric is True or (metric is None and capture.has_depth):
        return 1.0
    return None


def _kinds(cos_up, heights, floor_height, ceiling_height, height_tol, min_room_height):
    cos_up = np.asarray(cos_up, dtype=np.float64)
    h = np.asarray(heights, dtype=np.float64)
    kinds = np.full(cos_up.shape, "other", dtype="<U10")
    horizontal = np.abs(cos_up) > COS_HORIZONTAL
    kinds[np.abs(cos_up) < SIN_WALL] = "wall"
    kinds[horizontal] = "horizontal"
    up_facing, down_facing = horizontal & (cos_up > 0), horizontal & (cos_up < 0)
    floor = up_facing
    if floor_height is not None:
        floor = up_facing & (np.abs(h - floor_height) <= height_tol)
    if ceiling_height is not None:
        ceiling = down_facing & (np.abs(h - ceiling_height) <= height_tol)
    elif floor_height is not None:
        ceiling = down_facing & (h > floor_height + min_room_height)
    else:
        ceiling = down_facing
    kinds[floor] = "floor"
    kinds[ceiling] = "ceiling"
    if floor_height is not None:
        lo, hi = TABLE_TOP_HEIGHTS
        above = h - floor_height
        kinds[up_facing & ~floor & (above >= lo) & (above <= hi)] = "table_top"
    return kinds


def plane_kind(normal, centroid, up, floor_height: float | None = None,
               ceiling_height: float | None = None, height_tol: float = 0.15,
               min_room_height: float = 1.5) -> str:
    """Kind of one plane. Without heights, a horizontal plane's kind comes from its facing alone
    (up: floor, down: ceiling); with ``floor_height`` (and ``ceiling_height``), only planes within
    ``height_tol`` of those heights (along ``up``) are floor (ceiling)."""
    up = _unit(up)
    n = _unit(normal)
    return str(_kinds(n @ up, np.asarray(centroid, dtype=np.float64) @ up, floor_height,
                      ceiling_height, height_tol, min_room_height))


def room_heights(normals, centroids, areas, up, min_area: float = 0.25,
                 min_area_fraction: float = 0.1, min_room_height: float = 1.5):
    """(floor height, ceiling height) along ``up``, each None when there is no such plane.

    Large means at least ``min_area`` and ``min_area_fraction`` of the largest horizontal plane.
    The ceiling must lie at least ``min_room_height`` above the floor.
    """
    up = _unit(up)
    n = _unit(np.asarray(normals, dtype=np.float64).reshape(-1, 3))
    h = np.asarray(centroids, dtype=np.float64).reshape(-1, 3) @ up
    areas = np.asarray(areas, dtype=np.float64).reshape(-1)
    cos_up = n @ up
    horizontal = np.abs(cos_up) > COS_HORIZONTAL
    if not horizontal.any():
        return None, None
    large = horizontal & (areas >= max(min_area, min_area_fraction * areas[horizontal].max()))
    up_facing, down_facing = large & (cos_up > 0), large & (cos_up < 0)
    floor = float(h[up_facing].min()) if up_facing.any() else None
    ceiling = float(h[down_facing].max()) if down_facing.any() else None
    if floor is not None and ceiling is not None and ceiling < floor + min_room_height:
        ceiling = None
    return floor, ceiling


def plane_kinds(normals, centroids, areas, up, height_tol: float = 0.15,
                min_room_height: float = 1.5, **large) -> np.ndarray:
    """Kinds (P,) of planes with ``normals`` (P, 3), ``centroids`` (P, 3), ``areas`` (P,) given
    the world ``up``: floor and ceiling heights from :func:`room_heights` (``large`` passes its
    area thresholds), then :func:`plane_kind`'s rules, vectorised."""
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if len(normals) == 0:
        return np.zeros(0, dtype="<U10")
    floor, ceiling = room_heights(normals, centroids, areas, up, min_room_height=min_room_height,
                                  **large)
    up = _unit(up)
    heights = np.asarray(centroids, dtype=np.float64).reshape(-1, 3) @ up
    cos_up = _unit(normals) @ up
    # No large floor (ceiling) found: no plane is one. An infinite height matches nothing.
    floor = np.inf if floor is None else floor
    ceiling = np.inf if ceiling is None else ceiling
    return _kinds(cos_up, heights, floor, ceiling, height_tol, min_room_height)
