"""Box and guided filters over stacks of images (reflect-101 borders on every device).

On the CPU the box filter is OpenCV's (running sums, SIMD; much faster than torch's pooling
there); elsewhere torch's separable average pooling. Both give the same numbers up to rounding.
"""

from __future__ import annotations

import cv2
import torch
import torch.nn.functional as F


def box_filter(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Mean over the (2r+1)^2 window of each pixel of ``x`` (..., H, W), float32."""
    if radius <= 0:
        return x
    shape = x.shape
    k = 2 * radius + 1
    y = x.reshape(-1, shape[-2], shape[-1]).float()
    if y.device.type == "cpu":
        src = y.contiguous().numpy()
        out = torch.empty_like(y)
        dst = out.numpy()
        for i in range(len(src)):  # one image per call: OpenCV filters 2-D planes
            cv2.boxFilter(src[i], -1, (k, k), dst=dst[i], borderType=cv2.BORDER_REFLECT_101)
        return out.reshape(shape)
    y = F.pad(y[:, None], (radius, radius, radius, radius), mode="reflect")
    y = F.avg_pool2d(F.avg_pool2d(y, (1, k), stride=1), (k, 1), stride=1)
    return y.reshape(shape)


def normalize_local(image: torch.Tensor, radius: int, eps: float) -> torch.Tensor:
    """(image - local mean) / local standard deviation over (2r+1)^2 windows: after this a
    window's mean product of two images is their normalised cross-correlation (when they are
    aligned), and gain or offset between the images no longer matters."""
    mu = box_filter(image, radius)
    var = (box_filter(image * image, radius) - mu * mu).clamp_min(0)
    return (image - mu) / (var + eps).sqrt()


def local_std(image: torch.Tensor, radius: int) -> torch.Tensor:
    mu = box_filter(image, radius)
    return (box_filter(image * image, radius) - mu * mu).clamp_min(0).sqrt()


def guided_filter(p: torch.Tensor, guide: torch.Tensor, radius: int, eps: float) -> torch.Tensor:
    """He et al.'s guided filter of every slice of ``p`` (D, H, W) with the grey ``guide`` (H, W):
    a local linear model of the guide, so the smoothing stops at the guide's edges (the "fast
    cost-volume filtering" of Hosni et al. when ``p`` is a cost volume)."""
    mean_i = box_filter(guide, radius)
    var_i = box_filter(guide * guide, radius) - mean_i * mean_i
    mean_p = box_filter(p, radius)
    a = (box_filter(p * guide, radius) - mean_i * mean_p) / (var_i + eps)
    b = mean_p - a * mean_i
    return box_filter(a, radius) * guide + box_filter(b, radius)
