"""Plane polygons (core/polygons/outline.py) on planes fused, meshed and planarized by the real
stages: the box room (tests/box_room.py), a wall with a window and an L-shaped floor."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from core.fusion.meshing import extract_mesh
from core.fusion.tsdf import TSDFParams, fuse_tsdf
from core.planes.planarize import planarize
from core.polygons.loops import loops_are_simple, point_in_loop, signed_area
from core.polygons.outline import PlanePolygon, fit_plane, mesh_polygons, plane_basis
from tests.box_room import PLANES, TABLE_MAX, TABLE_MIN, K, camera_path, look_at, render_depth
from tests.meshes import grid


def label_by_planes(vertices, normals, planes, within=0.06, masks=None) -> np.ndarray:
    """Each vertex's nearest plane among ``planes`` [(normal, d)] within ``within`` metres whose
    normal agrees with its own (and, per plane, inside ``masks[k](vertices)``); -1 for none."""
    ns = np.array([p[0] for p in planes], float)
    ds = np.array([p[1] for p in planes], float)
    dist = np.abs(vertices @ ns.T + ds)
    dist[normals @ ns.T < 0.8] = np.inf
    for k, mask in (masks or {}).items():
        dist[~mask(vertices), k] = np.inf
    return np.where(dist.min(axis=1) < within, dist.argmin(axis=1), -1)


def planar_mesh(depths, Ks, poses, planes, masks=None):
    """TSDF (4 cm) -> marching cubes -> labels from the known planes -> planarize."""
    vol = fuse_tsdf(np.asarray(depths, np.float32), np.asarray(Ks), np.asarray(poses),
                    TSDFParams(voxel_size=0.04, max_depth=5.0), device="cpu")
    mesh = extract_mesh(vol)
    labels = label_by_planes(mesh.vertices, mesh.normals, planes, masks=masks)
    return planarize(mesh.vertices, mesh.faces, mesh.normals, labels)


@functools.lru_cache(maxsize=1)
def box_room_planar():
    """The box room through fusion, meshing and planarization; plane ids follow PLANES."""
    poses = camera_path(24)
    depths = np.stack([render_depth(p) for p in poses])
    depths = np.where(np.isfinite(depths), depths, 0)
    on_table = lambda v: np.all((v[:, :2] > TABLE_MIN[:2] - 0.02)  # noqa: E731
                                & (v[:, :2] < TABLE_MAX[:2] + 0.02), axis=1)
    names = list(PLANES)
    masks = {names.index("table_top"): on_table,
             names.index("floor"): lambda v: ~on_table(v)}
    return planar_mesh(depths, [K] * len(poses), poses, list(PLANES.values()), masks)


def plane_patch(normal, d, inside, targets, eyes):
    """One plane seen by cameras at ``eyes`` looking at ``targets``; pixels whose hit point is
    not ``inside(points)`` have no depth (so no surface is fused there)."""
    n = np.asarray(normal, float)
    depths, poses = [], []
    u, v = np.meshgrid(np.arange(160), np.arange(120))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    for eye, target in zip(eyes, targets):
        pose = look_at(np.asarray(eye, float), np.asarray(target, float))
        dirs = rays @ pose[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(pose[:3, 3] @ n + d) / (dirs @ n)
        hit = pose[:3, 3] + t[..., None] * dirs
        ok = (t > 0) & inside(hit.reshape(-1, 3)).reshape(t.shape)
        depths.append(np.where(ok, t, 0.0))
        poses.append(pose)
    return planar_mesh(depths, [K] * len(poses), poses, [(n, d)])


@functools.lru_cache(maxsize=1)
def window_wall():
    """Wall x = 0 (facing +x), 3 m wide (y) by 2.5 m high, with a 1 x 0.8 m window at
    y 1..2, z 1..1.8."""
    def inside(p):
        wall = (p[:, 1] > 0) & (p[:, 1] < 3) & (p[:, 2] > 0) & (p[:, 2] < 2.5)
        window = (p[:, 1] > 1) & (p[:, 1] < 2) & (p[:, 2] > 1) & (p[:, 2] < 1.8)
        return wall & ~window
    targets = [(0, y, z) for y in (0.6, 1.5, 2.4) for z in (0.6, 1.9)]
    eyes = [(2.2, 1.5 + 0.3 * (y - 1.5), 1.3) for y, _ in [(t[1], t[2]) for t in targets]]
    return plane_patch((1, 0, 0), 0.0, inside, targets, eyes)


@functools.lru_cache(maxsize=1)
def l_floor():
    """Floor z = 0: an L of [0,3] x [0,1] and [0,1] x [0,3]."""
    def inside(p):
        return (((p[:, 0] > 0) & (p[:, 0] < 3) & (p[:, 1] > 0) & (p[:, 1] < 1))
                | ((p[:, 0] > 0) & (p[:, 0] < 1) & (p[:, 1] > 0) & (p[:, 1] < 3)))
    targets = [(0.5, 0.5, 0), (2.3, 0.5, 0), (0.5, 2.3, 0), (1.4, 0.5, 0), (0.5, 1.4, 0)]
    eyes = [(x + 0.3, y + 0.3, 2.2) for x, y, _ in targets]
    return plane_patch((0, 0, 1), 0.0, inside, targets, eyes)


def plane_faces(planar, k):
    return planar.faces[planar.plane_id[planar.faces[:, 0]] == k]


def boundary_vertex_count(faces) -> int:
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    edges, count = np.unique(e, axis=0, return_counts=True)
    return len(np.unique(edges[count == 1]))


def polygons_of(planar, k, **kw) -> list[PlanePolygon]:
    return mesh_polygons(planar.vertices, plane_faces(planar, k), planar.normals[k],
                         planar.offsets[k], **kw)


def check_polygons(polys, planar, k, max_vertex_fraction=0.1):
    """The spec: area within 1% of the planarized mesh's, far fewer vertices than its boundary,
    vertices on the plane, outer loops counter-clockwise and holes clockwise, simple."""
    area = sum(p.area() for p in polys)
    assert area == pytest.approx(planar.areas[k], rel=0.01)
    verts = sum(p.vertex_count for p in polys)
    assert verts < max_vertex_fraction * boundary_vertex_count(plane_faces(planar, k))
    n, d = planar.normals[k], planar.offsets[k]
    for p in polys:
        for loop in [p.outer, *p.holes]:
            assert loop.dtype == np.float64 and loop.shape[1] == 3
            assert np.abs(loop @ n + d).max() < 1e-9
        loops = p.loops_2d()
        assert signed_area(loops[0]) > 0 and all(signed_area(h) < 0 for h in loops[1:])
        assert loops_are_simple(loops)


# --- API -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("normal", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (0, -1, 0), (0.3, -0.5, 0.8),
                                    (1e-9, 0, -1)])
def test_plane_basis_is_right_handed_and_orthonormal(normal):
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    u, v = plane_basis(normal)
    np.testing.assert_allclose([u @ u, v @ v, u @ v, u @ n, v @ n], [1, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.cross(u, v), n, atol=1e-12)


def test_plane_basis_of_a_wall_is_horizontal_then_up():
    u, v = plane_basis((1, 0, 0))
    assert abs(u[2]) < 1e-12 and v[2] == pytest.approx(1.0)


def test_fit_plane_recovers_a_noisy_plane_and_follows_the_hint():
    rng = np.random.default_rng(0)
    n_true = np.array([0.36, 0.48, 0.8])
    u, v = plane_basis(n_true)
    ab = rng.uniform(-1, 1, (500, 2))
    pts = 0.7 * n_true + ab[:, :1] * u + ab[:, 1:] * v + rng.normal(0, 1e-3, (500, 1)) * n_true
    n, d = fit_plane(pts, normal_hint=-n_true)
    np.testing.assert_allclose(n, -n_true, atol=1e-3)
    assert d == pytest.approx(0.7, abs=1e-3)
    n2, d2 = fit_plane(pts)
    np.testing.assert_allclose(n2, n_true, atol=1e-3)  # no hint: largest component positive
    assert np.abs(pts @ n2 + d2).max() < 5e-3


@pytest.mark.parametrize("points, match", [
    (np.zeros((2, 3)), "at least 3 points"),
    (np.outer(np.arange(5.0), [1, 2, 3]), "collinear"),
    (np.ones((4, 3)), "collinear or coincident"),
    (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), "NaN"),
])
def test_fit_plane_refuses_degenerate_input(points, match):
    with pytest.raises(ValueError, match=match):
        fit_plane(points)


def test_mesh_polygons_refuses_bad_input():
    v, f = grid((0, 0, 0), (1, 0, 0), (0, 1, 0), 3, 3)
    with pytest.raises(ValueError, match="faces index vertices 0..8"):
        mesh_polygons(v, f + 1, (0, 0, 1), 0.0)
    with pytest.raises(ValueError, match="normal"):
        mesh_polygons(v, f, (0, 0, 0), 0.0)
    with pytest.raises(ValueError, match="tolerance"):
        mesh_polygons(v, f, (0, 0, 1), 0.0, tolerance=0)
    assert mesh_polygons(v, f[:0], (0, 0, 1), 0.0) == []


# --- analytic meshes -----------------------------------------------------------------------------

def test_rectangle_becomes_four_corners():
    v, f = grid((0.2, -0.4, 1.5), (2.37, 0, 0), (0, 1.61, 0), 48, 33)
    (poly,) = mesh_polygons(v, f, (0, 0, 1), -1.5)
    assert len(poly.outer) == 4 and not poly.holes
    assert poly.area() == pytest.approx(2.37 * 1.61, rel=2e-3)
    corners = np.array([[0.2, -0.4], [2.57, -0.4], [2.57, 1.21], [0.2, 1.21]])
    dist = np.linalg.norm(poly.outer[:, None, :2] - corners[None], axis=2).min(axis=0)
    assert dist.max() < 0.005  # within a quarter of the tolerance
    np.testing.assert_allclose(poly.outer[:, 2], 1.5, atol=1e-12)


def test_parts_holes_and_tiny_holes():
    """Two separate squares; the first has a 0.4 m hole and a 2 cm pinhole (noise)."""
    v1, f1 = grid((0, 0, 0), (1, 0, 0), (0, 1, 0), 51, 51)
    c = v1[f1].mean(axis=1)
    hole = (np.abs(c[:, 0] - 0.5) < 0.2) & (np.abs(c[:, 1] - 0.5) < 0.2)
    pin = (np.abs(c[:, 0] - 0.85) < 0.01) & (np.abs(c[:, 1] - 0.85) < 0.01)
    v2, f2 = grid((2, 0, 0), (0.5, 0, 0), (0, 0.5, 0), 11, 11)
    v = np.concatenate([v1, v2])
    f = np.concatenate([f1[~hole & ~pin], f2 + len(v1)])
    polys = mesh_polygons(v, f, (0, 0, 1), 0.0)
    assert [len(p.holes) for p in polys] == [1, 0]
    assert polys[0].area() == pytest.approx(1 - 0.16 - 0.0004, rel=5e-3)
    assert polys[1].area() == pytest.approx(0.25, rel=1e-2)
    assert len(polys[0].holes[0]) == 4
    kept = mesh_polygons(v, f, (0, 0, 1), 0.0, tolerance=0.005, min_hole_area=0, smooth_radius=0)
    assert len(kept[0].holes) == 2


def test_a_narrow_plane_survives_the_smoothing():
    """A 6 cm strip (a shelf edge): the default smoothing would erase it, a smaller one not."""
    v, f = grid((0, 0, 0), (2, 0, 0), (0, 0.06, 0), 51, 4)
    (poly,) = mesh_polygons(v, f, (0, 0, 1), 0.0)
    assert poly.area() == pytest.approx(0.12, rel=0.01) and len(poly.outer) <= 6


def test_bow_tie_triangles_make_two_parts():
    v = np.array([[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [1, 0.5, 0], [1, 1, 0], [0.5, 1, 0.0]])
    f = np.array([[0, 1, 2], [2, 3, 4], [2, 4, 5]])  # vertex 2 joins them at one point
    polys = mesh_polygons(v, f, (0, 0, 1), 0.0, tolerance=0.01)
    assert len(polys) == 2
    assert sum(p.area() for p in polys) == pytest.approx(0.125 + 0.25, rel=0.02)


def test_huge_plane_coarsens_the_grid():
    v, f = grid((0, 0, 0), (40, 0, 0), (0, 30, 0), 5, 5)
    (poly,) = mesh_polygons(v, f, (0, 0, 1), 0.0, max_cells=20_000)
    assert poly.area() == pytest.approx(1200, rel=0.01) and len(poly.outer) == 4


# --- planes from the real stages -----------------------------------------------------------------

@pytest.mark.parametrize("name", ["floor", "wall_x0", "wall_x4", "wall_y0", "wall_y3", "table_top"])
def test_box_room_planes(name):
    planar = box_room_planar()
    k = list(PLANES).index(name)
    polys = polygons_of(planar, k)
    assert len(polys) == 1
    check_polygons(polys, planar, k)
    if name == "table_top":
        assert len(polys[0].outer) <= 8


def test_wall_with_a_window():
    planar = window_wall()
    (poly,) = polygons_of(planar, 0)
    check_polygons([poly], planar, 0)
    assert len(poly.holes) == 1 and len(poly.holes[0]) <= 24
    lo, hi = poly.holes[0].min(axis=0), poly.holes[0].max(axis=0)
    # the fused hole is the window grown by up to two voxels a side (marching cubes needs all
    # eight corners observed)
    assert np.all(np.abs(lo[1:] - [1.0, 1.0]) < 0.1) and np.all(np.abs(hi[1:] - [2.0, 1.8]) < 0.1)


def test_l_shaped_floor():
    planar = l_floor()
    (poly,) = polygons_of(planar, 0)
    check_polygons([poly], planar, 0)
    assert not poly.holes
    uv = poly.loops_2d()[0]  # the floor's basis is x, y
    assert np.linalg.norm(uv - [1, 1], axis=1).min() < 0.06  # the reflex corner
    assert point_in_loop(np.array([0.5, 2.5]), uv) and point_in_loop(np.array([2.5, 0.5]), uv)
    assert not point_in_loop(np.array([1.2, 1.2]), uv)
