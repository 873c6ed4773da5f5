"""Uniform, area-weighted point sampling on triangle meshes, with a plane id per point.

A point's plane id is its triangle's: the id its three vertices share, or -1 when they disagree or
are unlabelled. Points on triangles that join two planes are therefore never attributed to either
(the paper masks them out for the same reason: their label is ambiguous).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class PointSample(NamedTuple):
    points: np.ndarray  # (N, 3) float64
    plane_id: np.ndarray  # (N,) int64, -1 = no plane
    face: np.ndarray  # (N,) int64 index of the triangle each point lies on


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) area of each triangle, in the square of the vertices' unit."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return np.zeros(0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def face_plane_ids(faces: np.ndarray, vertex_plane_id: np.ndarray) -> np.ndarray:
    """(F,) plane id of each triangle: the id shared by its three vertices, else -1."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    ids = np.asarray(vertex_plane_id, dtype=np.int64)[f]
    same = (ids[:, 0] == ids[:, 1]) & (ids[:, 1] == ids[:, 2])
    return np.where(same & (ids[:, 0] >= 0), ids[:, 0], -1)


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator,
                face_ids: np.ndarray | None = None,
                face_mask: np.ndarray | None = None) -> PointSample:
    """``n`` points drawn uniformly over the surface of the triangles (those in ``face_mask``).

    Triangles are chosen with probability proportional to their area, then a point uniformly
    inside the triangle (barycentric coordinates via the square-root trick). ``face_ids`` (F,)
    gives each triangle's plane id (default: all -1). A mesh with no area gives an empty sample.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    ids = np.full(len(f), -1, np.int64) if face_ids is None else np.asarray(face_ids, np.int64)
    areas = triangle_areas(v, f)
    if face_mask is not None:
        areas = np.where(face_mask, areas, 0.0)
    total = areas.sum()
    if n <= 0 or not np.isfinite(total) or total <= 0:
        return PointSample(np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64))
    cdf = np.cumsum(areas)
    chosen = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    chosen = np.minimum(chosen, len(f) - 1)  # guards the r * total == total rounding edge
    s = np.sqrt(rng.random(n))[:, None]
    r = rng.random(n)[:, None]
    a, b, c = v[f[chosen, 0]], v[f[chosen, 1]], v[f[chosen, 2]]
    points = (1.0 - s) * a + s * (1.0 - r) * b + s * r * c
    return PointSample(points, ids[chosen], chosen)
