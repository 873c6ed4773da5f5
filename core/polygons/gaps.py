"""Closing the gaps between neighbouring plane polygons (docs/METHOD.md, Polygons).

Planarization removes the faces that span two planes (core/planes/planarize.py), so a wall stops a
few centimetres above the floor and short of the next wall. :func:`close_gaps` extends neighbouring
polygons to their planes' intersection lines:

- two polygons are neighbours when their planes meet at ``min_angle_deg`` or more and both
  have vertices within ``max_gap`` of the intersection line, over overlapping stretches of it;
- a polygon's vertex moves onto a neighbour's line when one of its edges runs along that line
  (within 45 degrees) with both ends within ``max_gap`` of it and inside the neighbour's
  stretch of the line (grown by ``max_gap``); an edge across the line is left alone, so a
  wall's side edge does not collapse onto the floor;
- a moving vertex that is also within ``max_gap`` of a second, non-parallel line goes to the
  common point of the three planes (a room corner: two walls and the floor).

Lines are computed once per pair, so both polygons land on the same line to rounding error.
A vertex moves within its own plane (the line lies on it). A polygon that would become
degenerate or self-intersecting is returned unchanged. NUMPY ONLY (runs inside Blender);
loops run over polygons, their loops and their neighbour lines, never over vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .loops import loops_are_simple
from .outline import PlanePolygon, plane_basis

_EDGE_ALONG_COS = np.cos(np.radians(45.0))
# Fraction of max_gap by which an edge beyond a line (the line on its inner side) is trimmed.
_OVERSHOOT = 1 / 3
# A snap that would shrink a polygon below this fraction of its area is refused.
_MIN_AREA_KEPT = 0.9


@dataclass
class _Line:
    """The intersection line of polygon ``i``'s plane with neighbour ``j``'s: ``p0 + s t``, and
    the stretch ``[lo, hi]`` of it that ``j``'s vertices near it cover."""

    j: int
    p0: np.ndarray
    t: np.ndarray
    lo: float
    hi: float


def close_gaps(polygons: list[PlanePolygon], max_gap: float = 0.15,
               min_angle_deg: float = 30.0) -> list[PlanePolygon]:
    """New polygons with the gaps between neighbouring planes closed (see the module doc);
    same order, planes and orientation as ``polygons``."""
    if not max_gap > 0:
        raise ValueError(f"max_gap must be > 0 m, got {max_gap}")
    lines = neighbour_lines(polygons, max_gap, min_angle_deg)
    cos_parallel = np.cos(np.radians(min_angle_deg))
    return [_snap_polygon(p, lines[i], polygons, max_gap, cos_parallel)
            for i, p in enumerate(polygons)]


def plane_intersection(n1: np.ndarray, d1: float, n2: np.ndarray, d2: float
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Line ``p0 + s t`` where ``n1 . x + d1 = 0`` meets ``n2 . x + d2 = 0``; ``p0`` is its point
    nearest the origin. The planes must not be parallel."""
    t = np.cross(n1, n2)
    t /= np.linalg.norm(t)
    a = np.stack([n1, n2, t])
    return np.linalg.solve(a, np.array([-d1, -d2, 0.0])), t


def neighbour_lines(polygons: list[PlanePolygon], max_gap: float, min_angle_deg: float
                    ) -> list[list[_Line]]:
    """Per polygon, the intersection lines with its neighbours (see the module doc)."""
    verts = [np.concatenate([p.outer, *p.holes]) for p in polygons]
    lo = np.array([v.min(axis=0) for v in verts]).reshape(-1, 3)
    hi = np.array([v.max(axis=0) for v in verts]).reshape(-1, 3)
    normals = np.array([p.normal for p in polygons], dtype=np.float64).reshape(-1, 3)
    close = np.all((lo[:, None] <= hi[None] + max_gap) & (lo[None] <= hi[:, None] + max_gap),
                   axis=2)
    angled = np.abs(normals @ normals.T) <= np.cos(np.radians(min_angle_deg))
    lines: list[list[_Line]] = [[] for _ in polygons]
    for i, j in zip(*np.nonzero(np.triu(close & angled, k=1))):
        pi, pj = polygons[i], polygons[j]
        p0, t = plane_intersection(pi.normal, pi.offset, pj.normal, pj.offset)
        si, sj = _near_stretch(verts[i], p0, t, max_gap), _near_stretch(verts[j], p0, t, max_gap)
        if si is None or sj is None or si[0] > sj[1] + max_gap or sj[0] > si[1] + max_gap:
            continue
        lines[i].append(_Line(int(j), p0, t, *sj))
        lines[j].append(_Line(int(i), p0, t, *si))
    return lines


def _near_stretch(v: np.ndarray, p0: np.ndarray, t: np.ndarray, max_gap: float):
    """``(min s, max s)`` of the vertices within ``max_gap`` of the line, or None."""
    s, dist = _line_coords(v, p0, t)
    near = dist <= max_gap
    return (float(s[near].min()), float(s[near].max())) if near.any() else None


def _line_coords(v: np.ndarray, p0: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position ``s`` along the line and distance from it of points ``v`` (K,3)."""
    r = v - p0
    s = r @ t
    return s, np.linalg.norm(r - s[:, None] * t, axis=1)


def _snap_polygon(poly: PlanePolygon, lines: list[_Line], polygons: list[PlanePolygon],
                  max_gap: float, cos_parallel: float) -> PlanePolygon:
    """``poly`` moved onto all its lines if it stays simple; else onto the largest set of them,
    taken greedily nearest first, that keeps it simple."""
    if not lines:
        return poly
    lines = _merge_same_lines(lines)
    snapped = _snapped(poly, lines, polygons, max_gap, cos_parallel)
    if snapped is not None or len(lines) < 2:
        return snapped or poly
    chosen: list[_Line] = []
    best = poly
    for line in sorted(lines, key=lambda ln: _gap_to(poly, ln)):
        trial = _snapped(poly, chosen + [line], polygons, max_gap, cos_parallel)
        if trial is not None:
            chosen.append(line)
            best = trial
    return best


def _snapped(poly, lines, polygons, max_gap, cos_parallel) -> PlanePolygon | None:
    loops = [_snap_loop(loop, poly, lines, polygons, max_gap, cos_parallel)
             for loop in [poly.outer, *poly.holes]]
    if any(loop is None for loop in loops):
        return None
    u, v = plane_basis(poly.normal)
    if not loops_are_simple([np.stack([x @ u, x @ v], axis=1) for x in loops]):
        return None
    out = PlanePolygon(normal=poly.normal, offset=poly.offset, outer=loops[0], holes=loops[1:])
    return out if out.area() >= _MIN_AREA_KEPT * poly.area() else None


def _merge_same_lines(lines: list[_Line]) -> list[_Line]:
    """One line per neighbouring plane (a plane of several polygons gives the same line for
    each), covering the union of their stretches."""
    merged: dict[tuple, _Line] = {}
    for ln in lines:
        key = (*ln.p0.tolist(), *ln.t.tolist())
        if key in merged:
            m = merged[key]
            merged[key] = _Line(m.j, m.p0, m.t, min(m.lo, ln.lo), max(m.hi, ln.hi))
        else:
            merged[key] = ln
    return list(merged.values())


def _gap_to(poly: PlanePolygon, line: _Line) -> float:
    return float(_line_coords(poly.outer, line.p0, line.t)[1].min())


def _snap_loop(loop: np.ndarray, poly: PlanePolygon, lines: list[_Line],
               polygons: list[PlanePolygon], max_gap: float, cos_parallel: float):
    """The loop with its vertices moved onto the lines (None if it degenerates)."""
    n_lines = len(lines)
    dist = np.empty((len(loop), n_lines))
    along = np.zeros((len(loop), n_lines), dtype=bool)  # moved by an edge along the line
    edge = np.roll(loop, -1, axis=0) - loop
    edge_dir = edge / np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-300)
    material = np.cross(poly.normal, edge_dir)  # the polygon lies left of each directed edge
    mid = loop + edge / 2
    for k, line in enumerate(lines):
        s, dist[:, k] = _line_coords(loop, line.p0, line.t)
        near = (dist[:, k] <= max_gap) & (s >= line.lo - max_gap) & (s <= line.hi + max_gap)
        # An edge with the line on its material side would move inward, shrinking the polygon:
        # only a small overshoot (a floor reaching under a wall) is trimmed that way.
        foot = line.p0 + ((mid - line.p0) @ line.t)[:, None] * line.t
        inward = np.einsum("ij,ij->i", foot - mid, material) > 0
        shallow = np.maximum(dist[:, k], np.roll(dist[:, k], -1)) <= max_gap * _OVERSHOOT
        on_edge = (near & np.roll(near, -1) & (np.abs(edge_dir @ line.t) >= _EDGE_ALONG_COS)
                   & (~inward | shallow))
        along[:, k] = on_edge | np.roll(on_edge, 1)
        dist[~near, k] = np.inf
    moved = along.any(axis=1)
    first = np.argmin(np.where(along, dist, np.inf), axis=1)
    t = np.array([line.t for line in lines])
    parallel = np.abs(t @ t.T) > cos_parallel  # includes each line with itself
    second_d = np.where(parallel[first], np.inf, dist)
    second = np.argmin(second_d, axis=1)
    corner = moved & np.isfinite(second_d[np.arange(len(loop)), second])

    out = loop.copy()
    p0 = np.array([line.p0 for line in lines])
    r = loop - p0[first]
    on_line = p0[first] + np.einsum("ij,ij->i", r, t[first])[:, None] * t[first]
    out[moved] = on_line[moved]
    if corner.any():
        j = np.array([line.j for line in lines])
        out[corner] = _corner_points(poly, j[first[corner]], j[second[corner]], polygons)
    out -= (out @ poly.normal + poly.offset)[:, None] * poly.normal  # exactly on its plane
    # Inside a run of vertices on one line only the run's ends matter; the others, moved onto
    # the line from a jagged border, could double back along it.
    def lies_on(idx: np.ndarray, k: np.ndarray) -> np.ndarray:
        return (moved[idx] & (first[idx] == k)) | (corner[idx] & (second[idx] == k))
    idx = np.arange(len(loop))
    inner = moved & ~corner & lies_on(np.roll(idx, 1), first) & lies_on(np.roll(idx, -1), first)
    out = out[~inner]
    keep = np.linalg.norm(out - np.roll(out, 1, axis=0), axis=1) > 1e-9
    out = out[keep]
    return out if len(out) >= 3 else None


def _corner_points(poly: PlanePolygon, j1: np.ndarray, j2: np.ndarray,
                   polygons: list[PlanePolygon]) -> np.ndarray:
    """Common points (K,3) of ``poly``'s plane and those of polygons ``j1[k]``, ``j2[k]``."""
    normals = np.array([p.normal for p in polygons], dtype=np.float64)
    offsets = np.array([p.offset for p in polygons], dtype=np.float64)
    n = np.stack([np.broadcast_to(poly.normal, (len(j1), 3)), normals[j1], normals[j2]], axis=1)
    d = np.stack([np.full(len(j1), poly.offset), offsets[j1], offsets[j2]], axis=1)
    return np.linalg.solve(n, -d[..., None])[..., 0]
