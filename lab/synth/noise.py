"""A Kinect-like (structured light) depth sensor model applied to exact depth.

In this order:
- range: nothing closer than ``min_range`` or farther than ``max_range``;
- grazing angles: no return where the ray meets the surface at more than ~80 degrees from its
  normal, a rising chance of none from ~65 degrees;
- depth edges: pixels at a depth discontinuity (see :func:`depth_edges`) lose their value with
  probability ``edge_drop``, on a ragged band 1-2 pixels wide;
- axial noise: sigma(z) = 1.2 mm + 1.9 mm (z - 0.4 m)^2 (Nguyen, Izadi & Lovell 2012), half of it
  white and half spatially correlated over a few pixels;
- disparity quantisation: depth is snapped to the sensor's 1/8-pixel disparity steps
  (580 px focal length, 7.5 cm baseline), so steps grow as z^2 (~2.9 mm at 1 m, 2.6 cm at 3 m);
- dropouts: sparse single pixels and a few blotches, and surfaces whose material absorbs the
  projector's infrared (dark screens) return nothing with their ``ir_dropout`` chance, per blotch;
- the writer then rounds to millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, gaussian_filter, minimum_filter


@dataclass(frozen=True)
class SensorModel:
    min_range: float = 0.4
    max_range: float = 5.0
    grazing_start_deg: float = 65.0
    grazing_stop_deg: float = 80.0
    edge_jump: float = 0.04
    edge_drop: float = 0.85
    sigma0: float = 0.0012
    sigma2: float = 0.0019
    focal_px: float = 580.0
    baseline_m: float = 0.075
    subpixel: float = 1 / 8
    dropout: float = 0.003
    blotch: float = 0.01


def sigma(z: np.ndarray, model: SensorModel = SensorModel()) -> np.ndarray:
    """Axial noise standard deviation (m) at depth ``z`` (m)."""
    return model.sigma0 + model.sigma2 * (np.asarray(z) - 0.4) ** 2


def depth_edges(z: np.ndarray, jump: float) -> np.ndarray:
    """Pixels at a depth discontinuity. Inverse depth is affine in the pixel coordinates on any
    plane, so its second difference is zero on planes, small on curved surfaces and creases, and
    large across an occlusion edge; a slanted plane is never an edge however steep."""
    w = np.where(z > 0, 1.0 / np.maximum(z, 1e-6), 0.0)
    p = np.pad(w, 1, mode="edge")
    d2x = np.abs(p[1:-1, :-2] - 2 * w + p[1:-1, 2:])
    d2y = np.abs(p[:-2, 1:-1] - 2 * w + p[2:, 1:-1])
    edge = np.maximum(d2x, d2y) > jump * w
    return edge | ((z > 0) & (minimum_filter(w, size=3) == 0))  # next to no depth


def apply_sensor_noise(depth: np.ndarray, cos_incidence: np.ndarray, rng: np.random.Generator,
                       ir_dropout: np.ndarray | None = None,
                       model: SensorModel = SensorModel()) -> np.ndarray:
    """Noisy depth (m, 0 = no return) from exact ``depth`` (m, 0 or inf = nothing).

    ``cos_incidence``: |cos| of the angle between each pixel's ray and the surface normal.
    ``ir_dropout``: per-pixel chance that the surface returns nothing (material property).
    """
    h, w = depth.shape
    z = np.where(np.isfinite(depth), depth, 0.0)
    valid = (z >= model.min_range) & (z <= model.max_range)

    ang = np.rad2deg(np.arccos(np.clip(cos_incidence, 0.0, 1.0)))
    p_graze = np.clip((ang - model.grazing_start_deg)
                      / (model.grazing_stop_deg - model.grazing_start_deg), 0, 1)
    valid &= rng.random((h, w)) >= p_graze ** 2

    edge = depth_edges(z, model.edge_jump)
    band = edge | (binary_dilation(edge) & (rng.random((h, w)) < 0.5))
    valid &= ~(band & (rng.random((h, w)) < model.edge_drop))

    white = rng.standard_normal((h, w))
    corr = gaussian_filter(rng.standard_normal((h, w)), 1.5)
    corr /= corr.std() + 1e-12
    noisy = z + sigma(z, model) * (np.sqrt(0.5) * white + np.sqrt(0.5) * corr)

    fb = model.focal_px * model.baseline_m
    disp = fb / np.maximum(noisy, 1e-6)
    disp = np.round(disp / model.subpixel) * model.subpixel
    noisy = fb / np.maximum(disp, 1e-9)

    valid &= rng.random((h, w)) >= model.dropout
    blob = gaussian_filter(rng.standard_normal((h, w)), 4.0)
    blob /= blob.std() + 1e-12
    blot = blob > np.quantile(blob, 1 - model.blotch) if model.blotch > 0 else np.zeros_like(valid)
    valid &= ~blot
    if ir_dropout is not None:
        patch = gaussian_filter(rng.standard_normal((h, w)), 3.0)
        patch = 0.5 + 0.5 * np.tanh(patch / (patch.std() + 1e-12))  # ~uniform in (0, 1), blotchy
        valid &= patch >= ir_dropout
    return np.where(valid, noisy, 0.0)
