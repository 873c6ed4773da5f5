"""Baking the textures of planes: inside a reconstruction (:func:`bake_into`) or for a finished
result folder (:func:`bake_result`, ``python -m core texture``)."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np

from ..errors import CaptureError, EmptyResultError
from .bake import BakeParams, bake
from .charts import check_budget, plane_chart
from .files import INDEX, image_name, write_textures
from .views import TextureViews, load_views


def bake_planes(planes: list[tuple[int, np.ndarray, float]], vertices: np.ndarray,
                faces: np.ndarray, plane_id: np.ndarray, views: TextureViews, params: BakeParams,
                budget_bytes: int, progress=None):
    """Charts and RGBA images of ``planes`` ((id, normal, offset) each) whose triangles are the
    faces of the planar mesh with all three vertices carrying the id."""
    if len(views) == 0:
        raise EmptyResultError("texture baking: no keyframes to take colour from")
    ids = plane_id[faces] if len(faces) else np.zeros((0, 3), np.int64)
    owner = np.where((ids == ids[:, :1]).all(1), ids[:, 0], -1)
    charts = []
    sizes = []
    for pid, normal, offset in planes:
        mine = faces[owner == pid]
        used = np.unique(mine)
        if len(used) == 0:
            used = np.flatnonzero(plane_id == pid)
        if len(used) == 0:
            continue
        remap = np.full(len(vertices), -1, np.int64)
        remap[used] = np.arange(len(used))
        sizes.append((pid, *_chart_size(vertices[used], normal, offset, params)))
        charts.append((pid, normal, offset, vertices[used], remap[mine]))
    check_budget(sizes, params.texel, params.max_side, params.max_texels)
    charts = [plane_chart(pid, n, d, v, f, params.texel, params.margin)
              for pid, n, d, v, f in charts]
    images, stats = bake(charts, views, params, budget_bytes, progress)
    return charts, images, stats


def charts_to_frame(charts: list, shift: np.ndarray) -> list:
    """Charts baked on re-centred poses (core/capture.py), moved back to the capture's frame."""
    from dataclasses import replace

    if not np.any(shift):
        return charts
    return [replace(c, origin=np.asarray(c.origin, np.float64) + shift,
                    offset=float(c.offset - np.dot(c.normal, shift))) for c in charts]


def bake_into(writer, keyframes, frames, planar, config, progress) -> dict:
    """The pipeline's texture step (``reconstruct --texture``): bake the planarized planes from
    the keyframes and stage the textures in ``writer``."""
    progress.stage("texture", f"baking photo textures ({config.texel * 100:g} cm texels)")
    start = time.perf_counter()
    views = load_views(keyframes, frames, config.max_width, config.memory_budget_bytes())
    planes = [(i, planar.normals[i], float(planar.offsets[i])) for i in range(len(planar.normals))]
    params = BakeParams(texel=config.texel)
    charts, images, stats = bake_planes(planes, planar.vertices, planar.faces, planar.plane_id,
                                        views, params, config.memory_budget_bytes(),
                                        progress.update)
    charts = charts_to_frame(charts, keyframes.origin_offset)
    return write_textures(writer, charts, images, stats, params,
                          {"views": len(views), "seconds": round(time.perf_counter() - start, 3)})


def bake_result(folder: str | Path, texel: float | None = None, progress=None) -> dict:
    """Bake textures for the result folder ``folder`` from its capture (named in report.json);
    the images and ``textures.json`` replace earlier ones atomically."""
    from ..cli.polygons import read_result
    from ..config import ReconstructionConfig, config_fields
    from ..depth.keyframes import load_keyframe_depth
    from ..readers import read_capture
    from ..readers.color_intrinsics import with_color_intrinsics
    from ..results.writer import ResultWriter

    start = time.perf_counter()
    folder = Path(folder)
    report = _read_report(folder)
    known = {f.name for f in config_fields()}
    config = ReconstructionConfig(**{k: v for k, v in report.get("config", {}).items()
                                     if k in known})
    capture_path = Path(report.get("capture", ""))
    if not capture_path.exists():
        raise CaptureError(f"{folder / 'report.json'}: the capture {capture_path} is not there "
                           "(moved or deleted?); textures are baked from the capture's images")
    shift = _origin_offset(report, folder)  # a result far from the origin: bake near it
    capture = with_color_intrinsics(read_capture(capture_path), config.color_intrinsics)
    capture = capture.scaled(config.scale).recentred(shift)
    keep = _keyframe_indices(capture, report, folder)
    records, _, (vertices, faces, plane_id) = read_result(folder)
    vertices = np.asarray(vertices, np.float64) - shift
    params = BakeParams(texel=config.texel if texel is None else float(texel))
    planes = [(r["id"], np.asarray(r["normal"]), r["offset"] + float(np.dot(r["normal"], shift)))
              for r in records]
    earlier = _earlier_images(folder)
    with ResultWriter(folder) as writer:
        _carry_result_files(folder, writer)
        frames = load_keyframe_depth(capture, keep, config)
        views = load_views(capture.subset(keep), frames, config.max_width,
                           config.memory_budget_bytes())
        charts, images, stats = bake_planes(planes, vertices, faces, plane_id, views, params,
                                            config.memory_budget_bytes(), progress)
        charts = charts_to_frame(charts, shift)
        doc = write_textures(writer, charts, images, stats, params, {
            "views": len(views), "seconds": round(time.perf_counter() - start, 3)})
        writer.commit()
    _remove_stale(folder, earlier - {p["image"] for p in doc["planes"]})
    return doc


RESULT_FILES = ("planar_mesh.ply", "mesh.ply", "planes.json", "report.json")
MANIFEST = ".airplanes-result.json"  # core/results/writer.py: the files of the result


def _carry_result_files(folder: Path, writer) -> None:
    """Stage the result's own files beside the new textures, so that the committed folder is
    the whole result (hard links where the file system allows, else copies)."""
    names = set(RESULT_FILES)
    try:
        with open(folder / MANIFEST, encoding="utf-8") as fh:
            names |= {str(n) for n in json.load(fh)["files"]}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    for name in sorted(names):
        src = folder / name
        if name == INDEX or name.startswith(("texture_", ".")) or not src.is_file():
            continue
        try:
            os.link(src, writer.path(name))
        except OSError:
            shutil.copy2(src, writer.path(name))


def _read_report(folder: Path) -> dict:
    path = folder / "report.json"
    if not path.is_file():
        raise CaptureError(f"{path}: missing (is {folder} a finished result folder?)")
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: unreadable ({exc})") from None


def _keyframe_indices(capture, report: dict, folder: Path) -> list[int]:
    index = {f.name: i for i, f in enumerate(capture.frames)}
    names = report.get("keyframes") or []
    missing = [n for n in names if n not in index]
    if missing or not names:
        raise CaptureError(f"{folder / 'report.json'}: keyframe {missing[0] if missing else '?'} "
                           f"is not in the capture {capture.root} any more")
    return [index[n] for n in names]


def _chart_size(points: np.ndarray, normal, offset: float, params: BakeParams):
    from ..polygons.outline import plane_basis

    u, v = plane_basis(np.asarray(normal, np.float64) / np.linalg.norm(normal))
    st = np.asarray(points, np.float64) @ np.stack([u, v], axis=1)
    ext = st.max(0) - st.min(0) + 2 * (params.margin + 2 * params.texel)
    return tuple(int(np.ceil(x / params.texel)) for x in ext)


def _origin_offset(report: dict, folder: Path) -> np.ndarray:
    """report.json's ``origin_offset`` (zeros in results without one), checked."""
    value = report.get("origin_offset", [0.0, 0.0, 0.0])
    try:
        shift = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        shift = np.zeros(0)
    if shift.shape != (3,) or not np.isfinite(shift).all():
        raise CaptureError(f"{folder / 'report.json'}: origin_offset must be three numbers, "
                           f"got {value!r}")
    return shift


def _earlier_images(folder: Path) -> set[str]:
    """The images the result's earlier bake wrote: its ``textures.json`` lists them (names as
    this module writes them, nothing with a path in it)."""
    try:
        with open(folder / INDEX, encoding="utf-8") as fh:
            names = {str(p["image"]) for p in json.load(fh)["planes"]}
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return set()
    return {n for n in names if re.fullmatch(r"texture_\d+\.png", n)}


def _remove_stale(folder: Path, stale: set[str]) -> None:
    """Images of an earlier bake that the new ``textures.json`` no longer lists (never a file
    the bake did not write: a user's ``texture_*.png`` stays)."""
    for name in stale:
        (folder / name).unlink(missing_ok=True)


__all__ = ["bake_planes", "bake_into", "bake_result", "image_name"]
