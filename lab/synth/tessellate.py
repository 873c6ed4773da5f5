"""Triangle meshes of a scene's surfaces: the fine ground-truth mesh and the renderer's meshes.

Vertices lie exactly on the analytic surfaces the ray caster intersects. Texture coordinates
follow the conventions of :mod:`lab.synth.scene` (seams get duplicated vertices).
"""

from __future__ import annotations

import numpy as np

from .raycast import prim_local_normal_uv
from .scene import Primitive, Rect, Scene


def _grid_faces(nu: int, nv: int, offset: int = 0) -> np.ndarray:
    """Two triangles per cell of a (nu + 1) x (nv + 1) vertex grid indexed i * (nv + 1) + j."""
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = (i * (nv + 1) + j).ravel()
    b, c, d = a + (nv + 1), a + (nv + 1) + 1, a + 1
    return np.concatenate([np.stack([a, b, c], 1),
                           np.stack([a, c, d], 1)]).astype(np.int64) + offset


def rect_grid(r: Rect, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    nu = max(1, int(np.ceil(np.linalg.norm(r.u) / spacing)))
    nv = max(1, int(np.ceil(np.linalg.norm(r.v) / spacing)))
    a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    V = r.origin + a.reshape(-1, 1) * r.u + b.reshape(-1, 1) * r.v
    return V, _grid_faces(nu, nv)


def _circumference(p: Primitive) -> float:
    return 2 * np.pi * max(np.linalg.norm(p.axes[:, 0]), np.linalg.norm(p.axes[:, 1])) * \
        (1.0 if p.shape == "ellipsoid" else max(p.r0, p.r1))


def prim_mesh(p: Primitive, n_theta: int, n_z: int, n_rings: int):
    """(V, F, UV, N) of primitive ``p`` in world coordinates: side (or sphere) then caps."""
    parts = []
    t0, t1 = p.theta
    theta = np.linspace(t0, t1, n_theta + 1)
    if p.shape == "ellipsoid":
        lat = np.linspace(-np.pi / 2, np.pi / 2, n_z + 1)
        T, Lt = np.meshgrid(theta, lat, indexing="ij")
        L = np.stack([np.cos(Lt) * np.cos(T), np.cos(Lt) * np.sin(T), np.sin(Lt)],
                     -1).reshape(-1, 3)
        uv = np.stack([T / (2 * np.pi), Lt / np.pi + 0.5], -1).reshape(-1, 2)
        parts.append((L, _grid_faces(n_theta, n_z), uv, L.copy()))
    else:
        z = np.linspace(0, 1, n_z + 1)
        T, Z = np.meshgrid(theta, z, indexing="ij")
        R = p.r0 + (p.r1 - p.r0) * Z
        L = np.stack([R * np.cos(T), R * np.sin(T), Z], -1).reshape(-1, 3)
        uv = np.stack([T / (2 * np.pi), Z], -1).reshape(-1, 2)
        g, _ = prim_local_normal_uv(p, L, np.zeros(len(L), np.int8))
        parts.append((L, _grid_faces(n_theta, n_z), uv, g))
        rmax = max(p.r0, p.r1)
        for idx, (zc, r) in enumerate(((0.0, p.r0), (1.0, p.r1))):
            if not p.caps[idx]:
                continue
            rho = np.linspace(0, 1, n_rings + 1)
            T, Rh = np.meshgrid(theta, rho, indexing="ij")
            L = np.stack([r * Rh * np.cos(T), r * Rh * np.sin(T), np.full_like(T, zc)],
                         -1).reshape(-1, 3)
            uv = np.stack([0.5 + 0.5 * L[:, 0] / rmax, 0.5 + 0.5 * L[:, 1] / rmax], -1)
            g = np.tile([0.0, 0.0, -1.0 if idx == 0 else 1.0], (len(L), 1))
            parts.append((L, _grid_faces(n_theta, n_rings), uv, g))
    Vs, Fs, UVs, Ns, off = [], [], [], [], 0
    inv = np.linalg.inv(p.axes)
    for L, F, uv, g in parts:
        Vs.append(p.centre + L @ p.axes.T)
        Fs.append(F + off)
        UVs.append(uv * np.asarray(p.uv_scale))
        n = g @ inv
        Ns.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12))
        off += len(L)
    return np.concatenate(Vs), np.concatenate(Fs), np.concatenate(UVs), np.concatenate(Ns)


def _prim_resolution(p: Primitive, spacing: float) -> tuple[int, int, int]:
    span = (p.theta[1] - p.theta[0]) / (2 * np.pi)
    n_theta = int(np.clip(np.ceil(_circumference(p) * span / spacing), 8, 512))
    if p.shape == "ellipsoid":
        n_z = int(np.clip(np.ceil(_circumference(p) / 2 / spacing), 6, 256))
    else:
        n_z = int(np.clip(np.ceil(np.linalg.norm(p.axes[:, 2]) / spacing), 1, 256))
    n_rings = int(np.clip(np.ceil(_circumference(p) / (2 * np.pi) / spacing), 1, 64))
    return n_theta, n_z, n_rings


def gt_mesh(scene: Scene, spacing: float = 0.02):
    """The ground-truth mesh: every surface at about ``spacing`` vertex spacing.

    Returns vertices (V, 3), faces (F, 3), plane_id (V,) int32 (-1 for primitives) and the
    surface index (V,) int32 of each vertex (see :class:`lab.synth.raycast.Geometry`).
    """
    Vs, Fs, ids, surf, off = [], [], [], [], 0
    for i, r in enumerate(scene.rects):
        V, F = rect_grid(r, spacing)
        (Vs.append(V), Fs.append(F + off), ids.append(np.full(len(V), r.plane_id)),
         surf.append(np.full(len(V), i)))
        off += len(V)
    for j, p in enumerate(scene.prims):
        V, F, _, _ = prim_mesh(p, *_prim_resolution(p, spacing))
        Vs.append(V), Fs.append(F + off), ids.append(np.full(len(V), -1))
        surf.append(np.full(len(V), len(scene.rects) + j))
        off += len(V)
    return (np.concatenate(Vs), np.concatenate(Fs).astype(np.int32),
            np.concatenate(ids).astype(np.int32),
            np.concatenate(surf).astype(np.int32))


def render_meshes(scene: Scene) -> list[dict]:
    """Meshes for the renderer, one per (material, smooth) group: ``v`` (n, 3), ``f`` (m, 3),
    ``uv`` (n, 2) per vertex, ``n`` (n, 3) vertex normals (smooth groups only)."""
    groups: dict[tuple[str, bool], list] = {}
    for r in scene.rects:
        V = r.corners()
        su, sv = r.uv_scale
        uv = np.array([[0, 0], [su, 0], [su, sv], [0, sv]], float)
        F = np.array([[0, 1, 2], [0, 2, 3]])
        N = np.tile(r.normal, (4, 1))
        groups.setdefault((r.material, False), []).append((V, F, uv, N))
    for p in scene.prims:
        # Fine enough that the silhouette is within ~0.1 mm of the analytic surface.
        n_theta = int(np.clip(np.ceil(_circumference(p) / 0.01), 24, 256))
        n_z = 1 if p.shape != "ellipsoid" else max(n_theta // 2, 12)
        groups.setdefault((p.material, True), []).append(prim_mesh(p, n_theta, n_z, 1))
    out = []
    for (mat, smooth), parts in groups.items():
        off, Vs, Fs, UVs, Ns = 0, [], [], [], []
        for V, F, uv, N in parts:
            Vs.append(V), Fs.append(F + off), UVs.append(uv), Ns.append(N)
            off += len(V)
        out.append({"material": mat, "smooth": smooth, "v": np.concatenate(Vs),
                    "f": np.concatenate(Fs),
                    "uv": np.concatenate(UVs), "n": np.concatenate(Ns)})
    return out
