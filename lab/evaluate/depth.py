"""Depth-map metrics against ground truth (AbsRel, delta thresholds), with and without a mask.

All metrics are over the pixels where the ground truth is valid (0 < gt <= max_depth) and, for the
masked set, where the estimate's confidence mask is on; ``kept`` is the fraction of valid ground
truth pixels the mask keeps. Estimates are compared as they are (no median scaling: the poses
are metric).
"""

from __future__ import annotations

import numpy as np

THRESHOLDS = (1.25, 1.05)


def depth_errors(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict:
    """{"abs_rel", "delta_1.25", "delta_1.05", "pixels"} over ``valid`` pixels (pred > 0 there;
    a pixel without an estimate counts as a miss for the deltas and 1.0 for AbsRel)."""
    p, g = pred[valid].astype(np.float64), gt[valid].astype(np.float64)
    out = {"pixels": int(valid.sum())}
    if p.size == 0:
        return {**out, "abs_rel": float("nan"), **{f"delta_{t}": float("nan") for t in THRESHOLDS}}
    has = p > 0
    out["abs_rel"] = float(np.where(has, np.abs(p - g) / g, 1.0).mean())
    ratio = np.where(has, np.maximum(p / g, g / np.maximum(p, 1e-9)), np.inf)
    out.update({f"delta_{t}": float((ratio < t).mean()) for t in THRESHOLDS})
    return out


def binned_errors(pred: np.ndarray, gt: np.ndarray, masks: dict, edges) -> list[dict]:
    """Per ground-truth depth bin ``[edges[i], edges[i + 1])``: {"lo", "hi"} and, for each named
    mask of ``masks`` (e.g. stereo, completed), :func:`depth_errors` over its pixels in the bin
    and the share of the bin's pixels (of the first mask, taken as all valid pixels) it covers.
    Stereo depth error grows with the square of the depth, so the far bins show what a capture's
    depth range costs."""
    edges = [float(e) for e in edges]
    first = next(iter(masks.values()))
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        inside = (gt >= lo) & (gt < hi)
        n = max(int((first & inside).sum()), 1)
        row: dict = {"lo": lo, "hi": hi}
        for name, m in masks.items():
            sel = m & inside
            row[name] = {**depth_errors(pred, gt, sel), "share": float(sel.sum() / n)}
        rows.append(row)
    return rows


def depth_metrics(raw: np.ndarray, mask: np.ndarray, gt: np.ndarray,
                  max_depth: float = 5.0) -> dict:
    """Metrics of ``raw`` depth (N, H, W) against ``gt`` on all valid pixels ("all"), on those
    ``mask`` keeps ("masked"), and the fraction it keeps ("kept")."""
    valid = (gt > 0) & (gt <= max_depth) & np.isfinite(gt)
    kept = valid & mask
    return {"all": depth_errors(raw, gt, valid), "masked": depth_errors(raw, gt, kept),
            "kept": float(kept.sum() / max(valid.sum(), 1))}


def pooled(rows: list[dict]) -> dict:
    """Pixel-weighted means of :func:`depth_metrics` results of several scenes."""
    out: dict = {}
    for part in ("all", "masked"):
        w = np.array([r[part]["pixels"] for r in rows], float)
        out[part] = {k: float(np.nansum([r[part][k] * wi for r, wi in zip(rows, w)])
                              / max(w.sum(), 1)) for k in rows[0][part] if k != "pixels"}
        out[part]["pixels"] = int(w.sum())
    w_all = np.array([r["all"]["pixels"] for r in rows], float)
    out["kept"] = float(sum(r["kept"] * wi for r, wi in zip(rows, w_all)) / max(w_all.sum(), 1))
    return out
