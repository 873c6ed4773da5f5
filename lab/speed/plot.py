"""The scaling plot (PNG, drawn with OpenCV, already a dependency): seconds per stage against the
number of frames, one panel per voxel size (log scale), and peak memory in a last panel."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from .scaling import STAGES

W, H, MARGIN = 460, 380, (70, 30, 30, 60)  # panel size; left, top, right, bottom margins
COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
          (140, 86, 75), (227, 119, 194), (127, 127, 127)]  # RGB
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _bgr(rgb) -> tuple[int, int, int]:
    return (rgb[2], rgb[1], rgb[0])


def _text(img, s: str, xy, scale=0.4, color=(0, 0, 0)) -> None:
    cv2.putText(img, s, (int(xy[0]), int(xy[1])), FONT, scale, color, 1, cv2.LINE_AA)


def _nice_ticks(hi: float, n: int = 4) -> list[float]:
    """0, step, 2 step, ... <= hi with step 1, 2 or 5 times a power of ten."""
    raw = max(hi, 1e-9) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return [k * step for k in range(int(hi / step) + 1)]


def _panel(img, x0: int, title: str, xs_max: float, y_lo: float, y_hi: float, log: bool,
           series: list[tuple[str, tuple, list[tuple[float, float]]]], ylabel: str) -> None:
    left, top, right, bottom = MARGIN
    px0, px1, py0, py1 = x0 + left, x0 + W - right, top, H - bottom
    f = (lambda v: math.log10(v)) if log else (lambda v: v)
    lo, hi = f(y_lo), f(y_hi)
    to_px = lambda x, y: (px0 + (px1 - px0) * x / xs_max,
                          py1 - (py1 - py0) * (f(y) - lo) / max(hi - lo, 1e-9))
    cv2.rectangle(img, (px0, py0), (px1, py1), (0, 0, 0), 1)
    _text(img, title, (px0, py0 - 10), 0.45)
    _text(img, ylabel, (x0 + 4, py0 - 10))
    ticks = [10.0 ** k for k in range(math.floor(lo), math.ceil(hi) + 1)] if log else \
        _nice_ticks(y_hi)
    for t in ticks:
        _, y = to_px(0, t)
        if py0 - 1 <= y <= py1 + 1:
            cv2.line(img, (px0, int(y)), (px1, int(y)), (225, 225, 225), 1)
            _text(img, f"{t:g}", (x0 + 8, y + 4))
    for t in _nice_ticks(xs_max):
        x, _ = to_px(t, y_lo)
        _text(img, f"{t:.0f}", (x - 8, py1 + 16))
    _text(img, "frames", ((px0 + px1) / 2 - 20, py1 + 34))
    for i, (name, color, pts) in enumerate(series):
        pix = np.array([to_px(x, max(y, y_lo)) for x, y in pts], np.int32)
        if len(pix) > 1:
            cv2.polylines(img, [pix], False, _bgr(color), 2, cv2.LINE_AA)
        for p in pix:
            cv2.circle(img, tuple(int(c) for c in p), 3, _bgr(color), -1, cv2.LINE_AA)
        _text(img, name, (px0 + 8, py0 + 16 + 14 * i), 0.38, _bgr(color))


def scaling_plot(rows: list[dict], path: str | Path) -> Path:
    """Draw the rows of the first capture (the frame-count rows) into ``path``."""
    rows = [r for r in rows if "error" not in r]
    if not rows:
        raise ValueError("no scaling rows to plot")
    capture = rows[0]["capture"]
    rows = [r for r in rows if r["capture"] == capture]
    voxels = sorted({r["voxel"] for r in rows}, reverse=True)
    xs_max = max(r["frames"] for r in rows) * 1.05
    img = np.full((H, W * (len(voxels) + 1), 3), 255, np.uint8)
    secs = [v for r in rows for v in r["seconds"].values() if v > 0]
    y_lo, y_hi = 10 ** math.floor(math.log10(min(secs))), 10 ** math.ceil(math.log10(max(secs)))
    for k, voxel in enumerate(voxels):
        vr = sorted((r for r in rows if r["voxel"] == voxel), key=lambda r: r["frames"])
        series = [(s, COLORS[i % len(COLORS)], [(r["frames"], r["seconds"][s]) for r in vr
                                                 if s in r["seconds"]])
                  for i, s in enumerate(STAGES)]
        _panel(img, k * W, f"{Path(capture).name}, {voxel * 100:g} cm voxels", xs_max, y_lo, y_hi,
               True, [s for s in series if s[2]], "seconds")
    cued = {r["voxel"] for r in rows if "cues" in r["seconds"]}
    mem = [(f"{v * 100:g} cm" + ("" if v in cued else " (no cues, MLP)"), COLORS[i % len(COLORS)],
            [(r["frames"], r["peak_total_mib"]) for r in sorted(
                (r for r in rows if r["voxel"] == v), key=lambda r: r["frames"])])
           for i, v in enumerate(voxels)]
    peak = max(r["peak_total_mib"] for r in rows)
    _panel(img, len(voxels) * W, "peak resident memory", xs_max, 0, peak * 1.1, False, mem, "MiB")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write the plot {path}")
    return path
