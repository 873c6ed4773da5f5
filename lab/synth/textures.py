"""Procedural texture images, made with numpy from a recipe dict (deterministic per recipe).

Both renderers use the same images: Cycles loads them as sRGB image textures, the numpy shader
samples them directly. Repeating textures are periodic (noise is synthesised in the Fourier domain
on integer frequencies), so tiling shows no seams. Rows run top to bottom as in any image file;
texture coordinate v = 0 is the bottom row, as in Blender.

Recipe ``type``: ``plain``, ``plaster``, ``wood``, ``tiles``, ``fabric``, ``carpet``, ``poster``,
``whiteboard``, ``screen``, ``window``, ``leaves``, ``metal``; plus ``color`` (sRGB 0..1) and
``seed``, and per type a few more keys (see :func:`make_texture`).
"""

from __future__ import annotations

import numpy as np

SIZE = 256


def _noise(rng: np.random.Generator, n: int, beta: float, stretch: tuple[float, float] = (1, 1),
           fmin: float = 1.0) -> np.ndarray:
    """Periodic noise of size n x n, power spectrum ~ f^-2beta, unit standard deviation."""
    f = np.fft.fftfreq(n) * n
    fy, fx = np.meshgrid(f, f, indexing="ij")
    r = np.sqrt((fx / stretch[0]) ** 2 + (fy / stretch[1]) ** 2)
    amp = np.where(r >= fmin, np.maximum(r, 1e-9) ** -beta, 0.0)
    spec = amp * (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n)))
    img = np.fft.ifft2(spec).real
    img -= img.mean()
    return img / (img.std() + 1e-12)


def _rgb(color) -> np.ndarray:
    return np.asarray(color, dtype=np.float64).reshape(1, 1, 3)


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _plain(rng, rec, n):
    return _rgb(rec["color"]) * (1 + rec.get("amp", 0.015) * _noise(rng, n, 1.0)[..., None])


def _plaster(rng, rec, n):
    fine = _noise(rng, n, 0.6, fmin=8)
    coarse = _noise(rng, n, 1.6)
    g = 1 + rec.get("amp", 0.08) * (0.35 * coarse + 0.65 * fine)
    return _rgb(rec["color"]) * g[..., None]


def _wood(rng, rec, n):
    y = np.arange(n)[:, None] / n
    warp = _noise(rng, n, 1.8)
    rings = rec.get("rings", 9)
    phase = rings * (y + 0.035 * warp)
    band = _smoothstep(0.2, 0.8, 0.5 + 0.5 * np.sin(2 * np.pi * phase))
    streak = _noise(rng, n, 0.8, stretch=(8.0, 0.6), fmin=2)
    a, b = _rgb(rec["color"]), _rgb(rec.get("color2", np.asarray(rec["color"]) * 0.8))
    img = a + (b - a) * band[..., None]
    return img * (1 + 0.07 * streak[..., None])


def _tiles(rng, rec, n):
    k = rec.get("count", 4)
    grout = rec.get("grout", 0.04)
    pos = np.arange(n) * k / n  # tile coordinate; for n a multiple of k, n // k pixels a tile
    idx = np.floor(pos).astype(np.int64)
    jitter = 1 + rec.get("jitter", 0.08) * rng.standard_normal((k, k))
    img = _rgb(rec["color"]) * jitter[idx[:, None], idx[None, :]][..., None]
    local = pos - idx
    line = (local < grout / 2) | (local > 1 - grout / 2)
    mask = line[:, None] | line[None, :]
    img = np.where(mask[..., None], _rgb(rec.get("grout_color", (0.55, 0.55, 0.52))), img)
    return img * (1 + 0.03 * _noise(rng, n, 0.7, fmin=6)[..., None])


def _fabric(rng, rec, n):
    k = rec.get("weave", 32)
    x = np.arange(n) / n
    warp = np.sin(2 * np.pi * k * x)[None, :] * np.sign(np.sin(np.pi * k * x))[:, None]
    g = 1 + 0.12 * warp + 0.1 * _noise(rng, n, 0.9, fmin=4) + 0.08 * _noise(rng, n, 1.5)
    return _rgb(rec["color"]) * g[..., None]


def _wallpaper(rng, rec, n):
    """Vertical stripes of two colours with a faint pattern: a papered wall."""
    k = rec.get("stripes", 12)
    x = np.arange(n) / n
    stripe = (np.floor(x * k) % 2)[None, :, None]
    a, b = _rgb(rec["color"]), _rgb(rec.get("color2", np.asarray(rec["color"]) * 0.85))
    img = a + (b - a) * stripe
    return img * (1 + 0.04 * _noise(rng, n, 0.8, fmin=6)[..., None])


def _carpet(rng, rec, n):
    g = 1 + 0.18 * _noise(rng, n, 0.3, fmin=20) + 0.1 * _noise(rng, n, 1.4)
    return _rgb(rec["color"]) * g[..., None]


def _leaves(rng, rec, n):
    a = _noise(rng, n, 0.9, fmin=3)
    b = _noise(rng, n, 1.5)
    base = _rgb(rec["color"])
    return base * (1 + 0.35 * a[..., None]) + 0.08 * b[..., None] * _rgb((0.3, 0.5, 0.1))


def _metal(rng, rec, n):
    brushed = _noise(rng, n, 0.5, stretch=(30.0, 0.5), fmin=2)
    return _rgb(rec["color"]) * (1 + 0.05 * brushed[..., None])


def _poster(rng, rec, n):
    yy, xx = np.mgrid[0:n, 0:n] / n
    c0, c1 = rng.uniform(0.1, 0.95, 3), rng.uniform(0.1, 0.95, 3)
    angle = rng.uniform(0, 2 * np.pi)
    t = np.clip(0.5 + (np.cos(angle) * (xx - 0.5) + np.sin(angle) * (yy - 0.5)), 0, 1)
    img = c0[None, None] + (c1 - c0)[None, None] * t[..., None]
    for _ in range(rng.integers(6, 16)):
        col = rng.uniform(0.0, 1.0, 3)
        kind = rng.integers(0, 4)
        cx, cy = rng.uniform(0.05, 0.95, 2)
        s = rng.uniform(0.04, 0.3)
        if kind == 0:
            mask = (xx - cx) ** 2 + (yy - cy) ** 2 < s ** 2
        elif kind == 1:
            mask = (abs(xx - cx) < s) & (abs(yy - cy) < s * rng.uniform(0.2, 1.5))
        elif kind == 2:
            mask = abs((xx - cx) * np.cos(angle) + (yy - cy) * np.sin(angle)) < s * 0.15
        else:  # text-like bars
            rows = (np.floor((yy - cy) / 0.025) % 2 == 0) & (abs(yy - cy) < s) & (abs(xx - cx) < s)
            mask = rows & (np.sin(xx * rng.uniform(80, 200)) > -0.3)
        img = np.where(mask[..., None], col[None, None], img)
    return img * (1 + 0.02 * _noise(rng, n, 0.5, fmin=10)[..., None])


def _whiteboard(rng, rec, n):
    img = np.full((n, n, 3), 0.93) * (1 + 0.01 * _noise(rng, n, 1.0)[..., None])
    yy, xx = np.mgrid[0:n, 0:n] / n
    for _ in range(rng.integers(3, 8)):
        col = [(0.1, 0.2, 0.7), (0.7, 0.1, 0.1), (0.05, 0.05, 0.05),
               (0.1, 0.5, 0.2)][rng.integers(4)]
        p = rng.uniform(0.1, 0.9, 2)
        d = rng.uniform(-1, 1, 2)
        for _ in range(rng.integers(3, 9)):
            q = np.clip(p + 0.15 * d, 0.05, 0.95)
            # Thick segment p -> q.
            seg = q - p
            L2 = float(seg @ seg) + 1e-12
            s = np.clip(((xx - p[0]) * seg[0] + (yy - p[1]) * seg[1]) / L2, 0, 1)
            dist = np.hypot(xx - p[0] - s * seg[0], yy - p[1] - s * seg[1])
            img = np.where((dist < 0.006)[..., None], np.asarray(col)[None, None], img)
            p, d = q, d + rng.normal(0, 0.7, 2)
    return img


def _screen(rng, rec, n):
    yy, xx = np.mgrid[0:n, 0:n] / n
    g = 0.04 + 0.05 * np.clip(1 - (xx + (1 - yy)) * 0.7, 0, 1)
    return np.repeat(g[..., None], 3, axis=2) * _rgb((0.9, 0.95, 1.0))


def _window(rng, rec, n):
    yy = np.mgrid[0:n, 0:n][0] / n
    sky = _rgb((0.55, 0.7, 0.95)) * (1 - yy[..., None]) + _rgb((0.92, 0.95, 1.0)) * yy[..., None]
    clouds = np.clip(_noise(rng, n, 1.4, stretch=(2.0, 1.0)), 0, None)[..., None]
    return sky + 0.12 * clouds


_MAKERS = {
    "plain": _plain, "plaster": _plaster, "wood": _wood, "tiles": _tiles, "fabric": _fabric,
    "carpet": _carpet, "poster": _poster, "whiteboard": _whiteboard, "screen": _screen,
    "window": _window, "leaves": _leaves, "metal": _metal, "wallpaper": _wallpaper,
}


def make_texture(recipe: dict) -> np.ndarray:
    """(SIZE, SIZE, 3) uint8 sRGB image for ``recipe``."""
    rng = np.random.default_rng(int(recipe.get("seed", 0)))
    n = int(recipe.get("size", SIZE))
    img = _MAKERS[recipe["type"]](rng, recipe, n)
    return np.clip(np.round(np.broadcast_to(img, (n, n, 3)) * 255), 0, 255).astype(np.uint8)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * np.power(c, 1 / 2.4) - 0.055)
