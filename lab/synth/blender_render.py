"""Colour frames of a synthetic room with Cycles on the CPU.

``python -m lab.synth.blender_render RENDER_JSON OUT_DIR`` (run by lab/synth/render.py).
Self-contained on purpose (bpy, numpy, json and the standard library only): core/ never imports
bpy, and this script needs nothing from core/.

RENDER_JSON (paths relative to its folder)::

    {"width", "height", "samples", "seed", "threads", "denoise", "exposure" (stops),
     "color_format": "PNG" | "JPEG", "quality",
     "K": 3x3, "frames": [{"name", "cam_to_world": 4x4 OpenCV axes}],
     "meshes": "meshes.npz", "objects": [{"key", "material", "smooth"}],
     "materials": {name: {"image", "roughness", "emission"}},
     "lights": [{"kind", "position", "direction", "power", "color", "size", "radius", "angle"}]}

The npz holds ``{key}_v`` (n, 3) vertices, ``{key}_f`` (m, 3) triangles, ``{key}_uv`` (n, 2) and
``{key}_n`` (n, 3) vertex normals. Prints one line ``SYNTH_RENDER {json}`` per finished frame.

Camera: OpenCV (x right, y down, z forward) to Blender (x right, y up, looking down -z) flips
the y and z axes. The sensor is fitted horizontally, ``lens = fx * sensor_width / W``, and the
principal point becomes the lens shift, in units of the larger image side.
"""

import json
import os
import sys
import time

import bpy
import numpy as np


def _reset() -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)


def _render_settings(scene, spec: dict) -> None:
    scene.render.engine = "CYCLES"
    try:
        prefs = bpy.context.preferences.addons["cycles"].preferences
        prefs.compute_device_type = "NONE"
    except (KeyError, AttributeError, TypeError):
        pass
    scene.cycles.device = "CPU"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = int(spec.get("threads", 2))
    scene.render.resolution_x = int(spec["width"])
    scene.render.resolution_y = int(spec["height"])
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    scene.render.use_persistent_data = True
    scene.render.film_transparent = False
    cy = scene.cycles
    cy.samples = int(spec["samples"])
    cy.use_adaptive_sampling = False
    cy.use_animated_seed = False
    cy.max_bounces, cy.diffuse_bounces, cy.glossy_bounces = 3, 2, 1
    cy.transmission_bounces, cy.transparent_max_bounces, cy.volume_bounces = 0, 2, 0
    cy.caustics_reflective = cy.caustics_refractive = False
    cy.sample_clamp_indirect = 5.0
    cy.use_auto_tile = True
    cy.tile_size = 64
    cy.use_denoising = False
    if spec.get("denoise", True):
        try:
            cy.denoiser = "OPENIMAGEDENOISE"
            cy.use_denoising = True
        except (TypeError, AttributeError):
            cy.use_denoising = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = float(spec.get("exposure", 0.0))
    scene.view_settings.gamma = 1.0
    # No metadata that changes from run to run (render time, date) in the written files.
    for name in dir(scene.render):
        if name.startswith("use_stamp"):
            try:
                setattr(scene.render, name, False)
            except (AttributeError, TypeError):
                pass
    fmt = spec.get("color_format", "PNG")
    settings = scene.render.image_settings
    settings.file_format = fmt
    settings.color_mode = "RGB"
    if fmt == "PNG":
        settings.color_depth = "8"
        settings.compression = 15
    else:
        settings.quality = int(spec.get("quality", 92))
    scene.render.use_file_extension = False
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        bg.inputs["Strength"].default_value = 0.0
    scene.world = world


def _material(name: str, spec: dict, base: str):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    for n in list(nodes):
        nodes.remove(n)
    out = nodes.new("ShaderNodeOutputMaterial")
    coord = nodes.new("ShaderNodeTexCoord")
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = bpy.data.images.load(os.path.join(base, spec["image"]))
    tex.image.colorspace_settings.name = "sRGB"
    tex.interpolation = "Linear"
    tex.extension = "REPEAT"
    links.new(coord.outputs["UV"], tex.inputs["Vector"])
    if spec.get("emission", 0.0) > 0:
        shader = nodes.new("ShaderNodeEmission")
        shader.inputs["Strength"].default_value = float(spec["emission"])
        links.new(tex.outputs["Color"], shader.inputs["Color"])
        links.new(shader.outputs["Emission"], out.inputs["Surface"])
    else:
        shader = nodes.new("ShaderNodeBsdfPrincipled")
        shader.inputs["Roughness"].default_value = float(spec.get("roughness", 0.7))
        links.new(tex.outputs["Color"], shader.inputs["Base Color"])
        links.new(shader.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _mesh_object(name: str, v, f, uv, n, smooth: bool, material):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(v.astype(np.float64).tolist(), [], f.astype(np.int64).tolist())
    layer = mesh.uv_layers.new(name="UVMap")
    layer.data.foreach_set("uv", uv[f].astype(np.float32).ravel())
    if smooth:
        mesh.polygons.foreach_set("use_smooth", np.ones(len(f), dtype=bool))
        try:
            mesh.normals_split_custom_set_from_vertices(n.astype(np.float64).tolist())
        except (AttributeError, RuntimeError, TypeError):
            pass
    mesh.materials.append(material)
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _rotation_to(direction) -> np.ndarray:
    """A rotation taking the local -z axis (where Blender lights point) to ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    z = -d / np.linalg.norm(d)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _quaternion(R: np.ndarray) -> tuple:
    """(w, x, y, z) unit quaternion of a 3x3 rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q) / np.linalg.norm(q)
    return tuple(float(x) for x in q)


def _place(obj, M: np.ndarray) -> None:
    """Put ``obj`` at the rigid 4x4 transform ``M``. (Assigning a plain nested list to
    ``matrix_world`` is silently ignored, so location and rotation are set instead.)"""
    obj.rotation_mode = "QUATERNION"
    obj.rotation_quaternion = _quaternion(M[:3, :3])
    obj.location = tuple(float(x) for x in M[:3, 3])


def _light(i: int, spec: dict) -> None:
    kind = spec["kind"]
    data = bpy.data.lights.new(f"light{i}",
                               type={"point": "POINT", "area": "AREA", "spot": "SPOT"}[kind])
    data.energy = float(spec["power"])
    data.color = tuple(spec["color"])
    if kind == "area":
        data.shape = "SQUARE"
        data.size = float(spec["size"])
    else:
        data.shadow_soft_size = float(spec["radius"])
    if kind == "spot":
        data.spot_size = float(spec["angle"])
    obj = bpy.data.objects.new(f"light{i}", data)
    bpy.context.scene.collection.objects.link(obj)
    M = np.eye(4)
    M[:3, :3] = _rotation_to(spec["direction"])
    M[:3, 3] = spec["position"]
    _place(obj, M)
    if hasattr(obj, "visible_camera"):
        obj.visible_camera = False


def camera_matrix(cam_to_world) -> np.ndarray:
    """Blender camera matrix_world from an OpenCV camera-to-world pose."""
    return np.asarray(cam_to_world, dtype=np.float64) @ np.diag([1.0, -1.0, -1.0, 1.0])


def _camera(scene, K, width: int, height: int):
    data = bpy.data.cameras.new("camera")
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = 36.0
    data.lens = float(K[0][0]) * data.sensor_width / width
    side = max(width, height)
    data.shift_x = ((width - 1) / 2 - float(K[0][2])) / side
    data.shift_y = (float(K[1][2]) - (height - 1) / 2) / side
    data.clip_start, data.clip_end = 0.01, 100.0
    obj = bpy.data.objects.new("camera", data)
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def render(spec_path: str, out_dir: str) -> list[float]:
    with open(spec_path, encoding="utf-8") as fh:
        spec = json.load(fh)
    base = os.path.dirname(os.path.abspath(spec_path))
    _reset()
    scene = bpy.context.scene
    _render_settings(scene, spec)
    mats = {name: _material(name, m, base) for name, m in spec["materials"].items()}
    arrays = np.load(os.path.join(base, spec["meshes"]), allow_pickle=False)
    for obj in spec["objects"]:
        k = obj["key"]
        _mesh_object(k, arrays[f"{k}_v"], arrays[f"{k}_f"], arrays[f"{k}_uv"], arrays[f"{k}_n"],
                     bool(obj["smooth"]), mats[obj["material"]])
    for i, li in enumerate(spec["lights"]):
        _light(i, li)
    cam = _camera(scene, spec["K"], int(spec["width"]), int(spec["height"]))
    ext = ".png" if spec.get("color_format", "PNG") == "PNG" else ".jpg"
    seconds = []
    for k, frame in enumerate(spec["frames"]):
        t0 = time.perf_counter()
        _place(cam, camera_matrix(frame["cam_to_world"]))
        scene.cycles.seed = int(spec.get("seed", 0)) + k
        scene.render.filepath = os.path.join(out_dir, frame["name"] + ".color" + ext)
        bpy.ops.render.render(write_still=True)
        seconds.append(time.perf_counter() - t0)
        print("SYNTH_RENDER " + json.dumps({"frame": k, "of": len(spec["frames"]),
                                            "seconds": round(seconds[-1], 4)}), flush=True)
    return seconds


def main(argv: list) -> int:
    if len(argv) != 2:
        print("usage: python -m lab.synth.blender_render RENDER_JSON OUT_DIR", file=sys.stderr)
        return 2
    render(argv[0], argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
