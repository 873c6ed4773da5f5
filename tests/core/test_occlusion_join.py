"""Joining coplanar parts whose gap an occluder hides (core/planes/occlusion.py).

Two analytic scenes, ray-cast into real depth maps: a floor cut in two by a bed that spans the
room (the parts must become one plane), and two tables of one height with the floor seen between
them (their tops must stay two planes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fusion.meshing import mesh_edges
from core.planes.grouping import GroupingParams, group_planes
from core.planes.occlusion import JoinParams, join_occluded_parts, seen_empty
from tests.box_room import look_at
from tests.meshes import grid

SIZE = (160, 120)
K = np.array([[120.0, 0, 79.5], [0, 120.0, 59.5], [0, 0, 1]])
SPACING = 0.045


@dataclass
class Views:
    depths: np.ndarray
    Ks: np.ndarray
    poses: np.ndarray


def box_hit(o, d, lo, hi) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (np.asarray(lo) - o) / d, (np.asarray(hi) - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def render(boxes, eyes, target=(2.0, 1.5, 0.3)) -> Views:
    """Z-depth of the floor z=0 (over [-1,5] x [-1,4]) and the given boxes, per camera."""
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    depths, poses = [], []
    for eye in eyes:
        pose = look_at(eye, target)
        d = rays @ pose[:3, :3].T
        o = np.broadcast_to(pose[:3, 3], d.shape)
        t = box_hit(o, d, (-1, -1, -1), (5, 4, 0))  # the floor slab
        for lo, hi in boxes:
            t = np.minimum(t, box_hit(o, d, lo, hi))
        depths.append(np.where(np.isfinite(t), t, 0.0).astype(np.float32))
        poses.append(pose)
    return Views(np.stack(depths), np.repeat(K[None], len(eyes), 0), np.stack(poses))


EYES = [(x, y, 1.6) for x in (0.3, 2.0, 3.7) for y in (-0.8, 3.8)]


def patch(x0, x1, y0, y1, z):
    nu = int(round((x1 - x0) / SPACING)) + 1
    nv = int(round((y1 - y0) / SPACING)) + 1
    return grid((x0, y0, z), (x1 - x0, 0, 0), (0, y1 - y0, 0), nu, nv)


def parts_mesh(rects):
    """Flat upward patches (x0, x1, y0, y1, z), one part id each."""
    verts, faces, part, off = [], [], [], 0
    for i, r in enumerate(rects):
        v, f = patch(*r)
        verts.append(v)
        faces.append(f + off)
        part.append(np.full(len(v), i))
        off += len(v)
    v = np.concatenate(verts)
    return v, np.concatenate(faces), np.tile([0.0, 0.0, 1.0], (len(v), 1)), np.concatenate(part)


BED = ((1.6, -0.5, 0.0), (2.4, 3.5, 0.6))
FLOOR_PARTS = [(0.0, 1.55, 0.0, 3.0, 0.0), (2.45, 4.0, 0.0, 3.0, 0.0)]
TABLES = [((0.8, 0.8, 0.0), (1.8, 2.2, 0.7)), ((2.2, 0.8, 0.0), (3.2, 2.2, 0.7))]
TABLE_TOPS = [(0.8, 1.8, 0.8, 2.2, 0.7), (2.2, 3.2, 0.8, 2.2, 0.7)]


def test_floor_parts_behind_a_bed_are_joined():
    views = render([BED], EYES)
    pts, _, nrm, part = parts_mesh(FLOOR_PARTS)
    labels = join_occluded_parts(part, pts, nrm, views)
    assert len(np.unique(labels)) == 1


def test_same_height_tables_with_the_floor_seen_between_stay_apart():
    views = render(TABLES, EYES)
    pts, _, nrm, part = parts_mesh(TABLE_TOPS)
    labels = join_occluded_parts(part, pts, nrm, views)
    assert len(np.unique(labels)) == 2
    # the points of the gap between the tops were seen through, those under the bed were not
    gap = np.stack([np.full(5, 2.0), np.linspace(1.0, 2.0, 5), np.full(5, 0.7)], 1)
    assert seen_empty(gap, views, 0.1).all()
    under_bed = np.stack([np.full(5, 2.0), np.linspace(0.5, 2.5, 5), np.zeros(5)], 1)
    assert not seen_empty(under_bed, render([BED], EYES), 0.1).any()


def test_parts_off_plane_or_far_in_embedding_stay_apart():
    views = render([BED], EYES)
    pts, _, nrm, part = parts_mesh([FLOOR_PARTS[0], FLOOR_PARTS[1][:4] + (0.12,)])
    assert len(np.unique(join_occluded_parts(part, pts, nrm, views))) == 2  # 12 cm step
    pts, _, nrm, part = parts_mesh(FLOOR_PARTS)
    emb = np.where(part[:, None] == 0, 0.0, 1.0) * np.ones((1, 3))
    params = JoinParams(embedding_distance=0.5)
    assert len(np.unique(join_occluded_parts(part, pts, nrm, views, emb, params))) == 2
    assert len(np.unique(join_occluded_parts(part, pts, nrm, views, emb * 0.2, params))) == 1


def test_group_planes_joins_the_floor_only_when_asked():
    views = render([BED], EYES)
    pts, faces, nrm, _ = parts_mesh(FLOOR_PARTS + [(1.6, 2.4, 0.0, 3.0, 0.6)])
    edges = mesh_edges(faces)
    params = GroupingParams(seed=0)
    before = group_planes(pts, nrm, edges, "geometry", params=params)
    after = group_planes(pts, nrm, edges, "geometry", params=params, views=views,
                         join=JoinParams())
    floor = pts[:, 2] < 0.3
    assert len(np.unique(before[floor])) == 2
    assert len(np.unique(after[floor])) == 1
    assert after[floor][0] >= 0
    assert not np.isin(after[~floor], after[floor]).any()  # the bed top stays its own plane
