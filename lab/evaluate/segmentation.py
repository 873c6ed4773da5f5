"""Segmentation metrics between two labellings of the same items: VOI, Rand index, covering.

Everything comes from the sparse contingency table (counts of items per (GT label, pred label)
pair), built with ``np.unique``, so the cost is O(N log N) in the number of items with no loop over
items or pairs. Labels are arbitrary integers; every distinct value is one segment (so a predicted
label of -1, "unlabelled", is one segment like any other).

- VOI (variation of information) = H(G | P) + H(P | G), natural logarithm (nats).
- RI (Rand index) = share of unordered item pairs on which the two labellings agree (both same
  segment or both different segments).
- SC (segmentation covering) = mean of the covering of G by P and of P by G, where the covering of
  S by S' is sum over segments R of S of |R| max over R' in S' of IoU(R, R'), divided by N.

:func:`transfer_labels` gives GT items the label of their nearest predicted vertex (1-NN, no
distance threshold), the protocol of PlanarRecon that the paper follows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree


class Contingency(NamedTuple):
    gt_index: np.ndarray  # (K,) row (GT segment index) of each non-zero cell
    pred_index: np.ndarray  # (K,) column (pred segment index) of each non-zero cell
    counts: np.ndarray  # (K,) int64 items in each non-zero cell
    gt_sizes: np.ndarray  # (G,) int64 items per GT segment
    pred_sizes: np.ndarray  # (P,) int64 items per predicted segment


def contingency(gt_labels: np.ndarray, pred_labels: np.ndarray) -> Contingency:
    """The non-zero cells of the contingency table of two labellings of the same N items."""
    gt_labels = np.asarray(gt_labels).ravel()
    pred_labels = np.asarray(pred_labels).ravel()
    if gt_labels.shape != pred_labels.shape:
        raise ValueError(f"labellings differ in length: {gt_labels.size} vs {pred_labels.size}")
    _, gi = np.unique(gt_labels, return_inverse=True)
    _, pi = np.unique(pred_labels, return_inverse=True)
    n_pred = int(pi.max()) + 1 if pi.size else 0
    cells, counts = np.unique(gi.astype(np.int64) * n_pred + pi, return_counts=True)
    return Contingency(cells // max(n_pred, 1), cells % max(n_pred, 1), counts.astype(np.int64),
                       np.bincount(gi).astype(np.int64), np.bincount(pi).astype(np.int64))


def _entropy(counts: np.ndarray, n: int) -> float:
    p = counts[counts > 0] / n
    return float(-(p * np.log(p)).sum())


def variation_of_information(gt_labels: np.ndarray, pred_labels: np.ndarray) -> float:
    """H(G|P) + H(P|G) = 2 H(G,P) - H(G) - H(P), in nats. 0 for identical segmentations."""
    c = contingency(gt_labels, pred_labels)
    n = int(c.counts.sum())
    if n == 0:
        return float("nan")
    voi = 2 * _entropy(c.counts, n) - _entropy(c.gt_sizes, n) - _entropy(c.pred_sizes, n)
    return max(0.0, voi)  # clamp -1e-16 rounding


def _pairs(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.float64)
    return x * (x - 1) / 2


def rand_index(gt_labels: np.ndarray, pred_labels: np.ndarray) -> float:
    """Share of unordered item pairs on which the labellings agree; 1 for identical ones."""
    c = contingency(gt_labels, pred_labels)
    n = int(c.counts.sum())
    if n == 0:
        return float("nan")
    total = n * (n - 1) / 2
    if total == 0:
        return 1.0
    same_both = _pairs(c.counts).sum()
    disagree = _pairs(c.gt_sizes).sum() + _pairs(c.pred_sizes).sum() - 2 * same_both
    return float(1.0 - disagree / total)


def segmentation_covering(gt_labels: np.ndarray, pred_labels: np.ndarray) -> float:
    """Mean of the size-weighted best-IoU covering of G by P and of P by G; 1 for identical ones."""
    c = contingency(gt_labels, pred_labels)
    n = int(c.counts.sum())
    if n == 0:
        return float("nan")
    iou = c.counts / (c.gt_sizes[c.gt_index] + c.pred_sizes[c.pred_index] - c.counts)
    best_for_gt = np.zeros(len(c.gt_sizes))
    np.maximum.at(best_for_gt, c.gt_index, iou)
    best_for_pred = np.zeros(len(c.pred_sizes))
    np.maximum.at(best_for_pred, c.pred_index, iou)
    cover_gt = float((c.gt_sizes * best_for_gt).sum() / n)
    cover_pred = float((c.pred_sizes * best_for_pred).sum() / n)
    return (cover_gt + cover_pred) / 2


def segmentation_metrics(gt_labels: np.ndarray, pred_labels: np.ndarray) -> dict:
    """VOI, RI and SC of ``pred_labels`` against ``gt_labels`` (same items)."""
    return {"voi": variation_of_information(gt_labels, pred_labels),
            "ri": rand_index(gt_labels, pred_labels),
            "sc": segmentation_covering(gt_labels, pred_labels),
            "vertices": int(np.asarray(gt_labels).size)}


def transfer_labels(gt_vertices: np.ndarray, pred_vertices: np.ndarray,
                    pred_labels: np.ndarray, missing: int = -1) -> np.ndarray:
    """(N,) label of the nearest predicted vertex of each GT vertex (``missing`` if none)."""
    gt_vertices = np.asarray(gt_vertices, dtype=np.float64).reshape(-1, 3)
    pred_vertices = np.asarray(pred_vertices, dtype=np.float64).reshape(-1, 3)
    if len(pred_vertices) == 0 or len(gt_vertices) == 0:
        return np.full(len(gt_vertices), missing, np.int64)
    _, idx = cKDTree(pred_vertices).query(gt_vertices, k=1, workers=-1)
    return np.asarray(pred_labels, dtype=np.int64)[idx]
