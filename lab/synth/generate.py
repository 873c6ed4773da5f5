"""Generate one synthetic scene folder (the layout of docs/CONTRACTS.md, "Synthetic scene folder").

Everything is written to a hidden temporary folder next to ``out`` and renamed into place at the
end, so a failed run leaves no half-written scene; a killed run's folder is removed by the next run
(:func:`clean_stale`). Everything except colour comes from the
analytic ray caster, so depth, instance masks and the ground truth agree exactly; the same seed and
preset give byte-identical depth and ground truth (and colour, with the same renderer, samples and
machine).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import time
import zlib
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from core.results.ply import write_ply
from core.results.stale import OWNER_MARKER, dead_owned, mark_owner

from .camera import camera_path, intrinsics
from .gt import Visibility, planes_table
from .noise import apply_sensor_noise
from .presets import PRESETS, build_scene
from .raster import TextureSet, exposure_for, radiance
from .raycast import Geometry, cast
from .tessellate import gt_mesh
from .textures import linear_to_srgb

RENDERERS = ("cycles", "raster")
# Cycles adds the light bounced around the room, which the raster estimate only approximates.
CYCLES_EXPOSURE_OFFSET = -0.5


def _rngs(seed: int, preset: str, attempt: int) -> list[np.random.Generator]:
    ss = np.random.SeedSequence([int(seed), zlib.crc32(preset.encode()), attempt])
    return [np.random.default_rng(s) for s in ss.spawn(4)]


def _matrix_txt(path: Path, m: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{x:.9f}" for x in row) for row in np.asarray(m)) + "\n")


def _imwrite(path: Path, image: np.ndarray, params: list[int] | None = None) -> None:
    if not cv2.imwrite(str(path), image, params or [cv2.IMWRITE_PNG_COMPRESSION, 6]):
        raise OSError(f"cannot write {path}")


def _depth_mm(depth_m: np.ndarray) -> np.ndarray:
    d = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
    return np.clip(np.round(d * 1000.0), 0, 65534).astype(np.uint16)


_SCENE_FILE = re.compile(
    r"(camera-intrinsics\.txt|frame-\d{6}\.(color\.png|color\.jpg|depth\.png|pose\.txt)|"
    r"gt/(planes\.json|planes_mesh\.ply|scene\.json|report\.json)|"
    r"gt/instances/frame-\d{6}\.png|gt/depth_clean/frame-\d{6}\.depth\.png)")


def _scene_files(folder: Path) -> list[str]:
    """Every file under ``folder`` as a relative POSIX path (not a staging folder's marker)."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if (p.is_file() or p.is_symlink()) and p != folder / OWNER_MARKER)


STAGING, OLD = "synth-staging", "synth-old"  # owner markers (core/results/stale.py)


def _hidden(out: Path, kind: str) -> Path:
    """A new hidden folder beside ``out`` (``.NAME.tmp-PID-*``, ``.NAME.old-PID-*``), marked as
    this run's so that the next run can remove it if this one is killed."""
    tag = "tmp" if kind == STAGING else "old"
    folder = Path(tempfile.mkdtemp(prefix=f".{out.name}.{tag}-{os.getpid()}-", dir=out.parent))
    mark_owner(folder, kind, out=str(out))
    return folder


def clean_stale(parent: Path) -> list[str]:
    """Undo what killed synth runs left in ``parent`` (markers naming a dead owner only): an old
    scene moved aside is put back when its folder is gone, a user's files carried into a staging
    folder go back to their scene, then those folders are removed. Returns what was done."""
    done = []
    for kind, pattern in ((OLD, ".*.old-*"), (STAGING, ".*.tmp-*")):
        for folder in sorted(parent.glob(pattern)):
            owner = dead_owned(folder, (kind,))
            out = Path(str(owner.get("out", ""))) if owner else None
            if out is None or out.parent != parent:
                continue
            if kind == OLD and (folder / out.name).is_dir() and not out.exists():
                os.replace(folder / out.name, out)
                done.append(f"restored {out.name}")
            elif kind == STAGING:
                done += _put_back(folder, out)
            shutil.rmtree(folder, ignore_errors=True)
            done.append(f"removed {folder.name}")
    return done


def _put_back(staging: Path, out: Path) -> list[str]:
    """Files a killed publish had carried from ``out`` into ``staging`` (those the staged
    report does not list), moved back."""
    try:
        listed = set(json.loads((staging / "gt" / "report.json").read_text())["files"])
    except (OSError, ValueError, KeyError, TypeError):
        return []  # no report yet: nothing was carried (that starts after it is written)
    moved = []
    for rel in _scene_files(staging):
        if rel not in listed and out.is_dir() and not (out / rel).exists():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / rel, out / rel)
            moved.append(f"put back {rel}")
    return moved


def _written_by_synth(old: Path) -> set[str]:
    """The files of an earlier scene that synth wrote: those its report lists, or (scenes from
    before the list) those named as synth names them."""
    try:
        listed = json.loads((old / "gt" / "report.json").read_text()).get("files")
    except (OSError, ValueError, AttributeError):
        listed = None
    if isinstance(listed, list):
        return {str(x) for x in listed}
    return {f for f in _scene_files(old) if _SCENE_FILE.fullmatch(f)}


def _publish(staging: Path, out: Path) -> None:
    """Move ``staging`` to ``out``, replacing an earlier synthetic scene. Files in ``out`` that
    synth did not write are moved into the new scene first: never deleted."""
    if out.exists():
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        elif (out / "gt" / "report.json").is_file():
            ours, new = _written_by_synth(out), set(_scene_files(staging))
            for rel in _scene_files(out):
                if rel not in ours and rel not in new:
                    (staging / rel).parent.mkdir(parents=True, exist_ok=True)
                    os.replace(out / rel, staging / rel)
            old = _hidden(out, OLD)
            os.replace(out, old / out.name)
            os.replace(staging, out)
            (out / OWNER_MARKER).unlink(missing_ok=True)
            shutil.rmtree(old, ignore_errors=True)
            return
        else:
            raise FileExistsError(
                f"{out} exists and is not a synthetic scene; choose another folder")
    os.replace(staging, out)
    (out / OWNER_MARKER).unlink(missing_ok=True)


def build(seed: int, preset: str, frames: int, size: tuple[int, int]):
    """The scene, its geometry, K and poses (retrying a scene whose free space is too tight)."""
    for attempt in range(8):
        rng_scene, rng_cam, rng_noise, rng_color = _rngs(seed, preset, attempt)
        scene = build_scene(preset, seed, rng_scene)
        geom = Geometry(scene)
        style = {}
        if preset == "varied":
            from .varied import camera_style

            style = camera_style(rng_cam)
        K = intrinsics(size, rng_cam)
        try:
            poses = camera_path(scene, geom, K, size, frames, rng_cam, **style)
        except RuntimeError:
            continue
        return scene, geom, K, poses, rng_noise, rng_color
    raise RuntimeError(f"no camera path found for preset {preset!r} seed {seed}")


def generate_scene(out: str | os.PathLike, seed: int, preset: str = "default", frames: int = 60,
                   size: tuple[int, int] = (320, 240), depth_noise: bool = False, samples: int = 8,
                   renderer: str = "cycles", color_format: str = "png", gt_spacing: float = 0.02,
                   threads: int = 2, progress: Callable[[float, str], None] | None = None) -> dict:
    """Write a scene to ``out``; returns its report (also ``gt/report.json``)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    if renderer not in RENDERERS:
        raise ValueError(f"unknown renderer {renderer!r}; choose one of {', '.join(RENDERERS)}")
    if color_format not in ("png", "jpg"):
        raise ValueError("color_format must be png or jpg")
    if frames < 2:
        raise ValueError("frames must be at least 2")
    if not 0.002 <= gt_spacing <= 0.5:
        raise ValueError("gt_spacing must be between 0.002 and 0.5 m")
    report_progress = progress or (lambda f, m: None)
    out = Path(out).expanduser().resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_stale(out.parent)  # a killed run's staging (by its marker, owner dead)
    if out.exists() and not (out.is_dir() and (not any(out.iterdir())
                                               or (out / "gt" / "report.json").is_file())):
        raise FileExistsError(  # before rendering, not after (_publish checks again)
            f"{out} exists and is not a synthetic scene; choose another folder")
    seconds: dict[str, float] = {}
    t_all = time.perf_counter()

    t = time.perf_counter()
    scene, geom, K, poses, rng_noise, rng_color = build(seed, preset, frames, size)
    seconds["scene_and_path"] = time.perf_counter() - t
    report_progress(0.05, "scene built")

    # One exposure for the whole walk (no auto-exposure flicker), from a quick low-res shading.
    t = time.perf_counter()
    textures = TextureSet(scene)
    small = (max(size[0] // 4, 16), max(size[1] // 4, 12))
    Ks = np.diag([small[0] / size[0], small[1] / size[1], 1.0]) @ K
    exposure = exposure_for([radiance(geom, textures, Ks, p, small, 1)
                             for p in poses[:: max(len(poses) // 6, 1)]])
    # Emission strengths are given as brightness on screen (1 = white), so scale them by the
    # exposure: a window stays bright however dim the room is.
    for m in scene.materials.values():
        if m.emission > 0:
            m.emission = round(m.emission * 2.0 ** -exposure, 6)
    scene.exposure = exposure + (CYCLES_EXPOSURE_OFFSET if renderer == "cycles" else 0.0)
    seconds["exposure"] = time.perf_counter() - t

    staging = _hidden(out, STAGING)
    try:
        (staging / "gt" / "instances").mkdir(parents=True)
        if depth_noise:
            (staging / "gt" / "depth_clean").mkdir()
        names = [f"frame-{k:06d}" for k in range(len(poses))]
        _matrix_txt(staging / "camera-intrinsics.txt", K)

        t = time.perf_counter()
        V, F, plane_id, surface = gt_mesh(scene, gt_spacing)
        vis = Visibility(V, surface, geom)
        seconds["gt_mesh"] = time.perf_counter() - t

        plane_of = np.append(geom.plane_ids, np.int32(-1))
        ir = np.append(np.array([scene.materials[m].ir_dropout for m in scene.surface_materials()]),
                       0.0)
        ext = ".png" if color_format == "png" else ".jpg"
        params = ([cv2.IMWRITE_PNG_COMPRESSION, 6] if color_format == "png"
                  else [cv2.IMWRITE_JPEG_QUALITY, 92])
        for key in ("raycast", "visibility", "noise", "raster", "write"):
            seconds[key] = 0.0
        for k, (name, pose) in enumerate(zip(names, poses)):
            t = time.perf_counter()
            hits = cast(geom, K, pose, size, shading=depth_noise)
            seconds["raycast"] += time.perf_counter() - t
            t = time.perf_counter()
            vis.update(hits, K, pose)
            seconds["visibility"] += time.perf_counter() - t
            clean = _depth_mm(hits.depth)
            depth = clean
            if depth_noise:
                t = time.perf_counter()
                ray_n = hits.rays / np.linalg.norm(hits.rays, axis=-1, keepdims=True)
                cos_inc = np.abs(np.einsum("hwk,hwk->hw", ray_n, hits.normal))
                noisy = apply_sensor_noise(hits.depth, cos_inc, rng_noise,
                                           ir_dropout=ir[hits.surface])
                depth = _depth_mm(noisy)
                seconds["noise"] += time.perf_counter() - t
            if renderer == "raster":
                t = time.perf_counter()
                rad = radiance(geom, textures, K, pose, size) * 2.0 ** scene.exposure
                srgb = linear_to_srgb(rad) + rng_color.normal(0, 0.004, rad.shape)
                color = np.clip(np.round(srgb * 255), 0, 255).astype(np.uint8)
                seconds["raster"] += time.perf_counter() - t
            t = time.perf_counter()
            inst = (plane_of[hits.surface] + 1).astype(np.uint16)
            _imwrite(staging / "gt" / "instances" / f"{name}.png", inst)
            _imwrite(staging / f"{name}.depth.png", depth)
            if depth_noise:
                _imwrite(staging / "gt" / "depth_clean" / f"{name}.depth.png", clean)
            _matrix_txt(staging / f"{name}.pose.txt", pose)
            if renderer == "raster":
                _imwrite(staging / f"{name}.color{ext}", color[:, :, ::-1], params)
            seconds["write"] += time.perf_counter() - t
            report_progress(0.05 + 0.35 * (k + 1) / len(poses), f"depth {k + 1}/{len(poses)}")

        t = time.perf_counter()
        write_ply(staging / "gt" / "planes_mesh.ply", V, F,
                  {"plane_id": plane_id.astype(np.int32), "visible": vis.visible.astype(np.uint8)})
        planes = planes_table(scene)
        (staging / "gt" / "planes.json").write_text(json.dumps({"planes": planes}, indent=1))
        (staging / "gt" / "scene.json").write_text(json.dumps(scene.to_dict()))
        seconds["write"] += time.perf_counter() - t

        color_seconds: list[float] = []
        cycles_cpu = None
        if renderer == "cycles":
            from .render import render_cycles

            t = time.perf_counter()
            color_seconds, cycles_cpu = render_cycles(
                scene, K, poses, names, size, staging, samples=samples, seed=seed,
                color_format=color_format, threads=threads,
                progress=lambda i, n, s: report_progress(0.4 + 0.6 * i / n, f"colour {i}/{n}"))
            seconds["cycles"] = time.perf_counter() - t
        seconds["total"] = time.perf_counter() - t_all

        color_total = seconds.get("cycles", seconds["raster"])
        report = {
            "generator": "lab.synth", "version": 1, "seed": int(seed), "preset": preset,
            "resolved_preset": scene.preset, "frames": len(poses), "size": list(size),
            "depth_noise": bool(depth_noise), "renderer": renderer,
            "samples": int(samples) if renderer == "cycles" else None, "color_format": color_format,
            "gt_spacing": gt_spacing, "exposure": scene.exposure,
            "counts": {"planes": len(planes), "rects": len(scene.rects),
                       "primitives": len(scene.prims), "lights": len(scene.lights),
                       "gt_vertices": int(len(V)), "gt_faces": int(len(F)),
                       "gt_visible_vertices": int(vis.visible.sum())},
            "seconds": {k: round(v, 3) for k, v in seconds.items()},
            "seconds_per_frame": {"color": round(color_total / len(poses), 3),
                                  "total": round(seconds["total"] / len(poses), 3)},
            "complete": True,
        }
        if color_seconds:
            report["seconds_per_frame"]["cycles_render"] = round(float(np.median(color_seconds)), 3)
            report["seconds"]["cycles_cpu"] = round(cycles_cpu, 3)
            report["seconds_per_frame"]["cycles_cpu"] = round(cycles_cpu / len(poses), 3)
        report["files"] = _scene_files(staging) + ["gt/report.json"]
        (staging / "gt" / "report.json").write_text(json.dumps(report, indent=1))
        _publish(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    report_progress(1.0, "done")
    return report
