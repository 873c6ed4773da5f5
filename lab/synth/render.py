"""Colour frames with Cycles, through ``lab.synth.blender_render`` in a subprocess.

core/ never imports bpy: this module writes the renderer's inputs (texture PNGs, the meshes of
:func:`lab.synth.tessellate.render_meshes` as an npz, a JSON description) to a work folder and
runs ``python -m lab.synth.blender_render RENDER_JSON OUT_DIR`` from the repository root
with the same interpreter (the venv that has bpy).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .scene import Scene
from .tessellate import render_meshes
from .textures import make_texture

REPO = Path(__file__).resolve().parents[2]


def write_render_inputs(scene: Scene, K: np.ndarray, poses: np.ndarray, names: list[str], size,
                        work: Path, samples: int, seed: int, color_format: str = "PNG",
                        threads: int = 2, denoise: bool = True) -> Path:
    tex = work / "textures"
    tex.mkdir(parents=True, exist_ok=True)
    materials = {}
    for name, m in scene.materials.items():
        path = tex / f"{name}.png"
        cv2.imwrite(str(path), make_texture(m.texture)[:, :, ::-1])
        materials[name] = {"image": f"textures/{name}.png", "roughness": m.roughness,
                           "emission": m.emission}
    arrays, objects = {}, []
    for i, mesh in enumerate(render_meshes(scene)):
        key = f"m{i}"
        arrays[f"{key}_v"] = mesh["v"].astype(np.float64)
        arrays[f"{key}_f"] = mesh["f"].astype(np.int32)
        arrays[f"{key}_uv"] = mesh["uv"].astype(np.float32)
        arrays[f"{key}_n"] = mesh["n"].astype(np.float32)
        objects.append({"key": key, "material": mesh["material"], "smooth": mesh["smooth"]})
    np.savez(work / "meshes.npz", **arrays)
    d = scene.to_dict()
    spec = {
        "width": int(size[0]), "height": int(size[1]), "samples": int(samples), "seed": int(seed),
        "threads": int(threads), "denoise": bool(denoise), "exposure": float(scene.exposure),
        "color_format": color_format, "quality": 92, "K": np.asarray(K).tolist(),
        "frames": [{"name": n, "cam_to_world": np.asarray(p).tolist()}
                   for n, p in zip(names, poses)],
        "meshes": "meshes.npz", "objects": objects, "materials": materials, "lights": d["lights"],
    }
    path = work / "render.json"
    path.write_text(json.dumps(spec), encoding="utf-8")
    return path


def render_cycles(scene: Scene, K: np.ndarray, poses: np.ndarray, names: list[str], size,
                  out_dir: Path,
                  samples: int = 8, seed: int = 0, color_format: str = "png", threads: int = 2,
                  denoise: bool = True, progress: Callable[[int, int, float], None] | None = None
                  ) -> tuple[list[float], float]:
    """Render ``frame-NNNNNN.color.png|jpg`` into ``out_dir``; returns the wall seconds of each
    frame and the CPU seconds of the whole render process (a measure that does not depend on how
    busy the machine is).

    Cycles writes lossless PNGs into the work folder; they are re-encoded here, which drops the
    render-time metadata Cycles stamps into them (so equal pixels give equal files) and makes a
    JPEG from the lossless image when one is asked for."""
    with tempfile.TemporaryDirectory(prefix="synth-render-") as tmp:
        rendered = Path(tmp) / "frames"
        rendered.mkdir()
        spec = write_render_inputs(scene, K, poses, names, size, Path(tmp), samples, seed, "PNG",
                                   threads, denoise)
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cmd = [sys.executable, "-m", "lab.synth.blender_render", str(spec), str(rendered)]
        proc = subprocess.Popen(cmd, cwd=str(REPO), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT,
                                text=True)
        seconds, tail = [], []
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("SYNTH_RENDER "):
                msg = json.loads(line[len("SYNTH_RENDER "):])
                seconds.append(msg["seconds"])
                if progress is not None:
                    progress(msg["frame"] + 1, msg["of"], msg["seconds"])
            else:
                tail = (tail + [line.rstrip()])[-30:]
        if proc.wait() != 0 or len(seconds) != len(names):
            raise RuntimeError("Cycles render failed (exit code %s; --renderer raster colours "
                               "frames without Blender):\n%s" % (proc.returncode, "\n".join(tail)))
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        params = ([cv2.IMWRITE_PNG_COMPRESSION, 6] if color_format == "png"
                  else [cv2.IMWRITE_JPEG_QUALITY, 92])
        for name in names:
            image = cv2.imread(str(rendered / f"{name}.color.png"), cv2.IMREAD_COLOR)
            if image is None or not cv2.imwrite(str(Path(out_dir) / f"{name}.color.{color_format}"),
                                                image, params):
                raise RuntimeError(f"Cycles output for {name} is missing or cannot be written")
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    return seconds, cpu
