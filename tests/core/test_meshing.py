"""Mesh extraction (core/fusion/meshing.py) from TSDF volumes fused from analytic planes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from core.errors import EmptyResultError
from core.fusion.meshing import Mesh, extract_mesh, mesh_edges
from core.fusion.tsdf import TSDFParams, TSDFVolume, fuse_tsdf
from tests.core.test_tsdf import FLOOR, WALL, H, W, scene


@pytest.fixture(scope="module")
def wall_floor():
    depths, Ks, poses = scene()
    feats = np.zeros((len(depths), 1, *depths.shape[1:]), np.float32)
    for i in range(len(depths)):
        feats[i, 0] = i
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(), features=feats, device="cpu")
    return vol, extract_mesh(vol), len(depths)


def plane_dist(p, plane):
    n, d = plane
    return p @ n + d


def test_mesh_types_and_invariants(wall_floor):
    _, mesh, _ = wall_floor
    assert isinstance(mesh, Mesh)
    assert mesh.vertices.dtype == np.float32 and mesh.vertices.shape[1] == 3
    assert mesh.faces.dtype == np.int32 and mesh.faces.shape[1] == 3
    assert mesh.normals.dtype == np.float32 and mesh.normals.shape == mesh.vertices.shape
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1, atol=1e-5)
    assert mesh.edges.dtype == np.int32 and (mesh.edges[:, 0] < mesh.edges[:, 1]).all()
    assert len(np.unique(mesh.edges, axis=0)) == len(mesh.edges)
    f = mesh.faces
    assert ((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])).all()
    assert np.array_equal(np.unique(f), np.arange(len(mesh.vertices)))  # no unreferenced vertex
    assert len(mesh.vertices) > 1000


def test_mesh_lies_on_the_planes_with_normals_toward_the_cameras(wall_floor):
    _, mesh, _ = wall_floor
    v, n = mesh.vertices.astype(np.float64), mesh.normals.astype(np.float64)
    dw, df = plane_dist(v, WALL), plane_dist(v, FLOOR)
    # Away from the wall-floor corner (where the TSDF of two planes meets), every vertex lies
    # on one of the two planes.
    far_from_corner = np.minimum(np.abs(dw), 1) + np.minimum(np.abs(df), 1) > 0.25
    on_wall = far_from_corner & (np.abs(dw) < np.abs(df))
    on_floor = far_from_corner & (np.abs(df) < np.abs(dw))
    assert on_wall.sum() > 500 and on_floor.sum() > 300
    assert np.abs(dw[on_wall]).max() < 0.01
    assert np.abs(df[on_floor]).max() < 0.01
    # Normals (toward free space, i.e. the cameras) within 2 degrees, off the mesh border.
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    edges.sort(axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    border = np.zeros(len(v), bool)
    border[uniq[count == 1].reshape(-1)] = True
    cos2 = np.cos(np.radians(2))
    wall_n = n[on_wall & ~border] @ WALL[0]
    floor_n = n[on_floor & ~border] @ FLOOR[0]
    assert wall_n.min() > cos2
    # The floor is seen at 15-40 degrees: nearest-pixel lookup leaves a sawtooth of up to half a
    # pixel's depth change there (see W, H in test_tsdf.py); 98% within 2 degrees, all within 5.
    assert (floor_n > cos2).mean() > 0.97 and floor_n.min() > np.cos(np.radians(5))
    # Faces wound counter-clockwise seen from the normal side.
    fv = v[mesh.faces]
    fn = np.cross(fv[:, 1] - fv[:, 0], fv[:, 2] - fv[:, 0])
    assert (np.einsum("ij,ij->i", fn, n[mesh.faces].mean(1)) > 0).mean() > 0.99


def test_no_surface_at_the_back_of_the_band(wall_floor):
    _, mesh, _ = wall_floor
    # Behind the wall the band ends at 2 m + trunc, next to unobserved voxels: no faces there.
    assert mesh.vertices[:, 2].max() < 2.0 + 0.02


def test_vertex_features_interpolate_the_volume(wall_floor):
    _, mesh, n = wall_floor
    assert mesh.features is not None and mesh.features.shape == (len(mesh.vertices), 1)
    assert mesh.features.dtype == np.float32
    assert (mesh.features >= -1e-5).all() and (mesh.features <= n - 1 + 1e-5).all()
    # In the middle of the wall every frame saw the surface: the average of 0..n-1.
    mid = (np.abs(mesh.vertices[:, 0]) < 0.2) & (np.abs(mesh.vertices[:, 1]) < 0.2)
    assert mid.sum() > 10
    assert np.allclose(mesh.features[mid, 0], np.mean(np.arange(n)), atol=1e-3)


def test_keep_mask_removes_voxels(wall_floor):
    vol, mesh, _ = wall_floor
    idx = np.stack(np.meshgrid(*[np.arange(d) for d in vol.dims], indexing="ij"), -1)
    centers = vol.origin + idx * vol.voxel_size
    keep = centers[..., 1] < 0.3  # drop everything near the floor (y = 0.5)
    cut = extract_mesh(vol, keep_mask=keep)
    assert len(cut.vertices) < len(mesh.vertices)
    assert cut.vertices[:, 1].max() < 0.3
    with pytest.raises(EmptyResultError):
        extract_mesh(vol, keep_mask=np.zeros(vol.dims, bool))


def test_empty_volume_raises():
    vol = TSDFVolume.allocate(np.zeros(3), (10, 10, 10), TSDFParams(), device="cpu")
    with pytest.raises(EmptyResultError, match="no surface"):
        extract_mesh(vol)
    # Observed but all free space: no zero crossing.
    free = TSDFVolume.from_dense(np.zeros(3), 0.04, np.ones((10, 10, 10)), np.ones((10, 10, 10)))
    with pytest.raises(EmptyResultError):
        extract_mesh(free)


def test_mesh_edges():
    faces = np.array([[0, 1, 2], [2, 1, 3]])
    e = mesh_edges(faces)
    assert e.dtype == np.int32
    assert e.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    assert mesh_edges(np.zeros((0, 3), int)).shape == (0, 2)


def test_redkitchen_20_frames(redkitchen):
    from core.depth.sensor import depth_intrinsics, load_depth
    from core.readers import read_capture

    cap = read_capture(redkitchen)
    frames = cap.frames[::17][:20]
    depths = np.stack([load_depth(cap, f) for f in frames])
    Ks = np.stack([depth_intrinsics(f, f.depth_size) for f in frames])
    poses = np.stack([f.cam_to_world for f in frames])
    vol = fuse_tsdf(depths, Ks, poses, TSDFParams(voxel_size=0.04), device="cpu")
    mesh = extract_mesh(vol)
    assert len(mesh.vertices) > 5000
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    # A kitchen corner: a few metres across, inside the volume, within max depth of the cameras.
    assert ((hi - lo) > 1.0).all() and ((hi - lo) < 8.0).all()
    vol_lo = vol.origin
    vol_hi = vol.origin + (np.array(vol.dims) - 1) * vol.voxel_size
    assert (lo >= vol_lo - 1e-4).all() and (hi <= vol_hi + 1e-4).all()
    dist = np.linalg.norm(mesh.vertices[:, None] - poses[None, :, :3, 3], axis=2).min(1)
    assert dist.max() < 3.0 * 1.3 + 0.2
    assert torch.is_tensor(vol.tsdf)


def test_sample_features_matches_dense_trilinear(wall_floor):
    from core.fusion.meshing import _trilinear

    vol, _, _ = wall_floor
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, np.array(vol.dims) - 1, size=(500, 3))
    pts[:5] = np.array(vol.dims) - 1  # the far corner
    pts[5:10] = 0
    dense = _trilinear(vol.features.numpy(), pts)
    assert np.allclose(vol.sample_features(pts), dense, atol=1e-5)


def test_level_set_through_voxels_is_welded():
    """A plane exactly through a layer of voxels (TSDF 0 there): marching cubes puts a vertex on
    every cube edge ending there; the mesh must come out as one connected sheet without
    duplicate vertices."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    def check(t, normal):
        vol = TSDFVolume.from_dense(np.zeros(3), 0.04, t, np.ones_like(t))
        mesh = extract_mesh(vol)
        assert len(np.unique(mesh.vertices, axis=0)) == len(mesh.vertices)
        n = len(mesh.vertices)
        e = mesh.edges
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        assert connected_components(graph, directed=False)[0] == 1
        assert np.allclose(mesh.normals, normal, atol=1e-5)  # toward positive TSDF
        return mesh

    x, y, _ = np.meshgrid(np.arange(12), np.arange(10), np.arange(9), indexing="ij")
    mesh = check(((x - 5) / 3).clip(-1, 1).astype(np.float32), [1, 0, 0])
    assert np.allclose(mesh.vertices[:, 0], 5 * 0.04, atol=1e-6)
    # Diagonal: at a zero voxel both the +x and the +y edges put a vertex on it.
    mesh = check(((x + y - 9) / 3).clip(-1, 1).astype(np.float32), [0.5**0.5, 0.5**0.5, 0])
    assert np.allclose(mesh.vertices[:, 0] + mesh.vertices[:, 1], 9 * 0.04, atol=1e-6)


def test_smoothing_flattens_a_rough_wall_and_keeps_a_flat_one():
    """``smoothing`` (stereo depth, #15): a wall whose frames disagree by a few centimetres in
    patches (as stereo and completed depth do) comes out flatter, with normals closer to the
    wall's; a clean wall stays where it is; unobserved voxels stay unobserved."""
    from core.fusion.meshing import smooth_tsdf

    rng = np.random.default_rng(0)
    depths, Ks, poses = scene([WALL])
    rough = depths.copy()
    for i in range(len(rough)):  # 16x16-pixel patches offset by up to +-4 cm per frame
        bumps = rng.uniform(-0.04, 0.04, (H // 16, W // 16)).astype(np.float32)
        rough[i] += np.kron(bumps, np.ones((16, 16), np.float32)) * (rough[i] > 0)
    vol = fuse_tsdf(rough, Ks, poses, TSDFParams(), device="cpu")
    raw, smooth = extract_mesh(vol), extract_mesh(vol, smoothing=1.0)

    def spread(mesh):
        v, n = mesh.vertices.astype(np.float64), mesh.normals.astype(np.float64)
        mid = (np.abs(v[:, 0]) < 0.5) & (np.abs(v[:, 1]) < 0.4)
        return np.std(plane_dist(v[mid], WALL)), np.mean(n[mid] @ WALL[0] > np.cos(np.radians(10)))

    (d_raw, n_raw), (d_smooth, n_smooth) = spread(raw), spread(smooth)
    assert d_smooth < 0.8 * d_raw, (d_raw, d_smooth)
    assert n_smooth > n_raw + 0.05, (n_raw, n_smooth)

    clean = fuse_tsdf(depths, Ks, poses, TSDFParams(), device="cpu")
    mesh = extract_mesh(clean, smoothing=1.0)
    v = mesh.vertices.astype(np.float64)
    mid = (np.abs(v[:, 0]) < 0.5) & (np.abs(v[:, 1]) < 0.4)
    assert mid.sum() > 300 and np.abs(plane_dist(v[mid], WALL)).max() < 0.005

    t, w = clean.tsdf.numpy(), clean.weight.numpy()
    s = smooth_tsdf(t, w, 1.0)
    assert np.array_equal(s[w == 0], t[w == 0])
    assert (s >= -1).all() and (s <= 1).all()
