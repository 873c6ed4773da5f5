"""Small triangle meshes built with numpy for the core tests."""

from __future__ import annotations

import numpy as np


def grid(origin, u, v, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """nu x nv vertices over origin + [0,1]u + [0,1]v, two triangles per cell, facing u x v."""
    origin, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    a, b = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    verts = origin + a.reshape(-1, 1) * u + b.reshape(-1, 1) * v
    idx = np.arange(nu * nv).reshape(nu, nv)
    q00, q10, q01, q11 = idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, 1:]
    faces = np.concatenate([np.stack([q00, q10, q11], -1).reshape(-1, 3),
                            np.stack([q00, q11, q01], -1).reshape(-1, 3)])
    return verts, faces
