"""Per-plane metrics: how well the largest GT planes are recovered as single predicted planes.

For each of the ``top_k`` (20) largest GT planes g (by area):

- the matched predicted plane is the one whose points are closest to g's points on average
  (smallest mean GT->pred distance, i.e. the smallest completion of g);
- fidelity(g) = that mean GT->pred distance;
- accuracy(g) = mean distance from the matched plane's (visible) points to g's points;
- planar chamfer(g) = the mean of the two.

The scene's values are averages over those planes weighted by GT plane area, as in the paper
(docs/METHOD.md, Evaluation), reported in cm. Distances are clipped at 1 m, as for the geometry
metrics. A plane pair with no points to average over scores the clip distance, so a GT plane that
no predicted plane covers costs 100 cm. A predicted plane's points are the points sampled on its
triangles; a predicted plane can be the match of several GT planes (an under-segmentation is paid
for by its accuracy, which is measured against one GT plane only).
"""

from __future__ import annotations

import numpy as np

from .geometry import CLIP_M
from .nearest import SurfaceIndex

TOP_K = 20


def largest_planes(plane_areas: np.ndarray, top_k: int = TOP_K) -> np.ndarray:
    """Ids of the ``top_k`` planes with the largest area (area > 0), largest first."""
    plane_areas = np.asarray(plane_areas, dtype=np.float64)
    ids = np.flatnonzero(plane_areas > 0)
    order = np.argsort(-plane_areas[ids], kind="stable")
    return ids[order[:top_k]]


def _boxes(points: np.ndarray, group: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) min and max corner of each group's points (empty groups: an inverted box)."""
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, group, points)
    np.maximum.at(hi, group, points)
    return lo, hi


def planar_metrics(gt_points: np.ndarray, gt_ids: np.ndarray, pred_points: np.ndarray,
                   pred_ids: np.ndarray, gt_plane_areas: np.ndarray,
                   pred_visible: np.ndarray | None = None, top_k: int = TOP_K,
                   clip: float = CLIP_M) -> dict:
    """Fidelity, accuracy and planar chamfer (cm) of the ``top_k`` largest GT planes.

    ``gt_points``/``gt_ids`` and ``pred_points``/``pred_ids`` are point samples with a plane id per
    point (-1 = none, ignored); ``gt_plane_areas[g]`` is GT plane g's area (m^2), which both picks
    and weights the planes; ``pred_visible`` masks predicted points out of the accuracy term.
    """
    gt_points = np.asarray(gt_points, dtype=np.float64).reshape(-1, 3)
    pred_points = np.asarray(pred_points, dtype=np.float64).reshape(-1, 3)
    gt_ids = np.asarray(gt_ids, dtype=np.int64)
    pred_ids = np.asarray(pred_ids, dtype=np.int64)
    vis = (np.ones(len(pred_points), bool) if pred_visible is None
           else np.asarray(pred_visible, bool))
    chosen = [g for g in largest_planes(gt_plane_areas, top_k) if np.any(gt_ids == g)]
    pred_planes = np.unique(pred_ids[pred_ids >= 0])

    # Mean GT->pred distance for every (chosen GT plane, pred plane), all chosen GT points at once
    # per predicted plane; planes farther than the clip distance are skipped by a box test.
    lut = np.full(max(int(gt_ids.max(initial=-1)), 0) + 1, -1, np.int64)
    lut[np.asarray(chosen, np.int64)] = np.arange(len(chosen))
    row = np.where(gt_ids >= 0, lut[np.maximum(gt_ids, 0)], -1)  # index into `chosen`, or -1
    query, row = gt_points[row >= 0], row[row >= 0]
    counts = np.bincount(row, minlength=len(chosen)).astype(np.float64)
    pred_index = SurfaceIndex(pred_points[pred_ids >= 0], pred_ids[pred_ids >= 0])
    in_chosen = np.isin(gt_ids, chosen)
    gt_index = SurfaceIndex(gt_points[in_chosen], gt_ids[in_chosen])
    # Axis-aligned boxes rule out (GT plane, pred plane) pairs farther apart than the clip.
    gt_lo, gt_hi = _boxes(query, row, len(chosen))
    pr_lo, pr_hi = _boxes(pred_points[pred_ids >= 0],
                          np.searchsorted(pred_planes, pred_ids[pred_ids >= 0]), len(pred_planes))
    fid = np.full((len(chosen), len(pred_planes)), float(clip))
    for j, p in enumerate(pred_planes):  # one step per predicted plane (≤ a few hundred)
        gap = np.maximum(np.maximum(gt_lo - pr_hi[j], pr_lo[j] - gt_hi), 0.0)
        near = np.flatnonzero(np.linalg.norm(gap, axis=1) < clip)
        sel = np.flatnonzero(np.isin(row, near))
        d = np.full(len(row), float(clip))
        d[sel] = pred_index.group_distances(query[sel], int(p), clip)
        fid[:, j] = np.bincount(row, weights=d, minlength=len(chosen)) / np.maximum(counts, 1)

    per_plane = []
    for i, g in enumerate(chosen):  # ≤ top_k steps
        j = int(np.argmin(fid[i])) if len(pred_planes) else -1
        if j >= 0 and fid[i, j] < clip:
            fidelity, match = float(fid[i, j]), int(pred_planes[j])
            acc = gt_index.group_distances(pred_points[(pred_ids == match) & vis], int(g), clip)
            accuracy = float(acc.mean()) if len(acc) else float(clip)
        else:  # no predicted plane within the clip distance of any of its points
            fidelity, match, accuracy = float(clip), -1, float(clip)
        per_plane.append({"gt_plane": int(g), "area": float(gt_plane_areas[g]), "pred_plane": match,
                          "fidelity": 100 * fidelity, "accuracy": 100 * accuracy,
                          "chamfer": 100 * (fidelity + accuracy) / 2})
    if not per_plane:
        return {"fidelity": float("nan"), "accuracy": float("nan"), "chamfer": float("nan"),
                "planes": []}
    w = np.array([p["area"] for p in per_plane])
    w = w / w.sum()

    def mean(key: str) -> float:
        return float(sum(wi * p[key] for wi, p in zip(w, per_plane)))

    return {"fidelity": mean("fidelity"), "accuracy": mean("accuracy"), "chamfer": mean("chamfer"),
            "planes": per_plane}
