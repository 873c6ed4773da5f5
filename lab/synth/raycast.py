"""Analytic ray casting of a :class:`~lab.synth.scene.Scene` from a pinhole camera.

One ray per pixel centre (OpenCV convention: pixel (u, v) centre at (u, v)), its direction
``R @ K^-1 [u, v, 1]`` has camera z = 1, so the ray parameter ``t`` at a hit *is* the z-depth. Each
surface is intersected exactly (ray-plane for rects, quadrics for primitives) over the pixels of its
projected bounding box only, a z-buffer keeps the nearest hit. Loops run over surfaces, never over
pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Scene

NEAR = 1e-3
_RECT_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0))
_BOX_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5),
              (2, 6), (3, 7))


@dataclass
class Hits:
    """Per-pixel results of one frame, arrays of shape (H, W[, k])."""

    depth: np.ndarray  # float64 z-depth in metres, inf where the ray hits nothing
    surface: np.ndarray  # int32 surface index (rects, then primitives), -1 for nothing
    part: np.ndarray  # int8: 0 the surface itself, 1 / 2 a primitive's cap at z = 0 / z = 1
    normal: np.ndarray | None = None  # float64 world unit normals facing the camera
    uv: np.ndarray | None = None  # float64 texture coordinates
    rays: np.ndarray | None = None  # float64 world ray directions (camera z = 1)


class Geometry:
    """Arrays prepared once per scene."""

    def __init__(self, scene: Scene):
        self.scene = scene
        rects = scene.rects
        self.n_rects = len(rects)
        self.origin = np.array([r.origin for r in rects]).reshape(-1, 3)
        self.u = np.array([r.u for r in rects]).reshape(-1, 3)
        self.v = np.array([r.v for r in rects]).reshape(-1, 3)
        n = np.cross(self.u, self.v)
        self.normal = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.uu = np.einsum("ij,ij->i", self.u, self.u)
        self.vv = np.einsum("ij,ij->i", self.v, self.v)
        self.rect_corners = np.stack([r.corners() for r in rects]).reshape(-1, 4, 3)
        self.rect_uv_scale = np.array([r.uv_scale for r in rects], dtype=np.float64).reshape(-1, 2)
        self.prims = scene.prims
        self.prim_inv = [np.linalg.inv(p.axes) for p in scene.prims]
        self.prim_corners = [p.bounding_corners() for p in scene.prims]
        self.plane_ids = scene.surface_plane_ids()
        # A key per surface for visibility tests: the plane id for planes (pieces of one plane
        # are interchangeable), -2 - surface index for everything else.
        self.keys = np.where(self.plane_ids >= 0, self.plane_ids,
                             -2 - np.arange(len(self.plane_ids), dtype=np.int32)).astype(np.int32)


def pixel_rays(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions with z = 1 through the pixel centres."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = (u - K[0, 2] - K[0, 1] * (v - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def _bbox(points_cam: np.ndarray, edges, K: np.ndarray, size) -> tuple[int, int, int, int] | None:
    """Pixel bounding box (u0, u1, v0, v1 inclusive) of a convex shape given by its corners and
    edges in camera coordinates, clipped to z >= NEAR; None when it is wholly behind the camera."""
    z = points_cam[:, 2]
    pts = [points_cam[z >= NEAR]]
    for i, j in edges:
        if (z[i] >= NEAR) != (z[j] >= NEAR):
            s = (NEAR - z[i]) / (z[j] - z[i])
            pts.append((points_cam[i] + s * (points_cam[j] - points_cam[i]))[None])
    p = np.concatenate(pts)
    if len(p) == 0:
        return None
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    w, h = size
    u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 1
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w - 1), min(v1, h - 1)
    if u0 > u1 or v0 > v1:
        return None
    return u0, u1, v0, v1


def _prim_hit(p, inv: np.ndarray, o: np.ndarray, D: np.ndarray):
    """Nearest hit (t, part) of the rays o + t D (D: (..., 3)) with primitive ``p``."""
    ol = inv @ (o - p.centre)
    dl = D @ inv.T
    dx, dy, dz = dl[..., 0], dl[..., 1], dl[..., 2]
    ox, oy, oz = ol
    t_best = np.full(D.shape[:-1], np.inf)
    part = np.zeros(D.shape[:-1], np.int8)
    full = p.theta[1] - p.theta[0] >= 2 * np.pi - 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        if p.shape == "ellipsoid":
            a = np.einsum("...i,...i->...", dl, dl)
            b = dl @ ol
            c = ol @ ol - 1.0
            disc = b * b - a * c
            sq = np.sqrt(np.maximum(disc, 0.0))
            for t in ((-b - sq) / a, (-b + sq) / a):
                ok = (disc >= 0) & (t > NEAR) & (t < t_best)
                t_best = np.where(ok, t, t_best)
            return t_best, part
        k = p.r1 - p.r0
        rz = p.r0 + k * oz
        a = dx * dx + dy * dy - k * k * dz * dz
        b = ox * dx + oy * dy - k * dz * rz
        c = ox * ox + oy * oy - rz * rz
        disc = b * b - a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        valid_a = np.abs(a) > 1e-14
        for t in ((-b - sq) / a, (-b + sq) / a):
            z = oz + t * dz
            ok = valid_a & (disc >= 0) & (t > NEAR) & (z >= 0) & (z <= 1) & (t < t_best)
            if not full:
                th = np.mod(np.arctan2(oy + t * dy, ox + t * dx), 2 * np.pi)
                ok &= (th >= p.theta[0]) & (th <= p.theta[1])
            t_best = np.where(ok, t, t_best)
        for idx, (zc, r) in enumerate(((0.0, p.r0), (1.0, p.r1))):
            if not p.caps[idx]:
                continue
            t = (zc - oz) / dz
            x, y = ox + t * dx, oy + t * dy
            ok = (t > NEAR) & (x * x + y * y <= r * r) & (t < t_best)
            t_best = np.where(ok, t, t_best)
            part = np.where(ok, np.int8(idx + 1), part)
    return t_best, part


def cast(geom: Geometry, K: np.ndarray, cam_to_world: np.ndarray, size: tuple[int, int],
         shading: bool = True) -> Hits:
    """Ray-cast one frame. With ``shading`` also the normals and texture coordinates."""
    w, h = size
    R, o = cam_to_world[:3, :3], cam_to_world[:3, 3]
    rays = pixel_rays(K, size) @ R.T
    depth = np.full((h, w), np.inf)
    surface = np.full((h, w), -1, np.int32)
    part = np.zeros((h, w), np.int8)
    for i in range(geom.n_rects):
        box = _bbox((geom.rect_corners[i] - o) @ R, _RECT_EDGES, K, size)
        if box is None:
            continue
        u0, u1, v0, v1 = box
        D = rays[v0:v1 + 1, u0:u1 + 1]
        n = geom.normal[i]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (n @ (geom.origin[i] - o)) / (D @ n)
        rel = (o - geom.origin[i]) + t[..., None] * D
        a = (rel @ geom.u[i]) / geom.uu[i]
        b = (rel @ geom.v[i]) / geom.vv[i]
        zb = depth[v0:v1 + 1, u0:u1 + 1]
        ok = (t > NEAR) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1) & (t < zb)
        zb[ok] = t[ok]
        surface[v0:v1 + 1, u0:u1 + 1][ok] = i
    for j, p in enumerate(geom.prims):
        box = _bbox((geom.prim_corners[j] - o) @ R, _BOX_EDGES, K, size)
        if box is None:
            continue
        u0, u1, v0, v1 = box
        t, pt = _prim_hit(p, geom.prim_inv[j], o, rays[v0:v1 + 1, u0:u1 + 1])
        zb = depth[v0:v1 + 1, u0:u1 + 1]
        ok = t < zb
        zb[ok] = t[ok]
        surface[v0:v1 + 1, u0:u1 + 1][ok] = geom.n_rects + j
        part[v0:v1 + 1, u0:u1 + 1][ok] = pt[ok]
    hits = Hits(depth, surface, part, rays=rays)
    if shading:
        _shade_data(geom, hits, o)
    return hits


def surface_groups(surface: np.ndarray):
    """Yield ``(surface index, flat pixel indices)`` for each surface present (sorted once)."""
    flat = surface.ravel()
    order = np.argsort(flat, kind="stable")
    ids = flat[order]
    cuts = np.flatnonzero(np.diff(ids)) + 1
    for chunk in np.split(order, cuts):
        if len(chunk) and flat[chunk[0]] >= 0:
            yield int(flat[chunk[0]]), chunk


def _shade_data(geom: Geometry, hits: Hits, o: np.ndarray) -> None:
    h, w = hits.depth.shape
    normal = np.zeros((h * w, 3))
    uv = np.zeros((h * w, 2))
    rays = hits.rays.reshape(-1, 3)
    depth = hits.depth.ravel()
    part = hits.part.ravel()
    for s, idx in surface_groups(hits.surface):
        D = rays[idx]
        P = o + depth[idx, None] * D
        if s < geom.n_rects:
            rel = P - geom.origin[s]
            a = (rel @ geom.u[s]) / geom.uu[s]
            b = (rel @ geom.v[s]) / geom.vv[s]
            uv[idx] = np.stack([a, b], axis=1) * geom.rect_uv_scale[s]
            nrm = np.broadcast_to(geom.normal[s], P.shape)
        else:
            j = s - geom.n_rects
            p, inv = geom.prims[j], geom.prim_inv[j]
            L = (P - p.centre) @ inv.T
            g, tex = prim_local_normal_uv(p, L, part[idx])
            uv[idx] = tex * np.asarray(p.uv_scale)
            nrm = g @ inv  # (inv^T g) as row vectors
            nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
        flip = np.einsum("ij,ij->i", nrm, D) > 0
        normal[idx] = np.where(flip[:, None], -nrm, nrm)
    hits.normal, hits.uv = normal.reshape(h, w, 3), uv.reshape(h, w, 2)


def prim_local_normal_uv(p, L: np.ndarray, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local-frame gradient (unnormalised normal) and texture coordinates at local points ``L``
    (k, 3) of primitive ``p``; ``part`` as in :class:`Hits`. Shared with the tessellator."""
    x, y, z = L[:, 0], L[:, 1], L[:, 2]
    theta = np.mod(np.arctan2(y, x), 2 * np.pi)
    if p.shape == "ellipsoid":
        lat = np.arcsin(np.clip(z / np.maximum(np.linalg.norm(L, axis=1), 1e-12), -1, 1))
        return L.copy(), np.stack([theta / (2 * np.pi), lat / np.pi + 0.5], axis=1)
    k = p.r1 - p.r0
    g = np.stack([x, y, -k * (p.r0 + k * z)], axis=1)
    tex = np.stack([theta / (2 * np.pi), z], axis=1)
    rmax = max(p.r0, p.r1)
    for idx in (1, 2):
        m = part == idx
        if np.any(m):
            g[m] = (0.0, 0.0, -1.0 if idx == 1 else 1.0)
            tex[m] = np.stack([0.5 + 0.5 * x[m] / rmax, 0.5 + 0.5 * y[m] / rmax], axis=1)
    return g, tex
