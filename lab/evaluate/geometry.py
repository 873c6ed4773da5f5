"""Geometric accuracy, completion, chamfer, precision, recall and F1 between two point samples.

Following the paper (and TransformerFusion / SimpleRecon): nearest-neighbour distances clipped at
``clip`` (1 m), accuracy = mean pred->GT distance, completion = mean GT->pred distance, chamfer =
their mean, precision / recall = share of pred / GT points within ``threshold`` (5 cm, strictly
closer), F1 their harmonic mean. Distances are returned in centimetres, precision / recall / F1 in
percent, as in the paper's Table 1.

``pred_visible`` removes predicted points that no input camera saw from accuracy and precision only;
every predicted point is still a target for completion and recall. An average over no points (an
empty prediction, or nothing visible) scores the worst value: the clip distance, 0 %.
"""

from __future__ import annotations

import numpy as np

from .nearest import SurfaceIndex

THRESHOLD_M = 0.05
CLIP_M = 1.0


def nearest_distances(query: np.ndarray, target: np.ndarray, clip: float = CLIP_M,
                      target_groups: np.ndarray | None = None) -> np.ndarray:
    """(N,) distance from each ``query`` point to its nearest ``target`` point, clipped at ``clip``.

    ``target_groups`` (plane id per target point) only makes far queries faster (nearest.py).
    """
    return SurfaceIndex(target, target_groups).distances(query, clip)


def _mean_or(values: np.ndarray, empty: float) -> float:
    return float(values.mean()) if len(values) else float(empty)


def geometry_metrics(pred_points: np.ndarray, gt_points: np.ndarray,
                     pred_visible: np.ndarray | None = None, threshold: float = THRESHOLD_M,
                     clip: float = CLIP_M, pred_ids: np.ndarray | None = None,
                     gt_ids: np.ndarray | None = None) -> dict:
    """The paper's geometry metrics; see the module docstring for units and the visibility rule.

    ``pred_ids`` / ``gt_ids`` (plane id per point) change no value, only the speed (nearest.py).
    """
    pred_points = np.asarray(pred_points, dtype=np.float64).reshape(-1, 3)
    gt_points = np.asarray(gt_points, dtype=np.float64).reshape(-1, 3)
    vis = (np.ones(len(pred_points), bool) if pred_visible is None
           else np.asarray(pred_visible, bool))
    d_pred = nearest_distances(pred_points[vis], gt_points, clip, gt_ids)  # accuracy, precision
    d_gt = nearest_distances(gt_points, pred_points, clip, pred_ids)  # completion: all pred points
    accuracy = _mean_or(d_pred, clip)
    completion = _mean_or(d_gt, clip)
    precision = _mean_or((d_pred < threshold).astype(float), 0.0)
    recall = _mean_or((d_gt < threshold).astype(float), 0.0)
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {
        "accuracy": 100 * accuracy, "completion": 100 * completion,
        "chamfer": 100 * (accuracy + completion) / 2,
        "precision": 100 * precision, "recall": 100 * recall, "f1": 100 * f1,
        "pred_points": len(pred_points), "pred_points_visible": int(vis.sum()),
        "gt_points": len(gt_points),
    }
