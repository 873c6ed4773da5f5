"""Cycles pictures of photo-textured clean planes from a held-out camera, beside its photograph.

``.venv/bin/python -m lab.evaluate.texture_pictures RESULT --out PICTURE.jpg [--frame NAME]
[--every 5] [--samples 16] [--width 320]`` (the ``.venv`` has both bpy and OpenCV):

1. RESULT is copied and every ``every``-th capture frame is dropped from the copy's keyframes
   (report.json); the copy's textures are baked from the rest (``python -m core texture``), so
   the held-out photographs give the textures no colour (as ``lab.evaluate.texture`` does).
2. The copy is imported through the extension (installed from this checkout into a throw-away
   Blender user folder), its planes simplified into clean polygons and their gaps closed
   (Simplify Planes, Close Gaps), textured.
3. A camera with the held-out frame's intrinsics and pose (the extension's camera conventions)
   renders the planes with Cycles on the CPU, each shaded by its texture alone (emission, Standard
   view transform: the photographs' lighting is in the texture), denoised where Cycles can.
4. PICTURE is photograph | render. Without ``--frame`` the held-out frame whose sensor depth lies
   on the planes (within 5 cm) at the most pixels is used.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from core.capture import scale_intrinsics
from core.cli.polygons import read_result
from core.config import ReconstructionConfig, config_fields
from core.depth.keyframes import load_keyframe_depth
from core.depth.sensor import load_color_for_depth
from core.readers import read_capture
from core.readers.color_intrinsics import with_color_intrinsics

REPO = Path(__file__).resolve().parents[2]
EXTENSION = "bl_ext.user_default.airplanes"


def held_out_copy(result: Path, work: Path, every: int) -> tuple[Path, list[int], dict]:
    """A copy of ``result`` whose textures are baked without the held-out frames; returns it,
    the held-out frame indices and its report."""
    copy = work / result.name
    shutil.copytree(result, copy)
    report = json.loads((copy / "report.json").read_text())
    capture = read_capture(report["capture"])
    index = {f.name: i for i, f in enumerate(capture.frames)}
    report["keyframes"] = [n for n in report["keyframes"] if index[n] % every != 0]
    (copy / "report.json").write_text(json.dumps(report, indent=1))
    run = subprocess.run([sys.executable, "-m", "core", "texture", str(copy)], cwd=REPO,
                         capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"baking {copy} failed: {run.stdout[-2000:]}{run.stderr[-2000:]}")
    return copy, [i for i in range(len(capture.frames)) if i % every == 0], report


def camera_view(report: dict, frame_index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                         np.ndarray]:
    """(K, camera-to-world, photograph RGB uint8, sensor depth) of one frame at the working
    resolution, as the bake and ``lab.evaluate.texture`` see it."""
    known = {f.name for f in config_fields()}
    config = ReconstructionConfig(**{k: v for k, v in report["config"].items() if k in known})
    capture = with_color_intrinsics(read_capture(report["capture"]), config.color_intrinsics)
    capture = capture.scaled(config.scale)
    frames = load_keyframe_depth(capture, [frame_index], config)
    size = (frames.depths.shape[2], frames.depths.shape[1])
    photo = load_color_for_depth(capture.frames[frame_index], size)
    return frames.Ks[0], frames.poses[0], photo, frames.depths[0]


def plane_pixels(result: Path, K, pose, depth) -> int:
    """Pixels whose sensor depth lies within 5 cm of one of the result's planes."""
    records, _, _ = read_result(result)
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    points = (rays * depth[..., None]).reshape(-1, 3) @ pose[:3, :3].T + pose[:3, 3]
    near = np.zeros(len(points), bool)
    for r in records:
        near |= np.abs(points @ np.asarray(r["normal"]) + r["offset"]) < 0.05
    return int((near & (depth.reshape(-1) > 0)).sum())


def render_planes(copy: Path, K, pose, size: tuple[int, int], samples: int, png: Path) -> None:
    """Import ``copy`` with the extension, clean its planes, render from the camera to ``png``."""
    import bpy

    sys.path.insert(0, str(REPO / "tools"))
    from headless import ensure_extension

    package = ensure_extension(install=True)
    batch = __import__(f"{package.__name__}.airplanes_blender.batch", fromlist=["run_result"])
    cameras = __import__(f"{package.__name__}.airplanes_blender.cameras",
                         fromlist=["camera_settings"])
    bpy.ops.wm.read_homefile(use_empty=True)
    done = batch.run_result(copy, None, clean=True)
    objects = [o for o in bpy.data.collections[done.collection].objects if o.type == "MESH"]
    scene = bpy.context.scene
    cam = bpy.data.objects.new("Held-out camera", bpy.data.cameras.new("Held-out camera"))
    scene.collection.objects.link(cam)
    cam.parent = objects[0].parent  # the capture frame the planes sit in
    settings = cameras.camera_settings(K, size)
    cameras._set_intrinsics(cam.data, settings)
    cam.matrix_basis = cameras._blender_pose(pose)
    cam.data.clip_start = 0.02
    scene.camera = cam
    for obj in objects:
        for slot in obj.material_slots:
            _emission_only(slot.material)
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.pixel_aspect_x = settings["pixel_aspect_x"]
    scene.render.pixel_aspect_y = settings["pixel_aspect_y"]
    scene.render.resolution_percentage = 100
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    import _cycles  # Cycles' own module: says whether OpenImageDenoise is built in

    denoise = bool(getattr(_cycles, "with_openimagedenoise", False))
    scene.cycles.use_denoising = denoise
    if denoise:
        scene.cycles.denoiser = "OPENIMAGEDENOISE"
    scene.view_settings.view_transform = "Standard"
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    world.color = (0.02, 0.02, 0.02)  # holes (no plane, or unseen texels) show dark grey
    background = world.node_tree.nodes.get("Background") if world.node_tree else None
    if background is not None:
        background.inputs["Color"].default_value = (0.02, 0.02, 0.02, 1.0)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(png)
    bpy.ops.render.render(write_still=True)


def _emission_only(material) -> None:
    """The material shows its photo texture as it is: emission, transparent where the texture
    is (unseen texels)."""
    tree = material.node_tree
    tex = tree.nodes.get("AirPlanes Photo Texture")
    if tex is None:
        return
    out = next(n for n in tree.nodes if n.type == "OUTPUT_MATERIAL")
    emit = tree.nodes.new("ShaderNodeEmission")
    clear = tree.nodes.new("ShaderNodeBsdfTransparent")
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(tex.outputs["Color"], emit.inputs["Color"])
    tree.links.new(tex.outputs["Alpha"], mix.inputs["Fac"])
    tree.links.new(clear.outputs[0], mix.inputs[1])
    tree.links.new(emit.outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], out.inputs["Surface"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.evaluate.texture_pictures",
                                description=__doc__.split("\n")[0])
    p.add_argument("result", type=Path)
    p.add_argument("--out", type=Path, required=True, help="the JPEG to write")
    p.add_argument("--frame", help="held-out frame name (default: the one seeing most plane)")
    p.add_argument("--every", type=int, default=5, help="hold out every N-th frame")
    p.add_argument("--samples", type=int, default=16, help="Cycles samples per pixel")
    p.add_argument("--width", type=int, default=320, help="render width in pixels")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="airplanes-texture-pictures-") as tmp:
        os.environ.setdefault("BLENDER_USER_RESOURCES", str(Path(tmp) / "blender-user"))
        os.environ.setdefault("AIRPLANES_PYTHON", sys.executable)
        copy, held, report = held_out_copy(args.result, Path(tmp), args.every)
        names = [f.name for f in read_capture(report["capture"]).frames]
        if args.frame:
            if args.frame not in names or names.index(args.frame) not in held:
                raise SystemExit(f"--frame {args.frame}: not a held-out frame of the capture")
            pick = names.index(args.frame)
        else:
            pick = max(held, key=lambda i: plane_pixels(copy, *_kpd(report, i)))
        K, pose, photo, _ = camera_view(report, pick)
        h, w = photo.shape[:2]
        size = (args.width, round(h * args.width / w))
        png = Path(tmp) / "render.png"
        render_planes(copy, scale_intrinsics(K, (w, h), size), pose, size, args.samples, png)
        render = cv2.imread(str(png), cv2.IMREAD_COLOR)
        small = cv2.resize(photo[..., ::-1], size, interpolation=cv2.INTER_AREA)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.out), np.concatenate([small, render], axis=1),
                    [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"{args.out}: held-out frame {names[pick]} (photograph | Cycles render)")
    return 0


def _kpd(report: dict, i: int):
    K, pose, _, depth = camera_view(report, i)
    return K, pose, depth


if __name__ == "__main__":
    sys.exit(main())
