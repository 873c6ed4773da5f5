"""Reading a worker result folder into per-plane geometry (numpy only, no ``bpy``).

Everything is read and checked here, before anything is built in Blender, so that a bad result
fails with a message naming the file and leaves the scene alone. See docs/CONTRACTS.md for the
folder's files.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.results.ply import read_ply

PLANES_JSON = "planes.json"
PLANAR_MESH = "planar_mesh.ply"


class ResultError(ValueError):
    """The result folder is missing a file or holds one that is malformed."""


@dataclass(frozen=True)
class PlaneRecord:
    """One entry of planes.json, plus its part of the planar mesh (centred on ``centroid``)."""

    id: int
    normal: tuple[float, float, float]
    offset: float
    centroid: tuple[float, float, float]
    area: float
    color: tuple[float, float, float] | None
    kind: str
    vertices: np.ndarray  # (n, 3) float32, world coordinates minus centroid
    faces: np.ndarray  # (m, 3) int32 into ``vertices``
    # (n, 3) float32 in [0, 1]: the per-vertex plane embedding as a colour, when the result has one
    embedding_rgb: np.ndarray | None = None

    @property
    def vertex_count(self) -> int:
        return len(self.vertices)


@dataclass(frozen=True)
class ResultData:
    directory: Path
    capture_name: str
    method: str
    planes: list[PlaneRecord]
    # 4x4 rotation taking the capture's up axis to Blender's +Z, when the worker estimated one.
    z_up_alignment: np.ndarray | None = None
    capture_path: str = ""  # the capture the worker read (planes.json "capture")


def _floats(value: object, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ResultError(f"{where}: expected a list of {n} numbers, got {value!r}")
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ResultError(f"{where}: expected numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise ResultError(f"{where}: not finite: {value!r}")
    return out


def _number(value: object, where: str) -> float:
    return _floats([value], 1, where)[0]


def _read_planes_json(path: Path) -> dict:
    if not path.is_file():
        raise ResultError(f"{path} not found: not a result folder")
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ResultError(f"{path}: unreadable: {exc}") from None
    except RecursionError:
        raise ResultError(f"{path}: unreadable: JSON nested too deeply") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("planes"), list):
        raise ResultError(f"{path}: expected an object with a 'planes' list")
    if doc.get("version", 1) != 1:
        raise ResultError(f"{path}: version {doc.get('version')!r} is not supported (expected 1)")
    return doc


def _embedding_rgb(attrs: dict) -> np.ndarray | None:
    """emb_0..emb_2 scaled to [0, 1] over the whole result, so that colours compare across
    planes."""
    if not all(f"emb_{k}" in attrs for k in range(3)):
        return None
    emb = np.stack([attrs[f"emb_{k}"] for k in range(3)], axis=1).astype(np.float32)
    lo, hi = emb.min(axis=0), emb.max(axis=0)
    return (emb - lo) / np.maximum(hi - lo, 1e-6)


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    if not path.is_file():
        raise ResultError(f"{path} not found: not a result folder")
    try:
        vertices, faces, attrs = read_ply(path)
    except (OSError, ValueError, KeyError, TypeError) as exc:  # truncated or garbled PLY
        raise ResultError(f"{path}: unreadable PLY: {exc}") from None
    if "plane_id" not in attrs:
        raise ResultError(f"{path}: no per-vertex plane_id")
    if not np.isfinite(vertices).all():
        raise ResultError(f"{path}: vertex positions are not all finite")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ResultError(f"{path}: faces refer to vertices that do not exist")
    return vertices, faces, attrs["plane_id"].astype(np.int64), _embedding_rgb(attrs)


def _group_starts(sorted_keys: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (np.searchsorted(sorted_keys, ids, side="left"),
            np.searchsorted(sorted_keys, ids, side="right"))


def _check_not_empty(directory: Path, planes: list[PlaneRecord], n_vertices: int) -> None:
    """A plane with no vertices means planes.json and the mesh disagree (a damaged or mixed
    folder): refuse rather than import empty plane objects."""
    if planes and n_vertices == 0:
        raise ResultError(f"{directory / PLANAR_MESH}: the planar mesh has no vertices; the "
                          "result is empty or damaged: run the reconstruction again")
    empty = [p.id for p in planes if len(p.vertices) == 0]
    if empty:
        raise ResultError(f"{directory}: planes {', '.join(map(str, empty[:10]))} of "
                          f"{PLANES_JSON} have no vertices in {PLANAR_MESH}; the two files do not "
                          "belong together: run the reconstruction again")


def read_result(directory: str | os.PathLike) -> ResultData:
    """Read and check ``directory``; split the planar mesh into one part per plane.

    A plane's part holds its vertices (those whose ``plane_id`` is its id) and the faces whose
    three vertices all belong to it. The split is sorts and searches, no loop over vertices.
    """
    directory = Path(directory)
    doc = _read_planes_json(directory / PLANES_JSON)
    vertices, faces, plane_id, embedding_rgb = _read_mesh(directory / PLANAR_MESH)

    entries = doc["planes"]
    ids = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict) or not isinstance(entry.get("id"), int):
            raise ResultError(f"{directory / PLANES_JSON}: planes[{i}] has no integer 'id'")
        ids.append(entry["id"])
    if len(set(ids)) != len(ids):
        raise ResultError(f"{directory / PLANES_JSON}: plane ids repeat")

    # Vertices grouped by plane; local index = position within its group.
    v_order = np.argsort(plane_id, kind="stable")
    v_sorted = plane_id[v_order]
    position = np.empty(len(plane_id), np.int64)
    position[v_order] = np.arange(len(plane_id))
    local = position - np.searchsorted(v_sorted, plane_id, side="left")
    # A face belongs to a plane when its three vertices do; others (-1) are left out.
    face_pid = plane_id[faces[:, 0]] if len(faces) else np.zeros(0, np.int64)
    if len(faces):
        mixed = (plane_id[faces[:, 1]] != face_pid) | (plane_id[faces[:, 2]] != face_pid)
        face_pid = np.where(mixed, -1, face_pid)
    f_order = np.argsort(face_pid, kind="stable")
    f_sorted = face_pid[f_order]

    id_array = np.asarray(ids, np.int64)
    v_start, v_end = _group_starts(v_sorted, id_array)
    f_start, f_end = _group_starts(f_sorted, id_array)

    planes = []
    for i, entry in enumerate(entries):  # one step per plane (tens), not per vertex
        where = f"{directory / PLANES_JSON}: plane {entry['id']}"
        idx = v_order[v_start[i]:v_end[i]]
        pts = vertices[idx]
        centroid = (_floats(entry["centroid"], 3, f"{where} centroid") if "centroid" in entry
                    else tuple(pts.mean(axis=0).tolist()) if len(pts) else (0.0, 0.0, 0.0))
        color = _floats(entry["color"], 3, f"{where} color") if entry.get("color") else None
        planes.append(PlaneRecord(
            id=entry["id"],
            normal=_floats(entry.get("normal"), 3, f"{where} normal"),
            offset=_number(entry.get("offset"), f"{where} offset"),
            centroid=centroid,
            area=_number(entry.get("area", 0.0), f"{where} area"),
            color=None if color is None else tuple(min(1.0, max(0.0, c)) for c in color),
            kind=str(entry.get("kind") or ""),
            vertices=(pts - np.asarray(centroid, np.float64)).astype(np.float32),  # far: float64
            faces=local[faces[f_order[f_start[i]:f_end[i]]]].astype(np.int32),
            embedding_rgb=None if embedding_rgb is None else embedding_rgb[idx],
        ))
    _check_not_empty(directory, planes, len(vertices))
    capture = str(doc.get("capture") or "")
    name = Path(capture).name if capture else directory.name
    align = doc.get("z_up_alignment")
    if align is not None:
        align = np.asarray([_floats(row, 4, f"{directory / PLANES_JSON}: z_up_alignment")
                            for row in (align if isinstance(align, list) and len(align) == 4
                                        else [None] * 4)])
    return ResultData(directory, name or "AirPlanes", str(doc.get("method") or ""), planes, align,
                      capture)
