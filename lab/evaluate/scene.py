"""Scoring one result folder against one synthetic scene folder (docs/CONTRACTS.md formats).

What is compared with what:

- Prediction: ``PRED_DIR/planar_mesh.ply`` (its triangles; a point's plane id is its triangle's,
  see sampling.py; plane_id -1 means unlabelled).
- Ground truth: ``GT_DIR/gt/planes_mesh.ply``, **only its planar, seen part**: triangles whose three
  vertices share one plane id >= 0 and are all ``visible`` (seen by at least one frame, as the
  generator records; all vertices count as seen if the attribute is missing). Non-planar
  surfaces (plane id -1) and triangles joining two planes are left out. Unseen surfaces are left
  out because a ScanNet GT mesh, which the paper's numbers are measured on, only holds what the
  scanner saw: a reconstruction cannot be asked to complete what no input frame shows.
- Geometry (geometry.py): ``n_points`` (200,000) points sampled on each. Predicted points that no
  GT frame sees (visibility.py) are left out of accuracy and precision, not of completion/recall.
- Segmentation (segmentation.py): every visible planar GT vertex (plane id >= 0, visible == 1)
  takes the plane id of its nearest predicted vertex (1-NN, no threshold); predicted vertices with
  plane id -1 are together one "unlabelled" segment. Non-planar GT vertices are excluded (the
  paper's reference code keeps them as one big segment, which rewards labelling them anything
  consistent and dilutes the planar errors). So are GT vertices that coincide (within 1 mm) with
  a vertex of another GT plane: where two planes' grids meet (a wall's bottom edge and the
  floor's) both carry a vertex at the same spot, and one of the two labels would be wrong whatever
  the prediction; this is the vertex analogue of the paper masking faces that join two planes.
- Planar (planar.py): the 20 largest GT planes by their seen area, on the same point samples.
- Kinds (kinds.py): per GT plane, the best IoU with one predicted plane over the segmentation's
  items, grouped by the kind in ``gt/planes.json`` (walls, floor, doors, posters, furniture tops);
  ``None`` for a scene without ``planes.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from core.errors import AirPlanesError
from core.readers import read_capture
from core.results.ply import read_ply

from .geometry import CLIP_M, THRESHOLD_M, geometry_metrics
from .kinds import kind_scores, read_plane_kinds
from .planar import TOP_K, planar_metrics
from .sampling import face_plane_ids, sample_mesh, triangle_areas
from .segmentation import segmentation_metrics, transfer_labels
from .visibility import MARGIN_M, gt_depth_frames, has_gt_depth, visible_in_frames

N_POINTS = 200_000
COINCIDENT_M = 1e-3


class EvaluationError(AirPlanesError):
    """A result or ground-truth folder is missing what the evaluation needs."""


def _read_mesh(path: Path, what: str) -> tuple[np.ndarray, np.ndarray, dict]:
    if not path.is_file():
        raise EvaluationError(f"{what} not found: {path}")
    try:
        vertices, faces, attrs = read_ply(path)
    except ValueError as exc:
        raise EvaluationError(f"{what} {path}: {exc}") from None
    if "plane_id" not in attrs:
        raise EvaluationError(f"{what} {path} has no per-vertex plane_id")
    return vertices, faces, attrs


def shared_by_planes(vertices: np.ndarray, plane_id: np.ndarray, radius: float) -> np.ndarray:
    """(V,) True where a vertex lies within ``radius`` of a vertex of another plane (ids >= 0)."""
    planar = np.flatnonzero(plane_id >= 0)
    out = np.zeros(len(vertices), bool)
    if len(planar) < 2:
        return out
    pairs = planar[cKDTree(vertices[planar]).query_pairs(radius, output_type="ndarray")]
    pairs = pairs[plane_id[pairs[:, 0]] != plane_id[pairs[:, 1]]]
    out[pairs.ravel()] = True
    return out


def evaluate_scene(pred_dir: str | Path, gt_dir: str | Path, n_points: int = N_POINTS,
                   seed: int = 0, margin: float = MARGIN_M, threshold: float = THRESHOLD_M,
                   clip: float = CLIP_M, top_k: int = TOP_K) -> dict:
    """All metrics of the result in ``pred_dir`` against the scene in ``gt_dir`` (module doc)."""
    t0 = time.perf_counter()
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    rng = np.random.default_rng(seed)

    gv, gf, ga = _read_mesh(gt_dir / "gt" / "planes_mesh.ply", "GT planar mesh")
    g_pid = ga["plane_id"].astype(np.int64)
    g_vis = ga["visible"].astype(bool) if "visible" in ga else np.ones(len(gv), bool)
    g_face_id = face_plane_ids(gf, np.where(g_vis, g_pid, -1))  # unseen vertices -> no plane
    g_face_ok = g_face_id >= 0
    if not g_face_ok.any():
        raise EvaluationError(f"{gt_dir}: the GT mesh has no seen planar triangles to compare with")
    gt_areas = np.bincount(g_face_id[g_face_ok], weights=triangle_areas(gv, gf)[g_face_ok])

    pv, pf, pa = _read_mesh(pred_dir / "planar_mesh.ply", "predicted planar mesh")
    p_pid = pa["plane_id"].astype(np.int64)

    gt_sample = sample_mesh(gv, gf, n_points, rng, face_ids=g_face_id, face_mask=g_face_ok)
    pred_sample = sample_mesh(pv, pf, n_points, rng, face_ids=face_plane_ids(pf, p_pid))

    capture = read_capture(gt_dir)
    if has_gt_depth(capture):
        pred_visible = visible_in_frames(pred_sample.points, gt_depth_frames(capture), margin)
        visibility = "depth-test"
    else:
        pred_visible = np.ones(len(pred_sample.points), bool)
        visibility = "none (the GT capture has no depth)"

    geometry = geometry_metrics(pred_sample.points, gt_sample.points, pred_visible, threshold, clip,
                                pred_ids=pred_sample.plane_id, gt_ids=gt_sample.plane_id)

    seg_vertices = (g_pid >= 0) & g_vis & ~shared_by_planes(gv, g_pid, COINCIDENT_M)
    pred_labels = transfer_labels(gv[seg_vertices], pv, p_pid)
    segmentation = segmentation_metrics(g_pid[seg_vertices], pred_labels)
    plane_kinds = read_plane_kinds(gt_dir)
    kinds = (None if plane_kinds is None
             else kind_scores(g_pid[seg_vertices], pred_labels, plane_kinds))

    planar = planar_metrics(gt_sample.points, gt_sample.plane_id, pred_sample.points,
                            pred_sample.plane_id, gt_areas, pred_visible, top_k, clip)

    return {
        "pred": str(pred_dir), "gt": str(gt_dir),
        "geometry": geometry, "segmentation": segmentation, "planar": planar, "kinds": kinds,
        "counts": {"gt_planes_seen": int((gt_areas > 0).sum()),
                   "pred_planes": len(np.unique(p_pid[p_pid >= 0])),
                   "gt_vertices_evaluated": int(seg_vertices.sum()),
                   "gt_vertices_shared": int(((g_pid >= 0) & g_vis).sum() - seg_vertices.sum()),
                   "pred_vertices": len(pv), "frames": len(capture.frames)},
        "settings": {"points": n_points, "seed": seed, "threshold_m": threshold, "clip_m": clip,
                     "visibility": visibility, "visibility_margin_m": margin, "top_k": top_k},
        "seconds": time.perf_counter() - t0,
    }
