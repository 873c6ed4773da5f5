"""Gap closing (core/polygons/gaps.py) on the box room's polygons from the real stages, and on
hand-made polygons for the rules about which vertices move."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from core.polygons.gaps import close_gaps, plane_intersection
from core.polygons.loops import loops_are_simple
from core.polygons.outline import PlanePolygon
from tests.box_room import PLANES
from tests.core.test_plane_polygons import box_room_planar, polygons_of

NAMES = list(PLANES)


@functools.lru_cache(maxsize=1)
def room_polygons() -> dict[str, PlanePolygon]:
    planar = box_room_planar()
    out = {}
    for k, name in enumerate(NAMES):
        if planar.areas[k] > 0:
            (out[name],) = polygons_of(planar, k)
    return out


def on_line(poly: PlanePolygon, p0, t, tol=1e-6) -> np.ndarray:
    """Positions along the line of the polygon's outer vertices lying on it."""
    r = poly.outer - p0
    s = r @ t
    dist = np.linalg.norm(r - s[:, None] * t, axis=1)
    return s[dist < tol]


def shared_stretch(a: PlanePolygon, b: PlanePolygon):
    p0, t = plane_intersection(a.normal, a.offset, b.normal, b.offset)
    return on_line(a, p0, t), on_line(b, p0, t)


def gap(a: PlanePolygon, b: PlanePolygon) -> float:
    """Distance from the intersection line to the nearer polygon's nearest vertex, the worse
    of the two polygons."""
    p0, t = plane_intersection(a.normal, a.offset, b.normal, b.offset)
    dist = []
    for poly in (a, b):
        r = poly.outer - p0
        dist.append(np.linalg.norm(r - (r @ t)[:, None] * t, axis=1).min())
    return max(dist)


WALLS = ["wall_x0", "wall_x4", "wall_y0", "wall_y3"]


@pytest.fixture(scope="module")
def closed():
    before = room_polygons()
    after = dict(zip(before, close_gaps(list(before.values()))))
    return before, after


def test_box_room_gaps_before(closed):
    before, _ = closed
    for wall in WALLS:
        assert gap(before[wall], before["floor"]) > 0.02  # planarization's gap: a few cm


@pytest.mark.parametrize("wall", WALLS)
def test_wall_and_floor_share_an_edge(closed, wall):
    _, after = closed
    s_wall, s_floor = shared_stretch(after[wall], after["floor"])
    assert len(s_wall) >= 2 and len(s_floor) >= 2
    # the same segment of the line: from room corner to room corner, to 1e-6 m
    assert s_wall.min() == pytest.approx(s_floor.min(), abs=1e-6)
    assert s_wall.max() == pytest.approx(s_floor.max(), abs=1e-6)
    assert s_wall.max() - s_wall.min() > 2.5  # the walls are 3 and 4 m long


@pytest.mark.parametrize("a, b", [("wall_x0", "wall_y0"), ("wall_y0", "wall_x4"),
                                  ("wall_x4", "wall_y3"), ("wall_y3", "wall_x0")])
def test_walls_meet_in_a_corner_edge(closed, a, b):
    _, after = closed
    s_a, s_b = shared_stretch(after[a], after[b])
    # both run along the corner line from the floor up to their own tops (the ceiling is not
    # seen), and both walls and the floor have a vertex at the three planes' common point
    assert min(np.ptp(s_a), np.ptp(s_b)) > 1.0
    planes = [after[name] for name in (a, b, "floor")]
    corner = np.linalg.solve([p.normal for p in planes], [-p.offset for p in planes])
    for poly in planes:
        assert np.linalg.norm(poly.outer - corner, axis=1).min() < 1e-6


def test_closed_polygons_stay_on_their_planes_and_simple(closed):
    before, after = closed
    for name, poly in after.items():
        for loop in [poly.outer, *poly.holes]:
            assert np.abs(loop @ poly.normal + poly.offset).max() < 1e-9
        assert loops_are_simple(poly.loops_2d())
        assert poly.area() >= before[name].area() * 0.99  # gaps filled, nothing cut away
    np.testing.assert_array_equal(after["table_top"].outer, before["table_top"].outer)


def rect(origin, e1, e2) -> PlanePolygon:
    """A counter-clockwise rectangle seen from e1 x e2."""
    o, e1, e2 = (np.asarray(a, float) for a in (origin, e1, e2))
    n = np.cross(e1, e2)
    n /= np.linalg.norm(n)
    return PlanePolygon(normal=n, offset=float(-n @ o),
                        outer=np.array([o, o + e1, o + e1 + e2, o + e2]), holes=[])


def test_side_edges_do_not_collapse_onto_the_line():
    floor = rect((0, 0, 0), (2, 0, 0), (0, 2, 0))
    wall = rect((0.3, 0, 0.06), (1, 0, 0), (0, 0, 1))  # y = 0 facing -y, 6 cm above the floor
    wall.outer = wall.outer[[0, 1, 2, 3]]
    extra = np.array([[0.3, 0, 0.12]])  # a vertex on the wall's left side, 12 cm up
    wall.outer = np.concatenate([wall.outer, extra])
    floor2, wall2 = close_gaps([floor, wall])
    np.testing.assert_allclose(wall2.outer[:2, 2], 0, atol=1e-12)  # the bottom edge moved down
    np.testing.assert_allclose(wall2.outer[4], extra[0])  # the side vertex stayed
    # the floor's edge at y = 0 was on the line already (the wall's plane is y = 0)
    np.testing.assert_allclose(floor2.outer, floor.outer, atol=1e-12)


def test_a_jagged_border_folded_onto_the_line_stays_simple():
    """Bottom vertices whose projections on the floor line double back (0.6 then 0.5): only
    the run's ends are kept, so the wall does not overlap itself along the line."""
    floor = rect((-0.5, 0, 0), (2, 0, 0), (0, 2, 0))
    xz = np.array([[0, 0.05], [0.6, 0.03], [0.5, 0.06], [1, 0.04], [1, 1], [0, 1]])
    wall = PlanePolygon(normal=np.array([0, -1.0, 0]), offset=0.0,
                        outer=np.stack([xz[:, 0], np.zeros(6), xz[:, 1]], axis=1), holes=[])
    _, closed = close_gaps([floor, wall])
    np.testing.assert_allclose(closed.outer, [[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]],
                               atol=1e-12)


def test_a_narrow_shelf_grows_to_the_wall_and_does_not_collapse():
    """A 10 cm deep shelf 3 cm from a low wall: both its long edges lie within max_gap of the
    line, but only the back one may move (the front one would cut through the shelf)."""
    wall = rect((0, 0, 0), (1, 0, 0), (0, 0, 1.04))  # y = 0, top edge 4 cm above the shelf
    shelf = rect((0, 0.03, 1.0), (1, 0, 0), (0, 0.1, 0))
    new_wall, new_shelf = close_gaps([wall, shelf])
    np.testing.assert_allclose(new_shelf.outer[:, 1], [0, 0, 0.13, 0.13], atol=1e-12)
    np.testing.assert_allclose(new_wall.outer[2:, 2], 1.0, atol=1e-12)


def test_parallel_far_and_shallow_planes_are_left_alone():
    floor = rect((0, 0, 0), (2, 0, 0), (0, 2, 0))
    shelf = rect((0, 0, 0.05), (1, 0, 0), (0, 1, 0))  # parallel, 5 cm above
    far_wall = rect((0, 3, 0.3), (1, 0, 0), (0, 0, 1))  # 1 m beyond the floor's edge
    ramp = rect((2.05, 0, 0.0), (1, 0, 0.3), (0, 1, 0))  # 17 degrees to the floor
    polys = [floor, shelf, far_wall, ramp]
    for a, b in zip(polys, close_gaps(polys)):
        np.testing.assert_array_equal(a.outer, b.outer)


def test_corner_of_three_planes():
    floor = rect((0.05, 0.05, 0), (2, 0, 0), (0, 2, 0))
    wall_y = rect((0.04, 0, 0.05), (2, 0, 0), (0, 0, 2))  # y = 0
    wall_x = rect((0, 2.0, 0.05), (0, -1.96, 0), (0, 0, 2))  # x = 0, facing +x
    f, wy, wx = close_gaps([floor, wall_y, wall_x])
    for poly in (f, wy, wx):
        assert np.linalg.norm(poly.outer, axis=1).min() < 1e-9  # a vertex at the origin


def test_bad_max_gap():
    with pytest.raises(ValueError, match="max_gap"):
        close_gaps([], max_gap=0)
