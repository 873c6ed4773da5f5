"""Grouping on meshes fused from noisy depth (#22): islands a hole in the mesh cuts off a plane
rejoin it (core/planes/occlusion.py, rejoin_fragments), rough parts of one plane pass the
occlusion join's offset test that widens with their spread, and a strip of wall the colour split
cuts off a door's plane joins the wall's other part (core/planes/appearance.py).

The depth maps are ray-cast from the analytic scenes of test_occlusion_join; the meshes are
grids at 4.5 cm spacing, as fused at 4 cm voxels.
"""

from __future__ import annotations

import numpy as np

from core.fusion.meshing import mesh_edges
from core.planes.appearance import ColorJoinParams, ColorParams, ColorSplitParams, apply_colors
from core.planes.grouping import GroupingParams, group_planes, split_connected_components
from core.planes.occlusion import JoinParams, join_occluded_parts, rejoin_fragments
from tests.core.test_occlusion_join import BED, EYES, FLOOR_PARTS, parts_mesh, render


def test_an_island_behind_a_hole_rejoins_its_plane_unless_its_gap_was_seen_empty():
    """A floor with a 9 cm hole around a 5 x 5-vertex island (a dropout hole in a noisy mesh):
    the island joins the floor. A small top 9 cm beside a table of its height, with the floor
    seen through the gap between them, stays apart; so does an island 30 cm away."""
    views = render([], EYES)
    pts, faces, nrm, part = parts_mesh([(0.0, 1.8, 0.0, 3.0, 0.0), (1.89, 2.07, 1.0, 1.18, 0.0)])
    edges = mesh_edges(faces)
    planes = np.zeros(len(pts), np.int64)  # one RANSAC plane
    parts = split_connected_components(planes, edges)
    assert len(np.unique(parts)) == 2
    out = rejoin_fragments(parts, planes, pts, views, 100, 0.12)
    assert len(np.unique(out)) == 1
    assert len(np.unique(rejoin_fragments(parts, planes, pts, views, 100, 0.05))) == 2
    # the same layout as table tops 0.7 m up, the floor seen through the gap
    tables = render([((0.0, 0.0, 0.0), (1.8, 3.0, 0.7)), ((1.89, 1.0, 0.0), (2.07, 1.18, 0.7))],
                    EYES)
    tops = pts + np.array([0.0, 0.0, 0.7])
    assert len(np.unique(rejoin_fragments(parts, planes, tops, tables, 100, 0.12))) == 2
    # the whole grouping: without the step the island is dropped as a small plane
    params = GroupingParams(seed=0)
    off = group_planes(pts, nrm, edges, "geometry", params=params, views=views,
                       join=JoinParams())
    on = group_planes(pts, nrm, edges, "geometry", params=params, views=views,
                      join=JoinParams(fragment_gap=0.12))
    island = part == 1
    assert (off[island] == -1).all() and (off[~island] >= 0).all()
    assert len(np.unique(on)) == 1 and on[0] >= 0


def test_a_crumb_of_a_few_vertices_stays_out():
    """A 2 x 2-vertex crumb 9 cm from the floor (a fused speck along a wall's foot) does not
    join it at the grouping's default: Blender's Split would make it a plane object of its own.
    A 5 x 5-vertex island at the same gap does."""
    views = render([], EYES)
    for size, joins in ((0.045, False), (0.18, True)):
        pts, faces, nrm, part = parts_mesh([(0.0, 1.8, 0.0, 3.0, 0.0),
                                            (1.89, 1.89 + size, 1.0, 1.0 + size, 0.0)])
        assert (part == 1).sum() == (4 if size < 0.1 else 25)
        edges = mesh_edges(faces)
        labels = group_planes(pts, nrm, edges, "geometry", params=GroupingParams(seed=0),
                              views=views, join=JoinParams(fragment_gap=0.12))
        assert (labels[part == 1] == labels[0]).all() == joins
        assert (labels[part == 0] == labels[0]).all()


def test_rough_parts_behind_a_bed_join_when_the_offset_test_widens_with_their_spread():
    """Floor parts either side of a bed, 4.5 cm apart in height: smooth, they stay apart at any
    spread factor (a step, as exact depth would show it); with +-1.5 cm of noise each (a mesh
    fused from noisy far depth) they join only when the offset test widens with the spread."""
    views = render([BED], EYES)
    pts, _, nrm, part = parts_mesh([FLOOR_PARTS[0], FLOOR_PARTS[1][:4] + (0.045,)])
    widened = JoinParams(offset_spread=1.0)
    assert len(np.unique(join_occluded_parts(part, pts, nrm, views, params=widened))) == 2
    rough = pts.copy()
    rough[:, 2] += np.random.default_rng(0).normal(0.0, 0.015, len(pts))
    assert len(np.unique(join_occluded_parts(part, rough, nrm, views, params=JoinParams()))) == 2
    assert len(np.unique(join_occluded_parts(part, rough, nrm, views, params=widened))) == 1


def test_a_strip_the_colour_split_cuts_off_joins_the_touching_plane_of_its_colour():
    """One plane holds a blue panel (1 m) and a 0.5 m strip of the wood floor beside it (RANSAC
    took both); the rest of the floor, of the strip's colour, touches the strip. The split sets
    the strip apart from the panel; with ``after_split`` the strip then joins the floor, without
    it the strip is left a third plane."""
    from tests.meshes import grid

    pts, faces = grid((0.0, 0.0, 0.0), (3.0, 0, 0), (0, 1.5, 0), 67, 34)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    edges = mesh_edges(faces)
    rng = np.random.default_rng(0)
    wood, blue = np.array([55.0, 12.0, 25.0]), np.array([35.0, 10.0, -45.0])
    panel = pts[:, 0] < 1.0
    lab = np.where(panel[:, None], blue, wood) + rng.normal(0, 1.5, (len(pts), 3))
    labels = np.where(pts[:, 0] < 1.5, 0, 1)
    seen = np.full(len(pts), 3)
    for after, planes in ((True, 2), (False, 3)):
        params = ColorParams(ColorSplitParams(), ColorJoinParams(after_split=after))
        out = apply_colors(labels, pts, nrm, edges, lab.astype(np.float32), seen, params,
                           joins=False)
        assert len(np.unique(out)) == planes
        assert len(np.unique(out[panel])) == 1 and not np.isin(out[~panel], out[panel]).any()
        if after:
            assert len(np.unique(out[~panel])) == 1
