"""Photo textures in Blender (real bpy, the installed extension): Import Result with
``texture=True`` on a result the worker textured, UVs that follow the plane's chart through
Simplify Planes, Close Gaps, Refit and Merge, one image resampled for a merged plane, packing,
and a glTF round trip."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

bpy = pytest.importorskip("bpy")

# The painted box room is written by the worker's interpreter: it needs OpenCV, which the bpy 4.2
# environment lacks.
_PAINTED = ("import sys, pathlib; from tests.box_room import write_box_room_capture; "
            "from tests.core.test_texture import repaint; "
            "repaint(write_box_room_capture(pathlib.Path(sys.argv[1]), n_frames=16))")


@pytest.fixture(scope="module")
def textured_result(worker_python, tmp_path_factory):
    root = tmp_path_factory.mktemp("painted") / "capture"
    subprocess.run([worker_python, "-c", _PAINTED, str(root)], cwd=REPO, check=True,
                   capture_output=True)
    out = tmp_path_factory.mktemp("textured") / "result"
    proc = subprocess.run([worker_python, "-m", "core", "reconstruct", str(root), "--out",
                           str(out), "--method", "geometry", "--texture", "--texel", "0.02"],
                          cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _planes():
    return sorted((o for o in bpy.context.scene.objects if "plane_id" in o),
                  key=lambda o: o["plane_id"])


def _uvs(obj) -> np.ndarray:
    layer = obj.data.uv_layers["AirPlanes UV"]
    uv = np.empty(2 * len(layer.data), np.float32)
    layer.data.foreach_get("uv", uv)
    return uv.reshape(-1, 2)


def _expected_uvs(obj, ext) -> np.ndarray:
    """The UVs the object's chart gives its vertices (capture frame), per face corner."""
    plane_objects = ext("airplanes_blender.plane_objects")
    files = ext("core.texture.files")
    chart = obj["airplanes_texture"].to_dict()
    corners = np.empty(len(obj.data.loops), np.int32)
    obj.data.loops.foreach_get("vertex_index", corners)
    return files.plane_uv(chart, plane_objects.capture_vertices(obj)[corners])


def _select(objects) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]


def test_import_gives_every_plane_its_uvs_and_image(textured_result, ext):
    doc = json.loads((textured_result / "textures.json").read_text())
    assert bpy.ops.airplanes.import_result(directory=str(textured_result),
                                           texture=True) == {"FINISHED"}
    planes = _planes()
    assert len(planes) == len(doc["planes"]) >= 6
    for obj in planes:
        uv = _uvs(obj)
        assert uv.min() > 0 and uv.max() < 1
        np.testing.assert_allclose(uv, _expected_uvs(obj, ext), atol=1e-5)
        tree = obj.data.materials[0].node_tree
        node = tree.nodes["AirPlanes Photo Texture"]
        assert node.image is not None and node.image.size[0] == obj["airplanes_texture"][
            "size"][0]
        bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
        assert bsdf.inputs["Base Color"].links[0].from_node == node
        assert obj.color[:3] != (1.0, 1.0, 1.0)  # the flat colour stays for Solid view
        assert tuple(obj.data.materials[0].diffuse_color) == tuple(obj.color)


def test_uvs_follow_simplify_close_gaps_refit_and_merge(textured_result, ext):
    assert bpy.ops.airplanes.import_result(directory=str(textured_result)) == {"FINISHED"}
    planes = _planes()  # textures by default where the folder has them
    _select(planes)
    assert bpy.ops.airplanes.simplify_planes() == {"FINISHED"}
    assert bpy.ops.airplanes.close_gaps() == {"FINISHED"}
    for obj in _planes():
        np.testing.assert_allclose(_uvs(obj), _expected_uvs(obj, ext), atol=1e-5)
    walls = [o for o in _planes() if o["kind"] == "wall"][:2]
    _select(walls[:1])
    assert bpy.ops.airplanes.refit_plane() == {"FINISHED"}
    np.testing.assert_allclose(_uvs(walls[0]), _expected_uvs(walls[0], ext), atol=1e-4)
    floor = next(o for o in _planes() if o["kind"] == "floor")
    wall = walls[0]
    wall_faces = len(wall.data.polygons)
    wall.data.materials[0].node_tree.nodes["AirPlanes Photo Texture"].image = None
    _select([floor, wall])  # a part without its image: each part keeps its own material
    assert bpy.ops.airplanes.merge_planes() == {"FINISHED"}
    merged = next(o for o in _planes() if o.name.startswith("Floor"))
    slots = [m.name for m in merged.data.materials]
    assert len(slots) == 2  # the floor's image and the wall's
    index = np.empty(len(merged.data.polygons), np.int32)
    merged.data.polygons.foreach_get("material_index", index)
    assert (index == 1).sum() == wall_faces


def _pixels(image) -> np.ndarray:
    w, h = image.size
    px = np.empty(w * h * 4, np.float32)
    image.pixels.foreach_get(px)
    return px.reshape(h, w, 4)


def _cut_in_two(obj) -> None:
    """Delete the faces crossing the middle of the plane's longer side, leaving two parts."""
    import bmesh

    bm = bmesh.new()
    bm.from_mesh(obj.data)
    centres = np.array([f.calc_center_median() for f in bm.faces])
    axis = int(np.argmax(np.ptp(centres, axis=0)))
    mid = np.median(centres[:, axis])
    bmesh.ops.delete(bm, geom=[f for f, c in zip(bm.faces, centres)
                               if abs(c[axis] - mid) < 0.15], context="FACES")
    bm.to_mesh(obj.data)
    bm.free()


def test_merge_gives_the_merged_plane_one_image_resampled_from_its_parts(textured_result, ext,
                                                                        tmp_path):
    plane_objects = ext("airplanes_blender.plane_objects")
    files = ext("core.texture.files")
    assert bpy.ops.airplanes.import_result(directory=str(textured_result)) == {"FINISHED"}
    floor = next(o for o in _planes() if o["kind"] == "floor")
    node = "AirPlanes Photo Texture"
    before = _pixels(floor.data.materials[0].node_tree.nodes[node].image)
    chart = floor["airplanes_texture"].to_dict()
    _cut_in_two(floor)
    _select([floor])
    assert bpy.ops.airplanes.split_plane() == {"FINISHED"}
    parts = [o for o in _planes() if o["kind"] == "floor"]
    assert len(parts) == 2
    _select(parts)
    assert bpy.ops.airplanes.merge_planes() == {"FINISHED"}
    (merged,) = [o for o in _planes() if o["kind"] == "floor"]
    assert len(merged.data.materials) == 1
    image = merged.data.materials[0].node_tree.nodes[node].image
    new = merged["airplanes_texture"].to_dict()
    assert list(image.size) == list(new["size"]) and image.packed_file is not None
    np.testing.assert_allclose(_uvs(merged), _expected_uvs(merged, ext), atol=1e-5)
    assert _uvs(merged).min() > 0 and _uvs(merged).max() < 1
    # Each merged texel against the floor's own image at its centre (nearest texel): the same
    # colour wherever the old image saw the floor (bilinear vs nearest on 2 cm texels).
    after = _pixels(image)
    w, h = new["size"]
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    points = (np.asarray(new["origin"]) + ((cols + 0.5) * new["texel"])[..., None]
              * np.asarray(new["u_axis"]) + ((rows + 0.5) * new["texel"])[..., None]
              * np.asarray(new["v_axis"])).reshape(-1, 3)
    uv = files.plane_uv(chart, points)
    ci = np.floor(uv[:, 0] * chart["size"][0]).astype(int)
    ri = np.floor(uv[:, 1] * chart["size"][1]).astype(int)
    ok = (ci >= 1) & (ci < chart["size"][0] - 1) & (ri >= 1) & (ri < chart["size"][1] - 1)
    old = np.zeros((len(points), 4), np.float32)
    old[ok] = before[ri[ok], ci[ok]]
    both = ok & (old[:, 3] > 0.999) & (after.reshape(-1, 4)[:, 3] > 0.999)
    assert both.sum() > 0.5 * (before[..., 3] > 0.999).sum()
    diff = np.abs(after.reshape(-1, 4)[both, :3] - old[both, :3])
    assert np.median(diff) < 0.01 and np.percentile(diff, 95) < 0.06
    blend = tmp_path / "merged.blend"  # the packed image survives saving and loading
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    reloaded = next(o for o in _planes() if o["kind"] == "floor")
    image = reloaded.data.materials[0].node_tree.nodes[node].image
    np.testing.assert_allclose(_pixels(image), after, atol=1 / 255 + 1e-6)
    assert plane_objects.capture_vertices(reloaded).shape[0] > 3


# glTF export and import back, in a child of this interpreter: the glTF add-on crashes the bpy
# 4.2 module at interpreter exit (after the checks have passed), so the child reports its checks
# and leaves with os._exit.
_GLTF_ROUND_TRIP = """
import json, os, sys
import bpy
bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
planes = [o for o in bpy.context.scene.objects if "plane_id" in o]
bpy.ops.object.select_all(action="DESELECT")
for o in planes:
    o.select_set(True)
bpy.context.view_layer.objects.active = planes[0]
ok = bpy.ops.export_scene.gltf(filepath=sys.argv[2], export_format="GLB", use_selection=True)
bpy.ops.wm.read_homefile(use_empty=True)
ok2 = bpy.ops.import_scene.gltf(filepath=sys.argv[2])
rows = []
for obj in (o for o in bpy.context.scene.objects if o.type == "MESH"):
    tree = obj.data.materials[0].node_tree
    bsdf = next(n for n in tree.nodes if n.type == "BSDF_PRINCIPLED")
    links = bsdf.inputs["Base Color"].links
    src = links[0].from_node if links else None
    rows.append({"uv_layers": len(obj.data.uv_layers), "image": src is not None
                 and src.type == "TEX_IMAGE" and src.image is not None
                 and src.image.size[0] > 1})
print("GLTF " + json.dumps({"export": sorted(ok), "import": sorted(ok2), "meshes": rows}))
sys.stdout.flush()
os._exit(0)
"""


def test_pack_images_and_gltf_round_trip(textured_result, tmp_path):
    import sys

    assert bpy.ops.airplanes.import_result(directory=str(textured_result), texture=True,
                                           pack_images=True) == {"FINISHED"}
    planes = _planes()
    images = {o.data.materials[0].node_tree.nodes["AirPlanes Photo Texture"].image
              for o in planes}
    assert images and all(im.packed_file is not None for im in images)
    blend = tmp_path / "room.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
    run = subprocess.run([sys.executable, "-c", _GLTF_ROUND_TRIP, str(blend),
                          str(tmp_path / "room.glb")], capture_output=True, text=True,
                         timeout=300)
    line = next((x for x in run.stdout.splitlines() if x.startswith("GLTF ")), None)
    assert line is not None, run.stdout[-2000:] + run.stderr[-2000:]
    got = json.loads(line[5:])
    assert got["export"] == ["FINISHED"] and got["import"] == ["FINISHED"]
    assert len(got["meshes"]) == len(planes)
    assert all(m["uv_layers"] == 1 and m["image"] for m in got["meshes"])


def test_texture_on_an_untextured_result_is_refused(textured_result, tmp_path):
    import shutil

    plain = tmp_path / "plain"
    shutil.copytree(textured_result, plain)
    (plain / "textures.json").unlink()
    with pytest.raises(RuntimeError, match="textures.json"):
        bpy.ops.airplanes.import_result(directory=str(plain), texture=True)
    assert not _planes() and not bpy.data.images
    assert bpy.ops.airplanes.import_result(directory=str(plain)) == {"FINISHED"}  # untextured
    assert all("AirPlanes UV" not in o.data.uv_layers for o in _planes())


def test_moved_image_is_named_and_nothing_is_imported(textured_result, tmp_path):
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(textured_result, moved)
    (moved / "texture_001.png").unlink()
    with pytest.raises(RuntimeError, match="texture_001.png"):
        bpy.ops.airplanes.import_result(directory=str(moved))
    assert not _planes() and not bpy.data.images
