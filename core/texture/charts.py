"""One texture chart per plane: a metric grid in the plane's own orthonormal basis.

A plane's basis (core/polygons/outline.py ``plane_basis``) maps it to 2-D without distortion, so
its UVs follow from any point on it: they survive simplification, gap closing and merging, which
move vertices but keep them on the plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import MemoryBudgetError
from ..polygons.outline import plane_basis


@dataclass
class Chart:
    """A plane's texture grid: texel (row r, col c) has its centre at
    ``origin + (c + 0.5) * texel * u_axis + (height - r - 0.5) * texel * v_axis``: row 0 is the
    image's top, UV (0, 0) its bottom-left corner (Blender's convention)."""

    plane_id: int
    normal: np.ndarray  # (3,) unit
    offset: float  # n . x + d = 0
    origin: np.ndarray  # (3,) world point at UV (0, 0)
    u_axis: np.ndarray  # (3,) unit
    v_axis: np.ndarray  # (3,) unit, u x v = normal
    width: int
    height: int
    texel: float  # metres per texel
    footprint: np.ndarray  # (height, width) bool: texels the plane's triangles cover
    region: np.ndarray  # (height, width) bool: texels baked (footprint and a margin)

    @property
    def texels(self) -> int:
        return self.width * self.height

    def points(self, mask: np.ndarray) -> np.ndarray:
        """World centres (N, 3) float32 of the texels where ``mask`` (height, width) is set."""
        rows, cols = np.nonzero(mask)
        s = (cols + 0.5) * self.texel
        t = (self.height - rows - 0.5) * self.texel
        p = self.origin + s[:, None] * self.u_axis + t[:, None] * self.v_axis
        return p.astype(np.float32)

    def uv(self, points: np.ndarray) -> np.ndarray:
        """UVs (N, 2) in 0..1 over the image of world points (N, 3) on the plane."""
        d = np.asarray(points, np.float64) - self.origin
        return np.stack([d @ self.u_axis / (self.width * self.texel),
                         d @ self.v_axis / (self.height * self.texel)], axis=1)


def plane_chart(plane_id: int, normal, offset: float, vertices: np.ndarray, faces: np.ndarray,
                texel: float, margin: float) -> Chart:
    """The chart of one plane from its triangles (``faces`` index ``vertices``), at ``texel``
    metres, with ``margin`` metres baked around the triangles (for Close Gaps' extensions)."""
    n = np.asarray(normal, np.float64)
    n /= np.linalg.norm(n)
    u, v = plane_basis(n)
    base = -float(offset) * n
    st = (np.asarray(vertices, np.float64) - base) @ np.stack([u, v], axis=1)
    pad = margin + 2 * texel
    lo, hi = st.min(axis=0) - pad, st.max(axis=0) + pad
    width, height = (int(math.ceil(x)) for x in (hi - lo) / texel)
    origin = base + lo[0] * u + lo[1] * v
    footprint = _rasterize(st - lo, faces, width, height, texel)
    grow = int(math.ceil(margin / texel))
    region = footprint if grow == 0 else cv2.dilate(
        footprint.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))).astype(bool)
    return Chart(plane_id, n, float(offset), origin, u, v, width, height, texel, footprint,
                 region)


def check_budget(sizes: list[tuple[int, int, int]], texel: float, max_side: int,
                 max_texels: int) -> None:
    """Refuse charts over the per-plane side or the total texel budget, naming the plane and the
    texel size that would fit. ``sizes``: (plane id, width, height) per plane."""
    for pid, w, h in sizes:
        if max(w, h) > max_side:
            fit = texel * max(w, h) / max_side
            raise MemoryBudgetError(
                f"plane {pid} needs a {w}x{h} texture at {texel * 100:g} cm texels, over the "
                f"{max_side} texel limit per side; use --texel {_round_up(fit)} or larger")
    total = sum(w * h for _, w, h in sizes)
    if total > max_texels:
        fit = texel * math.sqrt(total / max_texels)
        raise MemoryBudgetError(
            f"the planes need {total / 1e6:.1f} M texels at {texel * 100:g} cm, over the budget "
            f"of {max_texels / 1e6:.0f} M; use --texel {_round_up(fit)} or larger")


def _round_up(x: float) -> str:
    return f"{math.ceil(x * 1000 * 1.01) / 1000:g}"


def _rasterize(st: np.ndarray, faces: np.ndarray, width: int, height: int,
               texel: float) -> np.ndarray:
    """Texels covered by the triangles (plane coordinates ``st`` from the chart's corner)."""
    mask = np.zeros((height, width), np.uint8)
    if len(faces):
        shift = 4
        px = np.stack([st[:, 0] / texel, height - st[:, 1] / texel], axis=1) - 0.5
        tri = np.round(px[faces] * (1 << shift)).astype(np.int32)  # (F, 3, 2)
        cv2.fillPoly(mask, list(tri), 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)
