"""Scores per kind of ground-truth plane (walls, floor, doors, posters, furniture tops, ...).

The scene-wide VOI / SC hide which planes fail; issue #22 asks whether the floor, the walls, the
doors, the posters and the furniture tops each come out as one plane. For every ground-truth plane
this takes the same items the segmentation metrics use (its seen, evaluated GT vertices and the
predicted label each got by 1-NN transfer) and computes

- ``iou``: the best intersection-over-union with one predicted plane (the unlabelled segment, -1,
  never counts as a match), as in the segmentation covering;
- ``largest``: the share of the plane's vertices in its largest predicted plane (1 - how split it
  is; merges with other planes do not lower it, they lower ``iou``).

Planes are put in groups from the kind the generator records in ``gt/planes.json``
(lab/synth/gt.py): the named kinds below, and "furniture tops" for any other plane facing up
(normal z > 0.9: table, desk, shelf, cabinet, bed, seat, box, platform and step tops) unless its
kind names a side, an edge or a window reveal (a sill faces up too). Screens, TVs and whiteboards
count with the posters and frames (thin planes proud of what carries them); rugs are "other".
Planes with fewer than ``MIN_VERTICES`` evaluated vertices (about 0.02 m² at the 2 cm GT grid) are
left out: their IoU is noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .segmentation import contingency

MIN_VERTICES = 50
UP_Z = 0.9
NOT_TOPS = ("_side", "_edge", "_reveal")
GROUPS = ("walls", "floor", "ceiling", "doors", "posters/frames", "furniture tops", "other")
NAMED = {"wall": "walls", "floor": "floor", "ceiling": "ceiling", "door": "doors",
         "poster": "posters/frames", "picture": "posters/frames", "frame": "posters/frames",
         "whiteboard": "posters/frames", "tv": "posters/frames", "screen": "posters/frames",
         "rug": "other"}


def kind_group(kind: str, normal) -> str:
    """The group of a GT plane of ``kind`` with unit ``normal`` (module doc)."""
    if kind in NAMED:
        return NAMED[kind]
    if float(normal[2]) > UP_Z and not kind.endswith(NOT_TOPS):
        return "furniture tops"
    return "other"


def read_plane_kinds(gt_dir: str | Path) -> dict[int, tuple[str, str]] | None:
    """GT plane id -> (kind, group) from ``gt/planes.json``; None if the scene has none."""
    path = Path(gt_dir) / "gt" / "planes.json"
    if not path.is_file():
        return None
    planes = json.loads(path.read_text(encoding="utf-8"))["planes"]
    return {int(p["id"]): (str(p["kind"]), kind_group(p["kind"], p["normal"])) for p in planes}


def per_plane_scores(gt_labels: np.ndarray, pred_labels: np.ndarray) -> dict[int, dict]:
    """GT label -> {"vertices", "iou", "largest"} over the items both labellings share."""
    c = contingency(gt_labels, pred_labels)
    gt_ids = np.unique(np.asarray(gt_labels).ravel())
    pred_ids = np.unique(np.asarray(pred_labels).ravel())
    labelled = pred_ids[c.pred_index] >= 0
    iou = np.where(labelled,
                   c.counts / (c.gt_sizes[c.gt_index] + c.pred_sizes[c.pred_index] - c.counts), 0.0)
    best_iou = np.zeros(len(gt_ids))
    np.maximum.at(best_iou, c.gt_index, iou)
    best_count = np.zeros(len(gt_ids))
    np.maximum.at(best_count, c.gt_index, np.where(labelled, c.counts, 0))
    return {int(g): {"vertices": int(c.gt_sizes[i]), "iou": float(best_iou[i]),
                     "largest": float(best_count[i] / c.gt_sizes[i])}
            for i, g in enumerate(gt_ids)}


def kind_scores(gt_labels: np.ndarray, pred_labels: np.ndarray,
                kinds: dict[int, tuple[str, str]], min_vertices: int = MIN_VERTICES) -> dict:
    """{"groups": group -> {"planes", "iou", "largest", "matched"}, "planes": [per plane]}.

    ``iou`` and ``largest`` are means over the group's planes; ``matched`` is the share of them
    with IoU >= 0.5. A group with no plane in the scene is absent."""
    per_plane = per_plane_scores(gt_labels, pred_labels)
    planes = []
    for pid, s in sorted(per_plane.items()):
        if pid < 0 or s["vertices"] < min_vertices:
            continue
        kind, group = kinds.get(pid, ("unknown", "other"))
        planes.append({"id": pid, "kind": kind, "group": group, **s})
    result = {"planes": planes, "min_vertices": min_vertices}
    return {"groups": pool_groups([result]), **result}


def pool_groups(results: list[dict | None]) -> dict:
    """Per group over several scenes' :func:`kind_scores`: means over all their planes pooled."""
    planes = [p for r in results if r for p in r["planes"]]
    out = {}
    for group in GROUPS:
        mine = [p for p in planes if p["group"] == group]
        if mine:
            out[group] = {"planes": len(mine),
                          "iou": float(np.mean([p["iou"] for p in mine])),
                          "largest": float(np.mean([p["largest"] for p in mine])),
                          "matched": float(np.mean([p["iou"] >= 0.5 for p in mine]))}
    return out


def format_kind_table(rows: dict[str, dict]) -> str:
    """Markdown table, one row per name (a method or a scene) of pooled groups: mean IoU and, in
    brackets, the number of planes."""
    groups = [g for g in GROUPS if any(g in r for r in rows.values())]
    lines = ["| per-plane IoU ↑ (planes) | " + " | ".join(groups) + " |",
             "|" + "---|" * (len(groups) + 1)]
    for name, r in rows.items():
        cells = [f"{r[g]['iou']:.3f} ({r[g]['planes']})" if g in r else "–" for g in groups]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
