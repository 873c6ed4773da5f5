"""The global refit (core/planes/refit.py): relabelling all vertices together by ICM.

Welded triangle meshes with a crease: the band that a greedy plane took from its neighbour goes
back, a plane's own vertices stay, and with embeddings a flush poster gets its border back from
the wall (geometry alone cannot tell the two apart there).
"""

from __future__ import annotations

import numpy as np

from core.planes.grouping import GroupingParams, group_planes
from core.planes.refit import RefitParams, refit_labels
from tests.core.test_grouping import build_mesh, rect

FLOOR, WALL = 0, 1


def floor_and_wall():
    """A 2 x 2 m floor (z = 0, up) welded to a 2 x 1.5 m wall (y = 0, facing +y)."""
    return build_mesh([rect((0, 0, 0), (2, 0, 0), (0, 2, 0), (0, 0, 1)),
                       rect((0, 0, 0), (2, 0, 0), (0, 0, 1.5), (0, 1, 0))], [FLOOR, WALL])


def test_band_taken_across_a_crease_goes_back():
    m = floor_and_wall()
    p = m["points"]
    truth = np.where(m["part"] == FLOOR, FLOOR, WALL)
    greedy = truth.copy()
    band = (m["part"] == FLOOR) & (p[:, 1] < 0.08)  # the wall's plane took floor within r_d
    greedy[band] = WALL
    out = refit_labels(greedy, p, m["normals"], m["edges"])
    interior = np.abs(m["normals"] @ np.array([0.0, 0.0, 1.0])) > 0.95  # not the crease row
    assert band.sum() > 50
    assert (out[band & interior] == FLOOR).all()
    assert (out[~band & interior & (m["part"] == FLOOR)] == FLOOR).all()
    assert (out[(m["part"] == WALL) & (p[:, 2] > 0.1)] == WALL).all()


def test_correct_labels_are_a_fixed_point_and_far_vertices_stay_out():
    m = floor_and_wall()
    p = m["points"].copy()
    truth = np.where(m["part"] == FLOOR, FLOOR, WALL)
    bump = (m["part"] == FLOOR) & (np.linalg.norm(p[:, :2] - [1.0, 1.0], axis=1) < 0.2)
    p[bump, 2] += 0.3  # clutter 30 cm above the floor, never on a plane
    start = np.where(bump, -1, truth)
    out = refit_labels(start, p, m["normals"], m["edges"])
    assert (out[bump] == -1).all()
    moved = out != start
    assert moved.sum() <= (np.abs(p[:, 1]) < 0.05).sum()  # at most the crease row changes


def test_embeddings_give_a_flush_poster_its_border_back():
    wall = rect((0, 0, 0), (3, 0, 0), (0, 0, 2), (0, 1, 0))
    m = build_mesh([wall], [0])
    p = m["points"]
    poster = (np.abs(p[:, 0] - 1.5) < 0.4) & (np.abs(p[:, 2] - 1.0) < 0.3)
    emb = np.where(poster[:, None], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    emb = emb + np.random.default_rng(0).normal(0, 0.05, emb.shape)
    greedy = poster.astype(np.int64)  # 1 = poster, 0 = wall
    border = poster & ((np.abs(p[:, 0] - 1.5) > 0.3) | (np.abs(p[:, 2] - 1.0) > 0.2))
    greedy[border] = 0  # the wall took the poster's border
    geo = refit_labels(greedy, p, m["normals"], m["edges"])
    emb_out = refit_labels(greedy, p, m["normals"], m["edges"], emb)
    assert border.sum() > 30
    assert (emb_out[poster] == 1).mean() > 0.95 and (emb_out[~poster] == 0).mean() > 0.99
    assert (geo[border] == 1).mean() < 0.5  # without embeddings nothing tells them apart


def test_group_planes_runs_the_refit():
    m = floor_and_wall()
    off = group_planes(m["points"], m["normals"], m["edges"], params=GroupingParams())
    on = group_planes(m["points"], m["normals"], m["edges"],
                      params=GroupingParams(refit_rounds=4))
    assert off.max() == on.max() == 1
    for labels in (off, on):
        for part in (FLOOR, WALL):
            assert np.bincount(labels[(m["part"] == part) & (labels >= 0)]).max() > 0.9 * (
                m["part"] == part).sum()


def test_no_rounds_changes_nothing():
    m = floor_and_wall()
    start = np.where(m["part"] == FLOOR, FLOOR, -1)
    out = refit_labels(start, m["points"], m["normals"], m["edges"], params=RefitParams(rounds=0))
    assert (out == start).all()
