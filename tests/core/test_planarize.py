"""Plane fitting and planarization (core/planes/planarize.py) on analytic meshes."""

from __future__ import annotations

import numpy as np
import pytest

from core.planes.planarize import PlanarResult, fit_planes, group_median, planarize
from tests.meshes import grid


def corner_mesh(noise=0.003, seed=0):
    """A 2 x 1 m floor (z=0) and a 2 x 1 m wall (y=0, facing +y) sharing their edge row, 5 cm grid.

    Returns vertices, faces, noisy unit normals, and ground-truth labels: 0 floor, 1 wall, -1 the
    shared edge row (as RANSAC leaves it)."""
    fv, ff = grid((0, 0, 0), (2, 0, 0), (0, 1, 0), 41, 21)            # floor, normal +z
    wv, wf = grid((0, 0, 0), (0, 0, 1), (2, 0, 0), 21, 41)            # wall, normal +y
    # weld the wall's bottom row (z = 0) onto the floor's y = 0 row
    key_f = {tuple(np.round(p, 6)): i for i, p in enumerate(fv)}
    remap = np.arange(len(wv)) + len(fv)
    for i, p in enumerate(wv):
        j = key_f.get(tuple(np.round(p, 6)))
        if j is not None:
            remap[i] = j
    keep = remap >= len(fv)
    new_idx = np.cumsum(keep) - 1 + len(fv)
    remap = np.where(keep, new_idx, remap)
    verts = np.concatenate([fv, wv[keep]])
    faces = np.concatenate([ff, remap[wf]])
    rng = np.random.default_rng(seed)
    normals = np.zeros_like(verts)
    normals[: len(fv)] = (0, 0, 1)
    normals[len(fv):] = (0, 1, 0)
    normals = normals + rng.normal(0, 0.03, normals.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    labels = np.concatenate([np.zeros(len(fv), dtype=np.int64),
                             np.ones(keep.sum(), dtype=np.int64)])
    edge_row = np.isclose(verts[:, 1], 0) & np.isclose(verts[:, 2], 0)
    labels[edge_row] = -1
    verts = verts + rng.normal(0, noise, verts.shape)
    return verts.astype(np.float32), faces.astype(np.int32), normals.astype(np.float32), labels


def test_group_median_matches_numpy():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(1000, 3))
    labels = rng.integers(0, 7, 1000)
    labels[labels == 5] = 6  # group 5 empty
    labels[labels == 4] = 3
    labels[[10, 20]] = 4  # group 4: two rows (an even count), group 7: one row
    labels[30] = 7
    med = group_median(values, labels, 8)
    for g in range(8):
        want = np.median(values[labels == g], axis=0) if (labels == g).any() else np.zeros(3)
        np.testing.assert_array_equal(med[g], want)
    np.testing.assert_allclose(group_median(values[:, 0], labels, 8), med[:, 0])


def test_fit_planes_normals_offsets_and_signs():
    rng = np.random.default_rng(1)
    n_true = np.array([[0, 0, 1.0], [0.6, 0.8, 0.0], [0, -1.0, 0]])
    d_true = np.array([-0.75, -2.0, 3.0])
    pts, nrm, lab = [], [], []
    for k, (n, d) in enumerate(zip(n_true, d_true)):
        # points on the plane: any point minus its distance along n
        x = rng.uniform(-2, 2, (500, 3))
        x = x - (x @ n + d)[:, None] * n + rng.normal(0, 0.004, (500, 1)) * n
        nn = n + rng.normal(0, 0.05, (500, 3))
        flip = rng.random(500) < 0.2  # a fifth of the normals point the other way
        nn[flip] *= -1
        pts.append(x), nrm.append(nn / np.linalg.norm(nn, axis=1, keepdims=True))
        lab.append(np.full(500, k))
    pts, nrm, lab = np.concatenate(pts), np.concatenate(nrm), np.concatenate(lab)
    lab[::97] = -1
    normals, offsets = fit_planes(pts, nrm, lab)
    assert normals.shape == (3, 3) and offsets.shape == (3,)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    for k in range(3):
        angle = np.degrees(np.arccos(np.clip(normals[k] @ n_true[k], -1, 1)))
        assert angle < 2.0, (k, angle)  # the majority orientation wins
        assert abs(offsets[k] - d_true[k]) < 0.01
    # an id with no vertices gets a zero entry
    normals, offsets = fit_planes(pts, nrm, np.where(lab == 1, 3, lab))
    assert normals.shape == (4, 3) and np.all(normals[1] == 0) and offsets[1] == 0


def test_planarize_corner():
    verts, faces, normals, labels = corner_mesh()
    res = planarize(verts, faces, normals, labels)
    assert isinstance(res, PlanarResult) and res.num_planes == 2
    assert res.vertices.dtype == np.float32 and res.faces.dtype == np.int32
    assert res.plane_id.dtype == np.int64 and len(res.plane_id) == len(res.vertices)
    # every vertex exactly on its plane
    v = res.vertices.astype(np.float64)
    resid = np.einsum("ij,ij->i", v, res.normals[res.plane_id]) + res.offsets[res.plane_id]
    assert np.abs(resid).max() < 1e-5
    # planes
    assert np.degrees(np.arccos(res.normals[0] @ (0, 0, 1))) < 2
    assert np.degrees(np.arccos(res.normals[1] @ (0, 1, 0))) < 2
    assert abs(res.offsets[0]) < 0.01 and abs(res.offsets[1]) < 0.01
    # no unlabelled vertex, no face across two planes, all vertices referenced, indices valid
    assert res.faces.min() >= 0 and res.faces.max() < len(res.vertices)
    fp = res.plane_id[res.faces]
    assert np.all(fp[:, 0] == fp[:, 1]) and np.all(fp[:, 1] == fp[:, 2])
    assert len(np.unique(res.faces)) == len(res.vertices)
    # the edge row is gone, so one row of cells (5 cm) is missing from each plane
    assert not np.any(np.isclose(v[:, 1], 0, atol=0.02) & np.isclose(v[:, 2], 0, atol=0.02))
    np.testing.assert_allclose(res.areas, [2 * 0.95, 2 * 0.95], rtol=0.01)
    np.testing.assert_array_equal(res.vertex_counts, np.bincount(res.plane_id))
    assert res.vertex_counts.tolist() == [41 * 20, 41 * 20]
    np.testing.assert_allclose(res.centroids[0], [1.0, 0.525, 0.0], atol=0.01)
    np.testing.assert_allclose(res.centroids[1], [1.0, 0.0, 0.525], atol=0.01)


def test_planarize_drops_faces_across_labels_and_reindexes():
    # two triangles sharing an edge, plus a lone vertex; labels make the second face mixed
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.01], [5, 5, 5]], np.float32)
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    normals = np.tile([0, 0, 1.0], (5, 1))
    labels = np.array([0, 0, 0, 1, 1])
    res = planarize(verts, faces, normals, labels)
    assert res.faces.tolist() == [[0, 1, 2]]
    assert len(res.vertices) == 3 and res.plane_id.tolist() == [0, 0, 0]
    # plane 1 lost all its faces: it keeps its entry, with no area and no vertices
    assert res.num_planes == 2 and res.areas[1] == 0 and res.vertex_counts[1] == 0
    assert res.areas[0] == pytest.approx(0.5)


def test_planarize_nothing_labelled():
    verts, faces, normals, _ = corner_mesh()
    res = planarize(verts, faces, normals, np.full(len(verts), -1))
    assert res.num_planes == 0 and len(res.vertices) == 0 and len(res.faces) == 0
    assert res.normals.shape == (0, 3) and res.areas.shape == (0,)


def test_planarize_after_grouping():
    """End to end on the corner: group_planes then planarize gives the two planes on their spots."""
    from core.planes.grouping import group_planes

    verts, faces, normals, _ = corner_mesh()
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    labels = group_planes(verts, normals, e)
    res = planarize(verts, faces, normals, labels)
    assert res.num_planes == 2
    ups = np.abs(res.normals @ (0, 0, 1))
    assert sorted(np.round(ups).tolist()) == [0.0, 1.0]
    assert np.all(res.areas > 1.8)
    v = res.vertices.astype(np.float64)
    resid = np.einsum("ij,ij->i", v, res.normals[res.plane_id]) + res.offsets[res.plane_id]
    assert np.abs(resid).max() < 1e-5
