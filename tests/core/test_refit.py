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


def flush_poster(border_to_wall: bool = True):
    """A 3 x 2 m wall with a flush poster of another colour (CIELAB) whose 10 cm border the
    wall's plane took; 5% of the wall unlabelled (a hole the refit must leave as it is)."""
    m = build_mesh([rect((0, 0, 0), (3, 0, 0), (0, 0, 2), (0, 1, 0))], [0])
    p = m["points"]
    poster = (np.abs(p[:, 0] - 1.5) < 0.4) & (np.abs(p[:, 2] - 1.0) < 0.3)
    rng = np.random.default_rng(0)
    lab = np.where(poster[:, None], [45.0, 40.0, -20.0], [70.0, 2.0, 8.0])
    lab = lab + rng.normal(0, 2.0, lab.shape)
    labels = poster.astype(np.int64)  # 1 = poster, 0 = wall
    border = poster & ((np.abs(p[:, 0] - 1.5) > 0.3) | (np.abs(p[:, 2] - 1.0) > 0.2))
    if border_to_wall:
        labels[border] = 0
    hole = (~poster) & (np.linalg.norm(p[:, [0, 2]] - [0.4, 0.4], axis=1) < 0.25)
    labels[hole] = -1
    return m, lab, labels, poster, border, hole


def test_colour_gives_a_flush_poster_its_border_back():
    m, lab, labels, poster, border, hole = flush_poster()
    params = RefitParams(rounds=4, smoothness=1.0, color_weight=4.0, keep_unlabelled=True)
    seen = np.ones(len(labels), bool)
    out = refit_labels(labels, m["points"], m["normals"], m["edges"], None, params, lab, seen)
    geo = refit_labels(labels, m["points"], m["normals"], m["edges"], None,
                       RefitParams(rounds=4, smoothness=1.0, keep_unlabelled=True))
    assert border.sum() > 30
    assert (out[poster] == 1).mean() > 0.95 and (out[~poster & ~hole] == 0).mean() > 0.99
    assert (geo[border] == 1).mean() < 0.5  # without colour nothing tells them apart
    assert (out[hole] == -1).all() and (out[~hole] >= 0).all()  # only moves between planes


def test_unseen_vertices_get_no_colour_cost():
    m, lab, labels, poster, border, _ = flush_poster()
    params = RefitParams(rounds=4, smoothness=1.0, color_weight=4.0, keep_unlabelled=True)
    seen = ~border  # no keyframe saw the border: its colour says nothing
    out = refit_labels(labels, m["points"], m["normals"], m["edges"], None, params,
                       np.where(seen[:, None], lab, 0.0), seen)
    assert (out[border] == 1).mean() < 0.5


def test_the_colour_step_runs_the_colour_refit_by_default():
    from core.config import ReconstructionConfig
    from core.planes.appearance import apply_colors

    m, lab, labels, poster, border, hole = flush_poster()
    views = np.full(len(labels), 3)
    on = ReconstructionConfig(method="airplanes").color_split_params()
    off = ReconstructionConfig(method="airplanes", color_refit_weight=0).color_split_params()
    assert on.refit is not None and off.refit is None
    for params, fixed in ((on, True), (off, False)):
        params.split = None  # the refit alone: the split would find the poster by itself
        out = apply_colors(labels, m["points"], m["normals"], m["edges"], lab, views, params,
                           joins=False)
        assert ((out[border] == 1).mean() > 0.9) == fixed


def test_a_vertex_its_plane_cannot_hold_stays_in_its_surface():
    """Wall vertices along the crease that label propagation gave to the floor (infeasible
    there: their normals face the room) stay on the floor with ``parallel_dot``, where the
    support plane's rounded-corner rule decides (core/planes/support.py); without it they go to
    the wall."""
    m = floor_and_wall()
    p = m["points"]
    labels = np.where(m["part"] == FLOOR, FLOOR, WALL)
    foot = (m["part"] == WALL) & (p[:, 2] < 0.12) & (p[:, 2] > 0.01)
    labels[foot] = FLOOR
    colors = np.zeros((len(labels), 3))
    base = dict(rounds=4, smoothness=1.0, color_weight=4.0, keep_unlabelled=True)
    free = refit_labels(labels, p, m["normals"], m["edges"], None, RefitParams(**base), colors)
    kept = refit_labels(labels, p, m["normals"], m["edges"], None,
                        RefitParams(**base, parallel_dot=0.9), colors)
    assert foot.sum() > 20
    assert (free[foot] == WALL).mean() > 0.9
    assert (kept[foot] == FLOOR).all()
