"""The support plane join (core/planes/support.py) on a hand-built room corner."""

from __future__ import annotations

import numpy as np

from core.planes.support import SupportParams, camera_up, join_support_plane, support_plane


def _poses(n: int = 6, height: float = 1.5, flip: bool = False) -> np.ndarray:
    """OpenCV cameras at ``height`` looking along +y (camera y axis = -z: upright), or upside
    down with ``flip``."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    r = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # columns: x, y (down = -z), z (+y)
    if flip:
        r = r @ np.diag([-1.0, -1.0, 1.0])
    poses[:, :3, :3] = r
    poses[:, :3, 3] = np.stack([np.linspace(0.5, 2.5, n), np.full(n, 0.5), np.full(n, height)], 1)
    return poses


def _room():
    """points, normals, labels: floor (0, z=0, 2 x 2 m, 5 cm grid, one strip unlabelled), a bed
    top (1, z=0.5, 2.5 x 2 m: more vertices than the floor), a wall (2, x=0) whose bottom rows
    round into the floor (normals tilted up 60 deg, labelled wall), a rug (3, z=0.005)."""
    g = np.arange(0.05, 2.0, 0.05)
    fx, fy = np.meshgrid(g, g, indexing="ij")
    floor = np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], 1)
    gb = np.arange(0.0, 2.5, 0.04)
    bx, by = np.meshgrid(gb, np.arange(2.5, 4.5, 0.04), indexing="ij")
    bed = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 0.5)], 1)
    wy, wz = np.meshgrid(g, np.arange(0.05, 2.0, 0.05), indexing="ij")
    wall = np.stack([np.zeros(wy.size), wy.ravel(), wz.ravel()], 1)
    corner = np.stack([np.full(len(g), 0.02), g, np.full(len(g), 0.01)], 1)
    rug = np.stack([fx.ravel() * 0.2 + 1.0, fy.ravel() * 0.2 + 1.0, np.full(fx.size, 0.005)], 1)
    pts = np.concatenate([floor, bed, wall, corner, rug])
    up, side = np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
    tilt = np.cos(np.radians(60)) * side + np.sin(np.radians(60)) * up
    nrm = np.concatenate([np.tile(up, (len(floor), 1)), np.tile(up, (len(bed), 1)),
                          np.tile(side, (len(wall), 1)), np.tile(tilt, (len(corner), 1)),
                          np.tile(up, (len(rug), 1))])
    lab = np.concatenate([np.zeros(len(floor), np.int64), np.ones(len(bed), np.int64),
                          np.full(len(wall), 2), np.full(len(corner), 2),
                          np.full(len(rug), 3)])
    strip = np.zeros(len(pts), bool)
    strip[: len(floor)] = floor[:, 0] > 1.6  # a floor strip no plane took
    lab[strip] = -1
    return pts, nrm, lab, strip, len(floor) + len(bed) + len(wall)


def test_camera_up_and_support_plane_is_the_lowest_not_the_largest():
    pts, nrm, lab, _, _ = _room()
    poses = _poses()
    np.testing.assert_allclose(camera_up(poses), [0, 0, 1], atol=1e-9)
    assert (lab == 1).sum() > (lab == 0).sum()  # the bed top is the larger plane
    k, n, d = support_plane(lab, pts, nrm, poses)
    assert k == 0 and n[2] > 0.999 and abs(d) < 1e-6
    # cameras upside down: their up is -z, no plane faces it
    assert support_plane(lab, pts, nrm, _poses(flip=True)) is None


def test_join_support_plane_takes_the_strip_and_the_rounded_corner_not_the_rug():
    pts, nrm, lab, strip, corner_start = _room()
    out = join_support_plane(lab, pts, nrm, _poses())
    assert np.all(out[strip] == 0)                  # unlabelled floor joins the floor
    corner = np.zeros(len(pts), bool)
    corner[corner_start: corner_start + len(np.arange(0.05, 2.0, 0.05))] = True
    assert np.all(out[corner] == 0)                 # rounded-corner vertices of the wall too
    assert np.all(out[lab == 3] == 3)               # the rug stays apart
    assert np.all(out[lab == 1] == 1)               # the bed top is far above
    rest = (lab == 2) & ~corner
    assert np.all(out[rest] == 2)                   # the wall's own vertices stay
    # nothing to join to: unchanged
    none = np.full(len(pts), -1)
    assert np.all(join_support_plane(none, pts, nrm, _poses()) == -1)


def test_join_support_plane_with_edges_joins_no_islands():
    """With mesh edges a vertex joins only where it connects to the floor's own vertices: the
    wall's rounded corner cut off from the floor (its edges to the floor removed beyond y = 1 m)
    stays the wall's, so the floor's planar mesh gets no islands of a few faces."""
    from scipy.spatial import cKDTree

    pts, nrm, lab, strip, corner_start = _room()
    corner = np.zeros(len(pts), bool)
    corner[corner_start: corner_start + len(np.arange(0.05, 2.0, 0.05))] = True
    edges = np.array(sorted(cKDTree(pts).query_pairs(0.051)), dtype=np.int64)
    cut = corner & (pts[:, 1] > 1.0)
    a, b = cut[edges[:, 0]], cut[edges[:, 1]]
    edges = edges[~(a ^ b)]  # the far corner keeps only its edges among itself
    out = join_support_plane(lab, pts, nrm, _poses(), edges=edges)
    assert np.all(out[strip] == 0)                  # the unlabelled strip touches the floor
    assert np.all(out[corner & ~cut] == 0)          # the corner beside the floor joins
    assert np.all(out[cut] == 2)                    # the cut-off part stays the wall's
    assert np.all(join_support_plane(lab, pts, nrm, _poses())[cut] == 0)  # without edges: joins
    # a cut-off part as big as a plane of its own joins (a floor patch behind furniture)
    big = join_support_plane(lab, pts, nrm, _poses(), SupportParams(min_island=int(cut.sum())),
                             edges=edges)
    assert np.all(big[cut] == 0)
