"""Plane grouping (core/planes/grouping.py) on analytic meshes.

A box room with a table, posters, etc.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.planes.grouping import (
    GroupingParams,
    VertexSet,
    count_inliers,
    drop_small_planes,
    embedding_inliers,
    geometry_inliers,
    group_planes,
    merge_planes,
    propagate_labels,
    relabel_compact,
    sequential_ransac,
    split_connected_components,
)
from core.planes.planarize import fit_planes
from tests.meshes import grid

# ~4 cm grids. At exactly 4 cm the row of welded corner vertices along a 4 m edge (normals at 45
# degrees) holds 100 vertices and is, correctly, a (useless) plane of its own; 4.5 cm keeps these
# one-vertex strips under min_inliers so that the plane count is the number of surfaces.
SPACING = 0.045


# ----------------------------------------------------------------------------- mesh building
def rect(origin, u, v, normal, spacing=SPACING):
    """A triangulated grid over the rectangle origin + [0,1]u + [0,1]v, faces facing ``normal``."""
    origin, u, v, normal = (np.asarray(a, dtype=np.float64) for a in (origin, u, v, normal))
    if np.dot(np.cross(u, v), normal) < 0:
        u, v = v, u
    nu = max(2, int(round(np.linalg.norm(u) / spacing)) + 1)
    nv = max(2, int(round(np.linalg.norm(v) / spacing)) + 1)
    return grid(origin, u, v, nu, nv)


def box_sides(lo, hi, spacing=SPACING, bottom=False):
    """The four vertical sides (and optionally the bottom) of an axis-aligned box, facing out."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    out = [rect((x0, y0, z0), (dx, 0, 0), (0, 0, dz), (0, -1, 0), spacing),
           rect((x0, y1, z0), (dx, 0, 0), (0, 0, dz), (0, 1, 0), spacing),
           rect((x0, y0, z0), (0, dy, 0), (0, 0, dz), (-1, 0, 0), spacing),
           rect((x1, y0, z0), (0, dy, 0), (0, 0, dz), (1, 0, 0), spacing)]
    if bottom:
        out.append(rect((x0, y0, z0), (dx, 0, 0), (0, dy, 0), (0, 0, -1), spacing))
    return out


def build_mesh(patches, part_ids, noise=0.002, seed=0):
    """Concatenate patches, weld coincident vertices, add noise, compute area-weighted normals.

    Returns dict(points, normals, faces, edges, part) with ``part`` the (V,) patch id of each vertex
    (for welded vertices, the id of the first patch that owns it).
    """
    verts, faces, part, off = [], [], [], 0
    for (v, f), pid in zip(patches, part_ids):
        verts.append(v)
        faces.append(f + off)
        part.append(np.full(len(v), pid))
        off += len(v)
    verts, faces, part = np.concatenate(verts), np.concatenate(faces), np.concatenate(part)
    key = np.round(verts / 1e-4).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.argsort(first)  # keep vertices in first-appearance order
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    verts, part = verts[first[order]], part[first[order]]
    faces = rank[inv][faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    rng = np.random.default_rng(seed)
    verts = verts + rng.normal(0, noise, verts.shape)
    fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
    normals = np.zeros_like(verts)
    for k in range(3):
        np.add.at(normals, faces[:, k], fn)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return dict(points=verts.astype(np.float32), normals=normals.astype(np.float32),
                faces=faces.astype(np.int32), edges=e.astype(np.int32), part=part)


# Room 4 x 3 x 2.5 m. Parts: 0 floor, 1 ceiling, 2..5 walls, 6 table top, 7 legs, 8 poster.
ROOM_PLANES = {0: ((0, 0, 1), 0.0), 1: ((0, 0, -1), 2.5), 2: ((0, 1, 0), 0.0),
               3: ((0, -1, 0), 3.0), 4: ((1, 0, 0), 0.0), 5: ((-1, 0, 0), 4.0),
               6: ((0, 0, 1), -0.75)}


def room_patches(table=True, legs=True):
    W, D, H = 4.0, 3.0, 2.5
    patches = [rect((0, 0, 0), (W, 0, 0), (0, D, 0), (0, 0, 1)),
               rect((0, 0, H), (W, 0, 0), (0, D, 0), (0, 0, -1)),
               rect((0, 0, 0), (W, 0, 0), (0, 0, H), (0, 1, 0)),
               rect((0, D, 0), (W, 0, 0), (0, 0, H), (0, -1, 0)),
               rect((0, 0, 0), (0, D, 0), (0, 0, H), (1, 0, 0)),
               rect((W, 0, 0), (0, D, 0), (0, 0, H), (-1, 0, 0))]
    ids = [0, 1, 2, 3, 4, 5]
    if table:
        patches.append(rect((1.5, 1.2, 0.75), (1.0, 0, 0), (0, 0.6, 0), (0, 0, 1)))
        ids.append(6)
    if legs:
        for x, y in [(1.52, 1.22), (2.40, 1.22), (1.52, 1.70), (2.40, 1.70)]:
            legs_ = box_sides((x, y, 0.0), (x + 0.08, y + 0.08, 0.72))
            patches += legs_
            ids += [7] * len(legs_)
    return patches, ids


@pytest.fixture(scope="module")
def room():
    patches, ids = room_patches()
    return build_mesh(patches, ids)


@pytest.fixture(scope="module")
def room_with_poster():
    """The room without table legs (the embedding method's mesh has no clutter), a 1 x 0.7 m
    poster on wall 2 (y = 0) and per-part constant embeddings; the table top shares the floor's
    embedding, so only connected components can tell them apart."""
    patches, ids = room_patches(legs=False)
    m = build_mesh(patches, ids, seed=1)
    p = m["points"]
    poster = ((m["part"] == 2) & (p[:, 0] > 1.0) & (p[:, 0] < 2.0) & (p[:, 2] > 1.0)
              & (p[:, 2] < 1.7))
    m["part"] = np.where(poster, 8, m["part"])
    k = np.arange(9)
    codes = np.stack([k % 3, k // 3, np.zeros(9)], axis=1).astype(np.float64)  # 1 apart or more
    codes[6] = codes[0]
    rng = np.random.default_rng(2)
    emb = codes[m["part"]] + rng.normal(0, 0.02, (len(p), 3))
    # 2% of the vertices get a wild embedding: no RANSAC plane takes them, propagation must
    outliers = rng.random(len(p)) < 0.02
    emb[outliers] = rng.uniform(-3, 3, (outliers.sum(), 3))
    m["embeddings"] = emb.astype(np.float32)
    m["outliers"] = outliers
    return m


def majority(labels, part, pid):
    sel = part == pid
    lab = labels[sel]
    lab = lab[lab >= 0]
    if len(lab) == 0:
        return -1, 0.0
    vals, counts = np.unique(lab, return_counts=True)
    return int(vals[np.argmax(counts)]), counts.max() / sel.sum()


def check_planes(mesh, labels, planes):
    """Each part maps to its own plane, normals within 2 deg, offsets within 2 cm."""
    n, d = fit_planes(mesh["points"], mesh["normals"], labels)
    seen = set()
    for pid, (gt_n, gt_d) in planes.items():
        lab, frac = majority(labels, mesh["part"], pid)
        assert lab >= 0 and frac > 0.9, (pid, lab, frac)
        assert lab not in seen, f"part {pid} shares plane {lab} with another part"
        seen.add(lab)
        angle = np.degrees(np.arccos(np.clip(np.dot(n[lab], gt_n), -1, 1)))
        assert angle < 2.0, (pid, angle)
        assert abs(d[lab] - gt_d) < 0.02, (pid, d[lab], gt_d)
    return seen


# ----------------------------------------------------------------------------- whole method
def test_geometry_room(room):
    labels = group_planes(room["points"], room["normals"], room["edges"], method="geometry")
    assert labels.dtype == np.int64 and labels.shape == (len(room["points"]),)
    assert labels.max() + 1 == 7  # floor, ceiling, 4 walls, table top; legs dropped as small
    check_planes(room, labels, ROOM_PLANES)
    # ids sorted by size, largest first
    counts = np.bincount(labels[labels >= 0])
    assert np.all(np.diff(counts) <= 0)
    assert np.all(labels[room["part"] == 7] == -1)


def test_geometry_deterministic(room):
    a = group_planes(room["points"], room["normals"], room["edges"], method="geometry")
    b = group_planes(room["points"], room["normals"], room["edges"], method="geometry")
    np.testing.assert_array_equal(a, b)


def test_exact_scoring_agrees(room):
    """Paper-exact scoring (every hypothesis on every remaining vertex) finds the same planes."""
    params = GroupingParams(score_stages=())
    labels = group_planes(room["points"], room["normals"], room["edges"], params=params)
    assert labels.max() + 1 == 7
    check_planes(room, labels, ROOM_PLANES)


def test_chunked_evaluation_identical(room):
    base = group_planes(room["points"], room["normals"], room["edges"])
    tiny = group_planes(room["points"], room["normals"], room["edges"],
                        params=GroupingParams(chunk_elems=5000))
    np.testing.assert_array_equal(base, tiny)
    # the test itself, all at once vs in one-hypothesis blocks
    verts = VertexSet(torch.from_numpy(room["points"]), torch.from_numpy(room["normals"]))
    seeds = verts.take(torch.arange(0, len(verts), 997))
    params = GroupingParams()
    full = geometry_inliers(seeds, verts, params)
    chunked = geometry_inliers(seeds, verts, params, chunk_elems=len(verts))
    assert torch.equal(full, chunked)
    assert torch.equal(count_inliers(geometry_inliers, seeds, verts, params, chunk_elems=1),
                       full.sum(dim=1))


def test_scorer_counts_equal_the_inlier_tests():
    """The RANSAC's packed-seed scorer (with its workspace, the duplicate-seed and banded exact
    counts) gives the inlier tests' own masks and counts, hypothesis by hypothesis; random data
    with many vertices near every threshold (normals near 0.6/0.8, distances near 10 cm,
    embeddings near the radius) and wide embeddings, so that the bands leave vertices out."""
    from core.planes.grouping import _Scorer, _seed_rows, _Workspace

    gen = torch.Generator().manual_seed(3)
    n = 3000
    pts = torch.rand(n, 3, generator=gen) * torch.tensor([4.0, 3.0, 0.3])
    nrm = torch.nn.functional.normalize(torch.randn(n, 3, generator=gen) * 0.4
                                        + torch.tensor([0.0, 0.0, 1.0]), dim=1)
    emb = torch.rand(n, 3, generator=gen) * torch.tensor([6.0, 1.0, 1.0]) - 3.0
    verts = VertexSet(pts - pts.mean(dim=0), nrm, emb)
    seed_idx = torch.randint(n, (700,), generator=gen)  # with repeats, as in the RANSAC
    seeds = verts.take(seed_idx)
    for test, params in ((embedding_inliers, GroupingParams(embedding_normal_threshold=0.6)),
                         (embedding_inliers, GroupingParams(embedding_radius=0.7)),
                         (geometry_inliers, GroupingParams(chunk_elems=5000))):
        mask = test(seeds, verts, params)
        full = mask.sum(dim=1)
        scorer = _Scorer(test, seeds, params, _Workspace())
        assert torch.equal(scorer.counts(None, verts), full)
        cand = torch.tensor([5, 1, 600, 5])
        assert torch.equal(scorer.counts(cand, verts), full[cand])
        for i in (0, 17, 699):
            assert torch.equal(scorer.inliers(i, verts), mask[i])
        assert scorer.best(None, verts) == int(torch.argmax(full))
        if test is embedding_inliers:
            banded = scorer._banded_counts(scorer.rows, verts)
            assert torch.equal(banded, full)
            assert full.max() > 0
        # the RANSAC loop's way: rows gathered from every vertex's rows, repeats found from the
        # seed indices; the same rows, counts and choice (ties: the first hypothesis)
        rows = _seed_rows(scorer.kind, verts).index_select(0, seed_idx)
        assert torch.equal(rows, scorer.rows)
        fast = _Scorer(test, None, params, _Workspace(), rows, seed_idx)
        assert torch.equal(fast.counts(None, verts), full)
        assert fast.best(None, verts) == int(torch.argmax(full))
        tied = _Scorer(test, None, params, _Workspace(), rows[[9, 3, 9, 3]],
                       seed_idx[[9, 3, 9, 3]])
        assert tied.best(None, verts) == (0 if full[9] >= full[3] else 1)


def test_ransac_skips_non_finite_and_degenerate_vertices():
    """Vertices with a non-finite coordinate, normal or embedding, or a zero normal, never join
    a plane; the others get the labels they get without them."""
    from core.planes.grouping import _finite_rows, _split

    x = torch.tensor([[3e38, 3e38, -3e38], [float("inf"), 0, 0], [0, float("nan"), 0], [1, 2, 3]])
    assert _finite_rows(x).tolist() == torch.isfinite(x).all(dim=1).tolist()
    mask = torch.tensor([True, False, False, True, False])
    inside, outside = _split(mask)
    assert inside.tolist() == [0, 3] and outside.tolist() == [1, 2, 4]
    gen = np.random.default_rng(0)
    n = 600
    pts = np.zeros((n, 3), np.float32)
    pts[:, :2] = gen.uniform(0, 2, (n, 2))
    pts[n // 2:, 2] = 1.0  # two floors 1 m apart
    nrm = np.tile(np.float32([0, 0, 1]), (n, 1))
    emb = np.zeros((n, 3), np.float32)
    emb[n // 2:, 0] = 2.0
    clean = sequential_ransac(pts, nrm, "embedding", embeddings=emb)
    bad = [5, 77, 400, 599]
    pts2, nrm2, emb2 = pts.copy(), nrm.copy(), emb.copy()
    pts2[5, 1] = np.inf
    nrm2[77] = 0
    emb2[400, 2] = np.nan
    nrm2[599, 0] = np.nan
    labels = sequential_ransac(pts2, nrm2, "embedding", embeddings=emb2)
    assert (labels[bad] == -1).all()
    keep = np.setdiff1d(np.arange(n), bad)
    assert len(np.unique(labels[keep])) == 2 and (labels[keep] >= 0).all()
    assert len(np.unique(clean)) == 2


def test_embedding_room_separates_poster(room_with_poster):
    m = room_with_poster
    labels = group_planes(m["points"], m["normals"], m["edges"], method="embedding",
                          embeddings=m["embeddings"])
    planes = dict(ROOM_PLANES)
    planes[8] = ((0, 1, 0), 0.0)  # poster: coplanar with wall 2
    assert labels.max() + 1 == 8
    check_planes(m, labels, planes)
    # propagation labels the vertices with wild embeddings, from their neighbours
    out = m["outliers"]
    assert (labels[out] >= 0).all()
    plane_of_part = np.array([majority(labels, m["part"], pid)[0] for pid in range(9)])
    assert (labels[out] == plane_of_part[m["part"][out]]).mean() > 0.95
    raw = sequential_ransac(m["points"], m["normals"], "embedding", embeddings=m["embeddings"])
    assert (raw[out] == -1).mean() > 0.9
    # the embedding merge rule has no offset test: floor and table top (same embedding) merge,
    # and only connected components split them again
    merged = merge_planes(raw, m["points"], m["normals"], m["embeddings"], method="embedding")
    assert majority(merged, m["part"], 0)[0] == majority(merged, m["part"], 6)[0]
    assert majority(merged, m["part"], 2)[0] != majority(merged, m["part"], 8)[0]


def test_geometry_merges_poster_into_wall(room_with_poster):
    m = room_with_poster
    labels = group_planes(m["points"], m["normals"], m["edges"], method="geometry")
    assert labels.max() + 1 == 7
    wall, _ = majority(labels, m["part"], 2)
    poster, frac = majority(labels, m["part"], 8)
    assert poster == wall and frac > 0.9


def test_components_split_same_height_tables():
    patches = [rect((0, 0, 0.75), (1.0, 0, 0), (0, 0.6, 0), (0, 0, 1)),
               rect((2.0, 0, 0.75), (1.0, 0, 0), (0, 0.6, 0), (0, 0, 1))]
    m = build_mesh(patches, [0, 1])
    labels = group_planes(m["points"], m["normals"], m["edges"])
    assert labels.max() + 1 == 2
    a, fa = majority(labels, m["part"], 0)
    b, fb = majority(labels, m["part"], 1)
    assert a != b and fa == 1.0 and fb == 1.0
    # without components one RANSAC plane holds both
    raw = sequential_ransac(m["points"], m["normals"], "geometry")
    assert raw.max() == 0 and np.all(raw == 0)


def test_small_planes_dropped():
    patches = [rect((0, 0, 0), (2.0, 0, 0), (0, 2.0, 0), (0, 0, 1)),
               rect((3, 0, 0.5), (0.28, 0, 0), (0, 0.28, 0), (0, 0, 1))]  # 8 x 8 = 64 vertices
    m = build_mesh(patches, [0, 1])
    params = GroupingParams(min_inliers=30)
    labels = group_planes(m["points"], m["normals"], m["edges"], params=params)
    assert labels.max() + 1 == 1
    assert np.all(labels[m["part"] == 1] == -1) and np.all(labels[m["part"] == 0] == 0)


def test_embedding_requires_embeddings(room):
    with pytest.raises(ValueError):
        group_planes(room["points"], room["normals"], room["edges"], method="embedding")
    with pytest.raises(ValueError):
        group_planes(room["points"], room["normals"], room["edges"], method="nope")


def test_empty_mesh():
    labels = group_planes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int32))
    assert labels.shape == (0,) and labels.dtype == np.int64


# ----------------------------------------------------------------------------- pieces
def test_inlier_tests_match_definition():
    rng = np.random.default_rng(0)
    p = rng.uniform(-1, 1, (500, 3)).astype(np.float32)
    n = rng.normal(size=(500, 3)).astype(np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e = rng.normal(size=(500, 3)).astype(np.float32) * 0.4
    verts = VertexSet(torch.from_numpy(p), torch.from_numpy(n), torch.from_numpy(e))
    s = np.arange(0, 500, 50)
    seeds = verts.take(torch.from_numpy(s))
    params = GroupingParams()
    dist = np.abs(n[s] @ p.T - np.sum(n[s] * p[s], axis=1)[:, None])
    geo = (dist < 0.1) & (np.abs(n[s] @ n.T) > 0.8)
    emb = (dist < 0.1) & (np.linalg.norm(e[s][:, None] - e[None], axis=2) < 0.5)
    np.testing.assert_array_equal(geometry_inliers(seeds, verts, params).numpy(), geo)
    np.testing.assert_array_equal(embedding_inliers(seeds, verts, params).numpy(), emb)
    assert geo[np.arange(len(s)), s].all()  # a seed is its own inlier
    # the product's embedding test adds a normal check; 0 (the paper's) checks none
    with_normal = GroupingParams(embedding_normal_threshold=0.6)
    emb_n = emb & (np.abs(n[s] @ n.T) > 0.6)
    assert (emb_n != emb).any()
    np.testing.assert_array_equal(embedding_inliers(seeds, verts, with_normal).numpy(), emb_n)


def test_custom_inlier_test_is_a_parameter():
    """Any callable with the InlierTest signature plugs into the same RANSAC."""
    patches = [rect((0, 0, 0), (1.0, 0, 0), (0, 1.0, 0), (0, 0, 1))]
    m = build_mesh(patches, [0])
    calls = []

    def distance_only(seeds, verts, params, chunk_elems=None):
        calls.append(len(seeds))
        n = seeds.normals
        d = -(n * seeds.points).sum(1, keepdim=True)
        return (n @ verts.points.T + d).abs() < params.distance_threshold

    labels = sequential_ransac(m["points"], m["normals"], distance_only)
    assert calls and np.all(labels == 0)


def test_merge_rule():
    """Two coplanar patches merge, a parallel plane 0.5 m above does not (geometry rule); with
    embeddings, coplanar patches merge only when their embeddings agree."""
    patches = [rect((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)),
               rect((2, 0, 0.05), (1, 0, 0), (0, 1, 0), (0, 0, 1)),
               rect((0, 2, 0.5), (1, 0, 0), (0, 1, 0), (0, 0, 1)),
               rect((4, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0))]
    m = build_mesh(patches, [0, 1, 2, 3])
    part = m["part"]
    merged = merge_planes(part, m["points"], m["normals"], method="geometry")
    assert len(np.unique(merged[part == 0])) == 1
    assert merged[part == 0][0] == merged[part == 1][0]
    assert merged[part == 2][0] != merged[part == 0][0]
    assert merged[part == 3][0] not in (merged[part == 0][0], merged[part == 2][0])
    assert len(np.unique(merged)) == 3

    emb = np.zeros((len(part), 3), dtype=np.float32)
    emb[part == 1] = (1.0, 0, 0)
    merged = merge_planes(part, m["points"], m["normals"], emb, method="embedding")
    assert merged[part == 0][0] != merged[part == 1][0]  # coplanar but different embeddings
    assert merged[part == 0][0] == merged[part == 2][0]  # same embedding, parallel: merged
    assert merged[part == 3][0] != merged[part == 0][0]  # same embedding, normal dot 0
    # transitive: 0-1 (0.25 m) and 1-2 (0.2 m) merge, so 0 and 2 (0.45 m apart) end up together
    pts = m["points"].copy()
    pts[part == 1, 2] += 0.2
    pts[part == 2, 2] -= 0.05
    merged = merge_planes(part, pts, m["normals"], method="geometry")
    assert merged[part == 0][0] == merged[part == 1][0] == merged[part == 2][0]


def test_split_connected_components_unit():
    # a path 0-1-2-3-4-5 with labels 0 0 1 0 0 -1 -> plane 0 splits in two
    labels = np.array([0, 0, 1, 0, 0, -1])
    edges = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]])
    out = split_connected_components(labels, edges)
    assert out[0] == out[1] and out[3] == out[4] and out[0] != out[3]
    assert out[2] not in (out[0], out[3]) and out[5] == -1
    assert sorted(set(out[:5])) == [0, 1, 2]


def test_propagate_labels_unit():
    # star: vertex 0 unlabelled with neighbours 1 (label 0) and 2 (label 1); 3 hangs off 0
    labels = np.array([-1, 0, 1, -1, -1])
    edges = np.array([[0, 1], [0, 2], [0, 3], [3, 4]])
    feats = np.array([[0.9], [0.0], [1.0], [0.0], [0.0]])
    out = propagate_labels(labels, edges, feats, rounds=1)
    assert out.tolist() == [1, 0, 1, -1, -1]  # nearest feature wins, one ring per round
    out = propagate_labels(labels, edges, feats, rounds=10)
    assert out.tolist() == [1, 0, 1, 1, 1]
    # ties go to the lower label
    out = propagate_labels(np.array([-1, 3, 2]), np.array([[0, 1], [0, 2]]), np.zeros((3, 1)), 1)
    assert out[0] == 2


def test_drop_small_and_relabel():
    labels = np.array([5, 5, 5, 2, 2, 7, 7, 7, -1, 9])
    dropped = drop_small_planes(labels, 2)
    assert dropped.tolist() == [5, 5, 5, 2, 2, 7, 7, 7, -1, -1]
    out = relabel_compact(dropped)
    assert out.tolist() == [0, 0, 0, 2, 2, 1, 1, 1, -1, -1]  # size desc, tie: lower old id


def test_ransac_uses_generator_and_device(room):
    g1 = torch.Generator().manual_seed(3)
    g2 = torch.Generator().manual_seed(3)
    a = sequential_ransac(room["points"], room["normals"], "geometry", generator=g1, device="cpu")
    b = sequential_ransac(room["points"], room["normals"], "geometry", generator=g2)
    np.testing.assert_array_equal(a, b)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_planes(room):
    labels = group_planes(room["points"], room["normals"], room["edges"], device="cuda")
    assert labels.max() + 1 == 7
    check_planes(room, labels, ROOM_PLANES)


def test_stop_test_is_exact_despite_sampled_scoring():
    """A 121-vertex plane hidden in 5000 scattered vertices: a one-vertex-sample stage cannot see
    it, but the exact pass made before stopping does."""
    rng = np.random.default_rng(0)
    clutter = rng.uniform(-3, 3, (5000, 3))
    cn = rng.normal(size=(5000, 3))
    a, b = np.meshgrid(np.linspace(0, 0.4, 11), np.linspace(0, 0.4, 11))
    plane = np.stack([a.ravel(), b.ravel(), np.full(121, 3.5)], axis=1)
    pts = np.concatenate([clutter, plane]).astype(np.float32)
    nrm = np.concatenate([cn / np.linalg.norm(cn, axis=1, keepdims=True),
                          np.tile([0, 0, 1.0], (121, 1))]).astype(np.float32)
    params = GroupingParams(score_stages=((1, 1),), hypotheses=2000)
    labels = sequential_ransac(pts, nrm, "geometry", params)
    assert labels.max() == 0 and (labels[5000:] == 0).sum() >= 100
    # the same hypotheses scored exactly from the start pick the same plane
    exact = sequential_ransac(pts, nrm, "geometry",
                              GroupingParams(score_stages=(), hypotheses=2000))
    np.testing.assert_array_equal(labels, exact)


def test_progress_and_geometry_propagation_option(room):
    seen = []
    labels = group_planes(room["points"], room["normals"], room["edges"],
                          progress=lambda f, msg: seen.append((f, msg)))
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(0.0 <= a <= b <= 1.0 for a, b in zip(fractions, fractions[1:]))
    assert all(isinstance(m, str) and m for _, m in seen)
    # propagate_geometry grows the planes into the corner rows RANSAC left out (nearest normal)
    grown = group_planes(room["points"], room["normals"], room["edges"],
                         params=GroupingParams(propagate_geometry=True))
    assert (grown >= 0).sum() > (labels >= 0).sum()
    assert grown.max() + 1 == 7


def test_degenerate_vertices_stay_unlabelled(room):
    pts, nrm = room["points"].copy(), room["normals"].copy()
    nrm[::50] = 0.0
    nrm[1::50] = np.nan
    pts[2::50] = np.inf
    labels = group_planes(pts, nrm, room["edges"])
    assert (np.all(labels[::50] == -1) and np.all(labels[1::50] == -1)
            and np.all(labels[2::50] == -1))
    assert labels.max() + 1 == 7
    emb = np.zeros((len(pts), 3), np.float32)
    emb[3::50] = np.nan
    raw = sequential_ransac(pts, nrm, "embedding", embeddings=emb)
    assert np.all(raw[::50] == -1) and np.all(raw[3::50] == -1)
