"""The keyframes a texture is baked from: colour (uint8), depth for visibility, cameras, and a
per-view sharpness score."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..capture import Capture, scale_intrinsics
from ..errors import MemoryBudgetError
from ..imageio import fit_width, load_color


@dataclass
class TextureViews:
    """Colour images (N of (h, w, 3) uint8 RGB) with their intrinsics, depth images (N, H, W)
    metres (0 invalid) with theirs, camera-to-world poses and a relative sharpness per view."""

    colors: list[np.ndarray]
    color_Ks: np.ndarray  # (N, 3, 3)
    depths: np.ndarray  # (N, H, W) float32
    depth_Ks: np.ndarray  # (N, 3, 3)
    poses: np.ndarray  # (N, 4, 4)
    names: list[str]
    sharpness: np.ndarray  # (N,) relative to the median view, clipped to 0.25..2
    edges: np.ndarray | None = None  # (N, H, W) bool: depth discontinuities (see depth_edges)

    def __post_init__(self) -> None:
        if self.edges is None:
            self.edges = depth_edges(self.depths)
        n = len(self.depths)  # computed once: the bake reads it per view
        self._far = self.depths.reshape(n, -1).max(axis=1) if n else np.zeros(0, np.float32)

    @property
    def far(self) -> np.ndarray:
        """(N,) the farthest valid depth of each view (nothing beyond can be seen)."""
        return self._far

    def __len__(self) -> int:
        return len(self.colors)

    def subset(self, keep) -> "TextureViews":
        keep = [int(i) for i in keep]
        return TextureViews([self.colors[i] for i in keep], self.color_Ks[keep],
                            self.depths[keep], self.depth_Ks[keep], self.poses[keep],
                            [self.names[i] for i in keep], relative_sharpness(
                                [self.colors[i] for i in keep]), self.edges[keep])


def load_views(keyframes: Capture, frames, max_width: int, budget_bytes: int) -> TextureViews:
    """The views of ``keyframes`` with the depth ``frames`` (core/depth/keyframes.py
    DepthFrames). Sensor depth is in the depth camera's pixels, so colour is warped into them
    (as the cues see it); multi-view stereo depth is in the colour camera's, so colour keeps its
    working resolution (``max_width``) and intrinsics of its own."""
    n = len(keyframes.frames)
    dsize = (frames.depths.shape[2], frames.depths.shape[1])
    csize = fit_width(keyframes.frames[0].color_size, max_width) if frames.color_camera \
        else dsize
    need = n * csize[0] * csize[1] * 3 + frames.depths.nbytes
    if need > budget_bytes / 2:
        raise MemoryBudgetError(
            f"texture baking: {n} keyframes of {csize[0]}x{csize[1]} colour need "
            f"{need / 2**30:.2f} GiB, over half the memory budget; lower --max-keyframes or "
            "--max-width")
    colors, color_Ks = [], []
    for frame, K in zip(keyframes.frames, frames.Ks):
        if frames.color_camera:
            rgb = load_color(frame, csize)
            colors.append(np.round(rgb * 255).astype(np.uint8))
            color_Ks.append(scale_intrinsics(K, dsize, csize))
        else:
            from ..depth.sensor import load_color_for_depth

            colors.append(load_color_for_depth(frame, dsize))
            color_Ks.append(np.asarray(K, np.float64))
    return TextureViews(colors, np.stack(color_Ks), frames.depths,
                        np.asarray(frames.Ks, np.float64), np.asarray(frames.poses, np.float64),
                        list(frames.names), relative_sharpness(colors))


def depth_edges(depths: np.ndarray, tolerance: float = 0.05, relative: float = 0.03
                ) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood spans more depth than the texel test allows (or touches
    invalid depth): a colour sampled there mixes the occluder's and the occluded surface's."""
    kernel = np.ones((3, 3), np.uint8)
    out = np.empty(depths.shape, bool)
    for i, d in enumerate(depths):
        hi = cv2.dilate(d, kernel)
        lo = cv2.erode(np.where(d > 0, d, np.float32(1e6)).astype(np.float32), kernel)
        out[i] = (hi - lo) > np.maximum(tolerance, relative * hi)
    return out


def relative_sharpness(colors: list[np.ndarray]) -> np.ndarray:
    """Variance of the Laplacian of each grey image (motion blur lowers it), over the median."""
    if not colors:
        return np.zeros(0)
    scores = np.array([cv2.Laplacian(cv2.cvtColor(c, cv2.COLOR_RGB2GRAY), cv2.CV_32F).var()
                       for c in colors], np.float64)
    med = float(np.median(scores)) or 1.0
    return np.clip(scores / med, 0.25, 2.0)
