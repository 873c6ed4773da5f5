"""What a reconstruction writes into its result folder: the meshes, planes.json and report.json
(docs/CONTRACTS.md has the formats)."""

from __future__ import annotations

import platform

import numpy as np

from .. import __version__
from ..capture import Capture
from ..config import ReconstructionConfig
from ..planes.colors import plane_colors
from ..planes.kinds import capture_up, plane_kinds, z_up_alignment
from .ply import write_ply
from .writer import ResultWriter


def write_result(writer: ResultWriter, capture: Capture, keep: list[int],
                 config: ReconstructionConfig, mesh, planar, embeddings, device: str,
                 stage_seconds: dict, substage_seconds: dict, *,
                 track_ids: np.ndarray | None = None, report_extra: dict | None = None) -> dict:
    """Stage planar_mesh.ply, mesh.ply, planes.json and report.json in ``writer``; return the
    summary counts. ``track_ids`` (online mode) gives each plane a stable id that its colour
    follows; ``report_extra`` is merged into report.json."""
    up = world_up(capture, planar, config.up)
    kinds = plane_kinds(planar.normals, planar.centroids, planar.areas, up)
    colors = _colors(len(planar.normals), track_ids)
    shift = capture.origin_offset  # re-centred poses (core/capture.py): back to the capture's frame
    _write_meshes(writer, mesh, planar, embeddings, colors, shift)
    offsets, centroids = plane_to_frame(planar.normals, planar.offsets, planar.centroids, shift)
    planes = [{
        "id": i, "normal": planar.normals[i].tolist(), "offset": float(offsets[i]),
        "centroid": centroids[i].tolist(), "area": float(planar.areas[i]),
        "vertex_count": int(planar.vertex_counts[i]), "color": colors[i].tolist(),
        "kind": str(kinds[i]),
        **({} if track_ids is None else {"track_id": int(track_ids[i])}),
    } for i in range(len(planar.normals))]
    writer.write_json("planes.json", {"version": 1, "capture": str(capture.root),
                                      "method": config.method, "up": up.tolist(),
                                      "z_up_alignment": z_up_alignment(up).tolist(),
                                      "planes": planes})
    summary = {"planes": len(planes), "keyframes": len(keep), "frames": len(capture.frames),
               "mesh_vertices": int(len(mesh.vertices)),
               "planar_vertices": int(len(planar.vertices))}
    writer.write_json("report.json", {
        "complete": True, "version": __version__, "capture": str(capture.root),
        "capture_format": capture.format, "keyframes": [capture.frames[i].name for i in keep],
        "config": config.to_dict(), "planar_mask_threshold": config.planar_mask_threshold(),
        "stage_seconds": dict(stage_seconds), "substage_seconds": substage_seconds,
        "total_seconds": sum(stage_seconds.values()), "counts": summary,
        "device": device, "libraries": library_versions(),
        "warnings": list(capture.metadata.get("warnings", [])),
        "skipped_frames": list(capture.metadata.get("skipped_frames", [])),
        "origin_offset": shift.tolist(), **(report_extra or {})})
    return summary


def _colors(n: int, track_ids: np.ndarray | None) -> np.ndarray:
    """(n, 3) display colours: by plane id, or by track id so a plane keeps its colour."""
    if track_ids is None:
        return plane_colors(n)
    return plane_colors(int(track_ids.max()) + 1 if n else 0)[np.asarray(track_ids, int)]


def plane_to_frame(normals: np.ndarray, offsets: np.ndarray, centroids: np.ndarray,
                   shift: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plane offsets (``n . x + d = 0``) and centroids computed on points moved by ``-shift``,
    given in the frame before the move (float64)."""
    normals = np.asarray(normals, np.float64).reshape(-1, 3)
    return (np.asarray(offsets, np.float64) - normals @ shift,
            np.asarray(centroids, np.float64).reshape(-1, 3) + shift)


def _positions(vertices: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Vertices in the capture's frame: float64 when re-centred (float32 would round a point a
    million metres out to 6 cm), else float32 as before."""
    if not shift.any():
        return vertices
    return np.asarray(vertices, np.float64) + shift


def _write_meshes(writer: ResultWriter, mesh, planar, embeddings, colors: np.ndarray,
                  shift: np.ndarray) -> None:
    rgb = (colors[planar.plane_id] * 255).round().astype(np.uint8)
    mesh_attrs = {"nx": mesh.normals[:, 0], "ny": mesh.normals[:, 1], "nz": mesh.normals[:, 2]}
    planar_attrs = {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
                    "plane_id": planar.plane_id.astype(np.int32)}
    if embeddings is not None:
        emb = np.asarray(embeddings, np.float32)
        mesh_attrs.update({f"emb_{k}": emb[:, k] for k in range(emb.shape[1])})
        planar_emb = emb[planar.source_index]
        planar_attrs.update({f"emb_{k}": planar_emb[:, k] for k in range(emb.shape[1])})
    double = bool(shift.any())
    write_ply(writer.path("planar_mesh.ply"), _positions(planar.vertices, shift), planar.faces,
              planar_attrs, double=double)
    write_ply(writer.path("mesh.ply"), _positions(mesh.vertices, shift), mesh.faces, mesh_attrs,
              double=double)


def world_up(capture: Capture, planar, override: str = "auto") -> np.ndarray:
    """The capture's up vector: ``override`` (e.g. "+z", "-y") or estimated from the cameras and
    refined by the largest near-horizontal plane (the floor or ceiling)."""
    if override != "auto":
        axis = np.zeros(3)
        axis["xyz".index(override[-1])] = -1.0 if override.startswith("-") else 1.0
        return axis
    by_area = np.argsort(-planar.areas, kind="stable")
    return capture_up(capture, floor_normal_candidates=planar.normals[by_area])


def library_versions() -> dict:
    import cv2
    import scipy
    import skimage
    import torch

    return {"python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "scikit-image": skimage.__version__,
            "scipy": scipy.__version__, "opencv": cv2.__version__,
            "platform": platform.platform()}
