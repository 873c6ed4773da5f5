"""Two results of one capture compared plane mesh to plane mesh (no ground truth needed).

For a real capture, e.g. a colour-only run against the same room's sensor-depth run: the total
plane area and the number of planes of each, and the paper's geometry metrics (accuracy,
completion, chamfer, precision, recall, F1 at ``threshold``) between points drawn on their planar
faces, the reference run standing in for the ground truth.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .geometry import geometry_metrics
from .sampling import face_plane_ids, sample_mesh, triangle_areas
from .scene import _read_mesh

N_POINTS = 200_000
THRESHOLD_M = 0.10


def planar_faces(result_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A result folder's planar mesh: vertices, faces and each face's plane id (-1: none)."""
    v, f, attrs = _read_mesh(Path(result_dir) / "planar_mesh.ply", "planar mesh")
    return v, f, face_plane_ids(f, attrs["plane_id"].astype(np.int64))


def compare_results(reference: Path, result: Path, threshold: float = THRESHOLD_M,
                    n_points: int = N_POINTS, seed: int = 0) -> dict:
    """``result``'s planes scored against ``reference``'s: {"reference": {planes, area_m2},
    "result": {planes, area_m2}, "area_share", "geometry": accuracy / completion / chamfer in
    cm, precision / recall / F1 in %}."""
    rng = np.random.default_rng(seed)
    out, points = {}, []
    for name, folder in (("reference", reference), ("result", result)):
        v, f, ids = planar_faces(folder)
        on = ids >= 0
        out[name] = {"planes": int(len(np.unique(ids[on]))),
                     "area_m2": float(triangle_areas(v, f)[on].sum())}
        points.append(sample_mesh(v, f, n_points, rng, face_ids=ids, face_mask=on).points)
    ref_area = out["reference"]["area_m2"]
    out["area_share"] = out["result"]["area_m2"] / ref_area if ref_area > 0 else 0.0
    out["geometry"] = geometry_metrics(points[1], points[0], threshold=threshold)
    return out
