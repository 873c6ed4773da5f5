"""The floor as one plane: vertices lying on the dominant support plane join it (docs/METHOD.md,
Grouping).

On noisy depth the floor's largest plane misses bands of the floor: where it meets a wall or a
piece of furniture the fused surface bends into a rounded corner whose vertices carry normals
half-way between up and the side's, and RANSAC gives them to the side's plane (its normal test
passes, the floor's fails); patches of floor that no plane took (behind furniture, under an
overhang, too small for RANSAC after the components split) stay unlabelled. Every ground-truth
floor vertex there then takes the nearest wall or furniture side in the scores.

A person drawing the room would put all of it on the floor. :func:`join_support_plane` finds the
support plane, the lowest of the planes that hold at least ``min_share`` of the vertices, whose
(signed) normal points along the cameras' mean up direction and which have the cameras on their
free side (a bed or a large table can be bigger than the floor a camera saw), and gives it

- unlabelled vertices within ``distance`` of it whose normal is within ``unlabelled_dot`` of its
  normal;
- vertices of planes that are not parallel to it (walls, furniture sides; |n_P . n_floor| below
  ``parallel_dot``) that lie within ``distance`` of it and whose normal tilts towards the floor's
  (n . n_floor above ``corner_dot``, 17 degrees): the rounded corner, whose vertices a side's
  own rows (n . n_floor about 0) do not reach.

Horizontal planes at the floor's height (rugs, which the colour split set apart) are left as they
are: the images said they differ. The step needs the keyframe poses only for the up direction,
the mean of the cameras' up axes. A path of close-ups pitched down 22-38 degrees tilts that mean
by up to about 30 degrees, past ``up_dot``, and its room keeps its floor as RANSAC left it
(``up_dot`` 0.7 lets those rooms in, and on ``val2`` the step then took a rug's unlabelled border
and a cabinet side's bottom rows: VOI worse, docs/METHOD.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grouping import split_connected_components
from .planarize import fit_planes


@dataclass
class SupportParams:
    """Joining of the support plane (defaults chosen on ``val2``, docs/METHOD.md)."""

    distance: float = 0.03        # m: a vertex this close to the support plane may join it
    unlabelled_dot: float = 0.8   # an unlabelled vertex joins if n . n_floor is above this
    parallel_dot: float = 0.9     # planes with |n_P . n_floor| above this are left as they are
    corner_dot: float = 0.3       # a side plane's vertex joins if n . n_floor is above this
    up_dot: float = 0.9           # the support plane's normal . the cameras' up, at least
    min_share: float = 0.03       # the support plane holds at least this share of the vertices
    min_island: int = 100         # joined vertices not connected to the plane stay out, unless
    #                               this many (group_planes: GroupingParams.min_plane_vertices)


def camera_up(poses: np.ndarray) -> np.ndarray | None:
    """Unit mean up direction of OpenCV cameras (camera-to-world ``poses`` (K,4,4)): minus their
    y axes; None when the cameras disagree too much to give one."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    if len(poses) == 0:
        return None
    up = -poses[:, :3, 1].mean(axis=0)
    norm = float(np.linalg.norm(up))
    return up / norm if norm > 0.5 else None


def support_plane(labels: np.ndarray, points: np.ndarray, normals: np.ndarray,
                  poses: np.ndarray, params: SupportParams | None = None
                  ) -> tuple[int, np.ndarray, float] | None:
    """``(label, unit normal, offset)`` of the support plane (module doc), or None if no plane
    qualifies."""
    params = params or SupportParams()
    labels = np.asarray(labels, dtype=np.int64)
    num = int(labels.max()) + 1 if len(labels) else 0
    up = camera_up(poses)
    if num == 0 or up is None:
        return None
    plane_n, offsets = fit_planes(points, normals, labels, num)
    counts = np.bincount(labels[labels >= 0], minlength=num)
    centres = np.asarray(poses, dtype=np.float64)[:, :3, 3]
    above = np.median(centres @ plane_n.T + offsets[None, :], axis=0) > 0
    ok = (plane_n @ up > params.up_dot) & above & (counts >= params.min_share * len(labels))
    if not ok.any():
        return None
    height = -offsets / np.maximum(plane_n @ up, 1e-9)  # along up, for a plane facing up
    k = int(np.argmin(np.where(ok, height, np.inf)))
    return k, plane_n[k], float(offsets[k])


def join_support_plane(labels, points, normals, poses: np.ndarray,
                       params: SupportParams | None = None, edges=None) -> np.ndarray:
    """Labels (V,) int64 with the vertices that lie on the support plane given to it (module
    doc); unchanged when there is no support plane. ``poses`` (K,4,4) camera-to-world. With mesh
    ``edges`` (E,2), a vertex joins only where the plane's vertices, old and joined, connect it
    over mesh edges to a vertex the plane already had, or where its connected part holds
    ``min_island`` vertices (a floor patch behind furniture, as big as a plane of its own): no
    islands of a few faces along the walls."""
    params = params or SupportParams()
    labels = np.asarray(labels, dtype=np.int64).copy()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    found = support_plane(labels, pts, nrm, poses, params)
    if found is None:
        return labels
    k, n_f, d_f = found
    num = int(labels.max()) + 1
    plane_n, _ = fit_planes(pts, nrm, labels, num)
    near = np.abs(pts @ n_f + d_f) < params.distance
    up = nrm @ n_f
    free = (labels < 0) & near & (up > params.unlabelled_dot)
    side = np.abs(plane_n @ n_f) < params.parallel_dot
    corner = ((labels >= 0) & (labels != k) & side[np.maximum(labels, 0)] & near
              & (up > params.corner_dot))
    joined = free | corner
    if edges is not None:
        joined &= _reaches(labels == k, (labels == k) | joined, edges, params.min_island)
    labels[joined] = k
    return labels


def _reaches(seed: np.ndarray, allowed: np.ndarray, edges, min_size: int) -> np.ndarray:
    """(V,) bool: vertices of ``allowed`` connected to a ``seed`` vertex, or in a connected part of
    at least ``min_size`` vertices, over mesh edges whose two ends are both ``allowed``."""
    if not allowed.any():
        return allowed
    comp = split_connected_components(np.where(allowed, 0, -1), edges)
    hit = np.zeros(int(comp.max()) + 1, dtype=bool)
    hit[comp[seed & allowed]] = True
    hit |= np.bincount(comp[allowed], minlength=len(hit)) >= min_size
    return allowed & hit[np.maximum(comp, 0)]
