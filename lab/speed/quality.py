"""Segmentation quality of per-vertex plane labels against a benchmark scene's ground truth.

The same GT vertices and metrics as ``python -m lab evaluate`` (lab/evaluate/scene.py): the
visible planar GT vertices not shared by two planes take the label of their nearest mesh vertex
(1-NN); VOI, RI and SC of the two labellings. The labels sit on the *unplanarized* mesh vertices
here (every method is scored on the same mesh, so the comparison is fair; numbers differ slightly
from the benchmark's, which scores the planarized mesh).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from core.results.ply import read_ply

from ..evaluate.scene import COINCIDENT_M, EvaluationError, shared_by_planes
from ..evaluate.segmentation import segmentation_metrics, transfer_labels


class SceneGT:
    """The GT vertices a segmentation is scored on, read once per scene."""

    def __init__(self, scene: str | Path):
        path = Path(scene) / "gt" / "planes_mesh.ply"
        if not path.is_file():
            raise EvaluationError(f"GT planar mesh not found: {path}")
        gv, _gf, ga = read_ply(path)
        if "plane_id" not in ga:
            raise EvaluationError(f"GT planar mesh {path} has no per-vertex plane_id")
        pid = ga["plane_id"].astype(np.int64)
        vis = ga["visible"].astype(bool) if "visible" in ga else np.ones(len(gv), bool)
        keep = (pid >= 0) & vis & ~shared_by_planes(gv, pid, COINCIDENT_M)
        self.vertices, self.labels = gv[keep], pid[keep]

    def score(self, vertices: np.ndarray, labels: np.ndarray) -> dict:
        """{"voi", "ri", "sc"} of ``labels`` (V,) on mesh ``vertices`` (V, 3)."""
        pred = transfer_labels(self.vertices, np.asarray(vertices), np.asarray(labels))
        m = segmentation_metrics(self.labels, pred)
        return {k: float(m[k]) for k in ("voi", "ri", "sc")}
