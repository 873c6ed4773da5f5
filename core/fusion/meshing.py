"""Mesh extraction from a fused TSDF volume (marching cubes at level 0).

Only cubes whose eight corner voxels are all observed (weight > ``min_weight`` and, when given,
inside ``keep_mask``) produce triangles, so no surface appears at the boundary of observed space
(the back of the truncation band, the edge of what the cameras saw, the edge of a removed
non-planar region). Vertices are in world metres, faces are wound so that their normals point
toward positive TSDF (free space, the camera side), and vertex normals are the normalised
area-weighted sums of the face normals.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from skimage.measure import marching_cubes

from ..errors import EmptyResultError


@dataclass
class Mesh:
    vertices: np.ndarray  # (V, 3) float32, world metres
    faces: np.ndarray  # (F, 3) int32, counter-clockwise seen from the normal side
    normals: np.ndarray  # (V, 3) float32, unit, toward free space
    edges: np.ndarray  # (E, 2) int32, unique, i < j
    features: np.ndarray | None = None  # (V, C) float32, the volume's feature channels

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) int32 with i < j of triangles ``faces`` (F, 3)."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return np.zeros((0, 2), dtype=np.int32)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    e = e[e[:, 0] != e[:, 1]]
    n = int(faces.max()) + 1
    key = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([key // n, key % n], 1).astype(np.int32)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalised face normals (F, 3) float64 (length = twice the triangle area)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def _accumulate_normals(n: int, faces: np.ndarray, fn: np.ndarray) -> np.ndarray:
    idx = np.asarray(faces, dtype=np.int64).reshape(-1)
    w = np.repeat(fn, 3, axis=0)  # each face's normal once per corner, in idx order
    vn = np.stack([np.bincount(idx, weights=w[:, k], minlength=n) for k in range(3)], 1)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return (vn / np.maximum(norm, 1e-12)).astype(np.float32)


def _trilinear(grid: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of ``grid`` (C, X, Y, Z) at fractional indices ``pts`` (V, 3)."""
    dims = np.array(grid.shape[1:])
    p = np.clip(pts, 0, dims - 1)
    i0 = np.minimum(np.floor(p).astype(np.int64), dims - 2).clip(min=0)
    f = p - i0
    out = np.zeros((grid.shape[0], len(p)), dtype=np.float64)
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1 - f[:, 2]
                ix = np.minimum(i0[:, 0] + dx, dims[0] - 1)
                iy = np.minimum(i0[:, 1] + dy, dims[1] - 1)
                iz = np.minimum(i0[:, 2] + dz, dims[2] - 1)
                out += grid[:, ix, iy, iz] * (wx * wy * wz)
    return out.T.astype(np.float32)


def _to_numpy(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def extract_mesh(volume, keep_mask=None, min_weight: float = 0.0,
                 smoothing: float = 0.0) -> Mesh:
    """Triangle mesh of the zero level set of ``volume`` (a :class:`core.fusion.tsdf.TSDFVolume`).

    ``keep_mask`` (X, Y, Z) bool: voxels allowed in the mesh (e.g. planar probability >= 0.25);
    removed voxels are treated as unobserved. A voxel is observed when its weight exceeds
    ``min_weight``. ``smoothing`` > 0: the TSDF is first smoothed by a Gaussian of that many
    voxels (standard deviation), weighted by the fusion weights so that only observed voxels
    contribute (:func:`smooth_tsdf`; for rough stereo surfaces). Raises EmptyResultError when
    there is no surface.
    """
    tsdf = _to_numpy(volume.tsdf).astype(np.float32, copy=False)
    weight = _to_numpy(volume.weight)
    observed = weight > min_weight
    if smoothing > 0:
        tsdf = smooth_tsdf(tsdf, np.where(observed, weight, 0).astype(np.float32), smoothing)
    del weight
    if keep_mask is not None:
        keep_mask = _to_numpy(keep_mask).astype(bool, copy=False)
        if keep_mask.shape != observed.shape:
            raise ValueError(f"keep_mask must be {observed.shape}, got {keep_mask.shape}")
        observed &= keep_mask
    if min(observed.shape) < 2 or not observed.any():
        raise EmptyResultError(_EMPTY)
    # A cube (x, y, z) .. (x+1, y+1, z+1) may hold triangles only when its 8 corners are all
    # observed and change sign. scikit-image counts a value equal to the level as below it.
    neg = tsdf <= 0
    cube = _cube_all(observed)
    cube &= _cube_any(neg)
    cube &= ~_cube_all(neg)
    del observed, neg
    if not cube.any():
        raise EmptyResultError(_EMPTY)
    # Crop to the cubes that can hold triangles.
    nz = [np.nonzero(cube.any(axis=axes))[0] for axes in ((1, 2), (0, 2), (0, 1))]
    lo = np.array([a[0] for a in nz])
    hi = np.array([a[-1] for a in nz]) + 2  # exclusive, in voxels (a cube spans 2 voxels)
    sub = tuple(slice(a, b) for a, b in zip(lo, hi))
    vol = np.ascontiguousarray(tsdf[sub])
    mask = np.zeros(vol.shape, dtype=bool)
    o = _mask_offset()
    mask[o:o + vol.shape[0] - 1, o:o + vol.shape[1] - 1, o:o + vol.shape[2] - 1] = \
        cube[sub][: vol.shape[0] - 1, : vol.shape[1] - 1, : vol.shape[2] - 1]
    del cube
    try:
        verts, faces, _, _ = marching_cubes(vol, level=0.0, mask=mask, allow_degenerate=True,
                                            gradient_direction="ascent")
    except (RuntimeError, ValueError):
        raise EmptyResultError(_EMPTY) from None
    verts = verts.astype(np.float64) + lo  # voxel index coordinates of the full volume
    faces = faces.astype(np.int64)

    # Several vertices coincide where the level set passes exactly through a voxel (a vertex
    # of marching cubes at a grid point, once per cube edge there): weld those so the mesh stays
    # connected, then drop degenerate faces (repeated vertex or zero area) and unreferenced
    # vertices.
    at_grid = np.nonzero((verts == np.round(verts)).all(axis=1))[0]
    if len(at_grid) > 1:
        g = np.round(verts[at_grid]).astype(np.int64)
        key = (g[:, 0] * (tsdf.shape[1] + 1) + g[:, 1]) * (tsdf.shape[2] + 1) + g[:, 2]
        _, first, inv = np.unique(key, return_index=True, return_inverse=True)
        remap = np.arange(len(verts))
        remap[at_grid] = at_grid[first[inv.reshape(-1)]]
        faces = remap[faces]
    fn = face_normals(verts, faces)
    good = ((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
            & (faces[:, 0] != faces[:, 2]))
    good &= np.einsum("ij,ij->i", fn, fn) > 1e-24
    faces, fn = faces[good], fn[good]
    if len(faces) == 0:
        raise EmptyResultError(_EMPTY)
    used = np.zeros(len(verts), dtype=bool)
    used[faces.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    verts = verts[used]
    faces = remap[faces]

    # Faces face positive TSDF with gradient_direction="ascent"; checked against the TSDF
    # gradient at (a sample of) the face centroids in case a scikit-image version winds them
    # the other way.
    probe = slice(None, None, max(1, len(faces) // 4096))
    grad = _tsdf_gradient(tsdf, verts[faces[probe]].mean(axis=1))
    if float(np.einsum("ij,ij->", fn[probe], grad)) < 0:
        faces = faces[:, ::-1].copy()
        fn = -fn
    del tsdf

    features = None
    if getattr(volume, "n_features", 0):
        if hasattr(volume, "sample_features"):
            features = volume.sample_features(verts)
        else:
            features = _trilinear(_to_numpy(volume.features), verts)

    origin = np.asarray(volume.origin, dtype=np.float64).reshape(3)
    world = (origin + verts * float(volume.voxel_size)).astype(np.float32)
    normals = _accumulate_normals(len(verts), faces, fn)  # same directions in voxel units
    faces = faces.astype(np.int32)
    return Mesh(vertices=world, faces=faces, normals=normals, edges=mesh_edges(faces),
                features=features)


def smooth_tsdf(tsdf: np.ndarray, weight: np.ndarray, sigma: float) -> np.ndarray:
    """``tsdf`` (X, Y, Z) smoothed by a Gaussian of ``sigma`` voxels, each voxel's value the
    ``weight``-weighted average of its neighbours' (normalised convolution: unobserved voxels,
    weight 0, do not pull their neighbours toward +1); unobserved voxels keep their value."""
    from scipy.ndimage import gaussian_filter

    t = np.asarray(tsdf, dtype=np.float32)
    w = np.asarray(weight, dtype=np.float32)
    num = gaussian_filter(t * w, sigma, mode="constant", truncate=2.0)
    den = gaussian_filter(w, sigma, mode="constant", truncate=2.0)
    out = t.copy()
    ok = (w > 0) & (den > 1e-6)
    out[ok] = num[ok] / den[ok]
    return out


def _cube_all(a: np.ndarray) -> np.ndarray:
    """(X-1, Y-1, Z-1): all 8 corners of each cube set (separably, 3 ANDs)."""
    a = a[:-1] & a[1:]
    a = a[:, :-1] & a[:, 1:]
    return a[:, :, :-1] & a[:, :, 1:]


def _cube_any(a: np.ndarray) -> np.ndarray:
    """(X-1, Y-1, Z-1): any of the 8 corners of each cube set."""
    a = a[:-1] | a[1:]
    a = a[:, :-1] | a[:, 1:]
    return a[:, :, :-1] | a[:, :, 1:]


@functools.lru_cache(maxsize=1)
def _mask_offset() -> int:
    """Which corner of a cube skimage's ``mask`` is read at: 0 (lower) or 1 (upper).

    scikit-image 0.26 reads ``mask[x + 1, y + 1, z + 1]`` for the cube at ``(x, y, z)``; probed
    once on a 3x3x3 volume rather than assumed, since the documentation does not say.
    """
    probe = np.broadcast_to(np.array([-1.0, 1.0, 1.0], np.float32), (3, 3, 3)).copy()
    mask = np.zeros((3, 3, 3), dtype=bool)
    mask[1, 1, 1] = True  # upper corner of cube (0, 0, 0), lower corner of cube (1, 1, 1)
    # Only cube (0, 0, 0) crosses the level: a surface means the upper corner is read.
    try:
        marching_cubes(probe, level=0.0, mask=mask)
    except (RuntimeError, ValueError):
        return 0
    return 1


def _tsdf_gradient(tsdf: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Central-difference TSDF gradient (V, 3) at the voxels nearest ``pts`` (fractional
    indices)."""
    dims = np.array(tsdf.shape)
    i = np.clip(np.rint(pts).astype(np.int64), 1, dims - 2)
    g = np.zeros((len(pts), 3))
    for a in range(3):
        ip, im = i.copy(), i.copy()
        ip[:, a] += 1
        im[:, a] -= 1
        g[:, a] = tsdf[ip[:, 0], ip[:, 1], ip[:, 2]] - tsdf[im[:, 0], im[:, 1], im[:, 2]]
    return g


_EMPTY = ("the fused volume has no surface: check the depth scale and the maximum depth, and that "
          "the cameras see something within it")
