"""Colour without Blender: numpy shading of the ray-cast hits with the same texture images.

Lambertian surfaces lit by the scene's lights (point lights radiate P / 4pi W/sr, area lights
P / pi cos(angle) W/sr), an ambient term standing in for the light bounced around the room (the
total power spread over the room's surface), emission, no shadows and no gloss. Rendered at
``supersample`` x the resolution and box-filtered down, so edges are anti-aliased the way a
path tracer's pixel filter does. Fast (a fraction of a second per frame) and deterministic; it is
the ``--renderer raster`` fallback and the exposure estimate for Cycles.
"""

from __future__ import annotations

import numpy as np

from .raycast import Geometry, cast, surface_groups
from .scene import Scene
from .textures import make_texture, srgb_to_linear


class TextureSet:
    """Linear-RGB float texture per material, made once per scene."""

    def __init__(self, scene: Scene):
        self.images = {name: srgb_to_linear(make_texture(m.texture) / 255.0)
                       for name, m in scene.materials.items()}

    def sample(self, material: str, uv: np.ndarray) -> np.ndarray:
        """Bilinear, repeating lookup; uv (k, 2) with v = 0 at the image's bottom row."""
        img = self.images[material]
        h, w = img.shape[:2]
        x = np.mod(uv[:, 0], 1.0) * w - 0.5
        y = (1.0 - np.mod(uv[:, 1], 1.0)) * h - 0.5
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0 % w, y0 % h
        x1, y1 = (x0 + 1) % w, (y0 + 1) % h
        return ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
                + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)


def room_area(scene: Scene) -> float:
    return sum(r.area for r in scene.rects if r.kind in ("floor", "ceiling", "wall"))


def radiance(geom: Geometry, textures: TextureSet, K: np.ndarray, pose: np.ndarray,
             size: tuple[int, int], supersample: int = 2) -> np.ndarray:
    """(H, W, 3) linear radiance seen by the camera."""
    w, h = size
    s = supersample
    Ks = np.diag([s, s, 1.0]) @ K
    Ks[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    Ks[1, 2] = (K[1, 2] + 0.5) * s - 0.5
    hits = cast(geom, Ks, pose, (w * s, h * s), shading=True)
    scene = geom.scene
    o = pose[:3, 3]
    n_pix = h * s * w * s
    albedo = np.zeros((n_pix, 3))
    emission = np.zeros(n_pix)
    mats = scene.surface_materials()
    uv = hits.uv.reshape(-1, 2)
    for surf, idx in surface_groups(hits.surface):
        mat = scene.materials[mats[surf]]
        albedo[idx] = textures.sample(mat.name, uv[idx])
        emission[idx] = mat.emission
    hit = hits.surface.ravel() >= 0
    P = o + np.where(hit, hits.depth.ravel(), 0.0)[:, None] * hits.rays.reshape(-1, 3)
    N = hits.normal.reshape(-1, 3)
    total_power = sum(li.power for li in scene.lights)
    E = np.full((n_pix, 3), total_power / max(room_area(scene), 1.0))
    for li in scene.lights:
        L = li.position - P
        d2 = np.maximum(np.einsum("ij,ij->i", L, L), 1e-4)
        ldir = L / np.sqrt(d2)[:, None]
        cos_s = np.clip(np.einsum("ij,ij->i", N, ldir), 0, None)
        if li.kind == "area":
            intensity = li.power / np.pi * np.clip(-(ldir @ li.direction), 0, None)
        else:
            intensity = li.power / (4 * np.pi)
        E += (intensity * cos_s / d2)[:, None] * np.asarray(li.color)
    out = np.where((emission > 0)[:, None], albedo * emission[:, None], albedo / np.pi * E)
    out[~hit] = 0.0
    out = out.reshape(h * s, w * s, 3)
    return out.reshape(h, s, w, s, 3).mean(axis=(1, 3))


def exposure_for(rad: list[np.ndarray], target: float = 0.18) -> float:
    """Exposure in stops that brings the median luminance of ``rad`` to ``target``."""
    lum = np.concatenate([(r @ np.array([0.2126, 0.7152, 0.0722])).ravel() for r in rad])
    med = float(np.median(lum))
    return float(np.log2(target / med)) if med > 0 else 0.0
