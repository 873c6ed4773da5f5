"""Headless use: capture -> worker (blocking) -> imported planes -> saved .blend (+ a PNG).

It drives the same operators a user clicks, so a batch result is what the UI would give. Run it
through ``tools/headless.py`` (bpy module or ``blender -b --python``), or from any script once the
extension is enabled::

    from bl_ext.user_default.airplanes.airplanes_blender import batch
    batch.run("/data/room", "/out/room.blend", png="/out/room.png")

A result folder the worker already wrote (``python -m core batch``) is imported instead of
reconstructed: :func:`run_result`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import bpy

from . import plane_cleanup
from .render import render_png


@dataclass
class BatchResult:
    collection: str
    planes: int
    blend: Path | None
    png: Path | None


def save_blend_atomic(path: str | os.PathLike) -> Path:
    """Save the open file as ``path``: written under a temporary name, then renamed into place,
    so an interrupted save never leaves a broken .blend under the final name."""
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.stem}.partial.blend")
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(partial), copy=True, check_existing=False)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path


def run(capture: str | os.PathLike, blend: str | os.PathLike | None,
        png: str | os.PathLike | None = None, output_dir: str | os.PathLike | None = None,
        samples: int = 16, resolution: tuple[int, int] = (960, 720),
        clean: bool = False) -> BatchResult:
    """Reconstruct ``capture``, import its planes, optionally render ``png``, save ``blend``
    (``None``: leave the planes in the open file, unsaved).

    ``clean`` replaces every plane's triangles by its simplified polygons and closes the gaps
    between neighbouring planes (the Simplify Planes and Close Gaps tools) before the render.

    Raises RuntimeError with the worker's or importer's message when a step fails.
    """
    scene = bpy.context.scene
    before = set(bpy.data.collections)
    result = bpy.ops.airplanes.reconstruct(capture=str(capture),
                                           output_dir=str(output_dir or ""))
    if result != {"FINISHED"}:
        raise RuntimeError(f"reconstruction did not finish: {scene.airplanes.message}")
    return _finish(_new_collection(before), blend, png, samples, resolution, clean)


def run_result(result_dir: str | os.PathLike, blend: str | os.PathLike | None,
               png: str | os.PathLike | None = None, samples: int = 16,
               resolution: tuple[int, int] = (960, 720), clean: bool = False) -> BatchResult:
    """As :func:`run`, for a result folder the worker already wrote: imported, not redone."""
    before = set(bpy.data.collections)
    try:
        result = bpy.ops.airplanes.import_result(directory=str(result_dir))
    except RuntimeError as exc:  # the operator's error report
        raise RuntimeError(f"{result_dir}: {exc}") from None
    if result != {"FINISHED"}:
        raise RuntimeError(f"{result_dir}: the result could not be imported")
    return _finish(_new_collection(before), blend, png, samples, resolution, clean)


def _new_collection(before: set):
    new = [c for c in bpy.data.collections if c not in before and "airplanes_result" in c]
    if not new:
        raise RuntimeError("the reconstruction imported no planes")
    return new[0]


def _finish(collection, blend, png, samples: int, resolution: tuple[int, int],
            clean: bool) -> BatchResult:
    scene = bpy.context.scene
    objects = [o for o in collection.objects if o.type == "MESH"]
    if clean:
        plane_cleanup.simplify_planes(objects)
        plane_cleanup.close_plane_gaps(objects)
    png_path = None
    if png is not None:
        png_path = render_png(scene, objects, png, samples=samples, resolution=resolution)
    blend_path = save_blend_atomic(blend) if blend is not None else None
    return BatchResult(collection.name, len(objects), blend_path, png_path)
