"""Ground truth: the plane table and per-vertex visibility of the ground-truth mesh."""

from __future__ import annotations

import numpy as np

from .raycast import Geometry, Hits
from .scene import Scene


def planes_table(scene: Scene) -> list[dict]:
    """One entry per plane id: unit ``normal`` (towards the side it is seen from), ``offset`` d
    with n . x + d = 0, total ``area`` (m^2) of its rects, ``centroid`` (area-weighted),
    ``kind``."""
    out = []
    for pid, kind in enumerate(scene.plane_kinds):
        rects = [r for r in scene.rects if r.plane_id == pid]
        if not rects:
            continue
        n = rects[0].normal
        areas = np.array([r.area for r in rects])
        centres = np.array([r.origin + 0.5 * (r.u + r.v) for r in rects])
        centroid = (areas[:, None] * centres).sum(0) / areas.sum()
        out.append({"id": pid, "normal": [round(float(x), 12) for x in n],
                    "offset": round(float(-n @ rects[0].origin), 12),
                    "area": round(float(areas.sum()), 9),
                    "centroid": [round(float(x), 9) for x in centroid], "kind": kind})
    return out


class Visibility:
    """Marks the ground-truth vertices seen by at least one frame.

    A vertex counts as seen when one of the four pixel centres around its projection looks at the
    same surface (same plane id; the same primitive or clutter rect otherwise) at a depth within
    2 cm + 2 % of the vertex's own. Comparing surfaces as well as depths keeps a wall behind a
    poster 5 mm in front of it from counting as seen.
    """

    def __init__(self, vertices: np.ndarray, surface: np.ndarray, geom: Geometry):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.key = geom.keys[surface]
        self.pixel_key = np.append(geom.keys, np.int32(-1))  # index -1 (nothing) maps to -1
        self.visible = np.zeros(len(vertices), bool)

    def update(self, hits: Hits, K: np.ndarray, pose: np.ndarray) -> None:
        h, w = hits.depth.shape
        R, o = pose[:3, :3], pose[:3, 3]
        Xc = (self.vertices - o) @ R
        z = Xc[:, 2]
        front = z > 1e-3
        zs = np.where(front, z, 1.0)
        u = K[0, 0] * Xc[:, 0] / zs + K[0, 1] * Xc[:, 1] / zs + K[0, 2]
        v = K[1, 1] * Xc[:, 1] / zs + K[1, 2]
        front &= (u > -1) & (u < w) & (v > -1) & (v < h)
        idx = np.nonzero(front & ~self.visible)[0]
        if len(idx) == 0:
            return
        keys = self.pixel_key[hits.surface]
        u0, v0 = np.floor(u[idx]).astype(int), np.floor(v[idx]).astype(int)
        seen = np.zeros(len(idx), bool)
        tol = 0.02 + 0.02 * z[idx]
        for du in (0, 1):
            for dv in (0, 1):
                uu, vv = u0 + du, v0 + dv
                ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
                uu, vv = np.clip(uu, 0, w - 1), np.clip(vv, 0, h - 1)
                seen |= (ok & (keys[vv, uu] == self.key[idx])
                         & (np.abs(hits.depth[vv, uu] - z[idx]) < tol))
        self.visible[idx[seen]] = True
