"""``airplanes.import_result`` on result folders written as the worker writes them."""

from __future__ import annotations

import json

import bpy
import numpy as np
import pytest


def _principled_color(material):
    bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    return tuple(bsdf.inputs["Base Color"].default_value)


def test_import_builds_one_object_per_plane(room_result, counts):
    before = counts()
    assert bpy.ops.airplanes.import_result(directory=str(room_result)) == {"FINISHED"}

    collection = bpy.data.collections["test-room"]  # named after the capture
    assert collection.name in bpy.context.scene.collection.children
    objects = {o.name: o for o in collection.objects}
    assert sorted(objects) == ["Floor", "Plane.002", "Wall"]
    after = counts()
    assert after["objects"] - before["objects"] == 3
    assert after["materials"] - before["materials"] == 3
    assert after["collections"] - before["collections"] == 1

    expect = {"Floor": (0, 9, 8), "Wall": (1, 6, 4), "Plane.002": (2, 4, 2)}
    for name, (pid, n_verts, n_faces) in expect.items():
        obj = objects[name]
        assert obj.type == "MESH"
        assert obj["plane_id"] == pid and obj["vertex_count"] == n_verts
        assert len(obj.data.vertices) == n_verts and len(obj.data.polygons) == n_faces
        assert obj["kind"] == ("" if pid == 2 else name.lower())
        # Every vertex, in world coordinates, lies on the plane n . x + offset = 0.
        co = np.empty(3 * n_verts, np.float32)
        obj.data.vertices.foreach_get("co", co)
        world = co.reshape(-1, 3) + np.asarray(obj.location)
        np.testing.assert_allclose(world @ np.asarray(obj["normal"]) + obj["offset"], 0,
                                   atol=1e-5)

    wall = objects["Wall"]
    assert list(wall["normal"]) == [1.0, 0.0, 0.0] and wall["area"] == 2.0
    assert tuple(wall.location) == pytest.approx((0, 1, 1))


def test_each_plane_has_its_own_visible_colour(room_result):
    colors = [p["color"] for p in json.loads((room_result / "planes.json").read_text())["planes"]]
    bpy.ops.airplanes.import_result(directory=str(room_result))
    objects = sorted(bpy.data.collections["test-room"].objects, key=lambda o: o["plane_id"])
    materials = [o.active_material for o in objects]
    assert len({m.name for m in materials}) == 3
    for obj, material, rgb in zip(objects, materials, colors):
        assert tuple(material.diffuse_color) == pytest.approx((*rgb, 1.0))  # Solid view
        assert _principled_color(material) == pytest.approx((*rgb, 1.0))  # renders
        assert tuple(obj.color) == pytest.approx((*rgb, 1.0))


def test_import_again_makes_a_second_collection(room_result):
    bpy.ops.airplanes.import_result(directory=str(room_result))
    bpy.ops.airplanes.import_result(directory=str(room_result))
    assert {"test-room", "test-room.001"} <= set(bpy.data.collections.keys())
    assert len(bpy.data.collections["test-room.001"].objects) == 3


def _populated_scene():
    """A scene with something in it, so that "unchanged" is not trivially true."""
    mesh = bpy.data.meshes.new("Existing")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    obj = bpy.data.objects.new("Existing", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.active_material = bpy.data.materials.new("Existing")


def test_corrupt_ply_leaves_the_scene_unchanged(room_result, counts):
    _populated_scene()
    ply = room_result / "planar_mesh.ply"
    ply.write_bytes(ply.read_bytes()[:-40])  # truncated: the faces run past the end
    before = counts()
    with pytest.raises(RuntimeError, match="planar_mesh.ply"):
        bpy.ops.airplanes.import_result(directory=str(room_result))
    assert counts() == before
    assert "test-room" not in bpy.data.collections


@pytest.mark.parametrize("damage", ["no_planes_json", "bad_normal", "not_json", "no_plane_id"])
def test_malformed_result_leaves_the_scene_unchanged(room_result, counts, damage):
    _populated_scene()
    planes_json = room_result / "planes.json"
    if damage == "no_planes_json":
        planes_json.unlink()
    elif damage == "bad_normal":
        doc = json.loads(planes_json.read_text())
        doc["planes"][2]["normal"] = [0, 1]
        planes_json.write_text(json.dumps(doc))
    elif damage == "not_json":
        planes_json.write_text("{\"planes\": [")
    else:
        from core.results.ply import write_ply

        write_ply(room_result / "planar_mesh.ply", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    before = counts()
    with pytest.raises(RuntimeError):
        bpy.ops.airplanes.import_result(directory=str(room_result))
    assert counts() == before


def test_failure_while_building_removes_what_was_built(ext, room_result, counts):
    """All or nothing inside Blender too: the third plane's geometry cannot be set (its vertex
    array has the wrong shape), after two planes were already built."""
    from dataclasses import replace

    data_mod = ext("airplanes_blender.result_data")
    import_mod = ext("airplanes_blender.result_import")
    data = data_mod.read_result(room_result)
    broken = replace(data.planes[2], vertices=np.zeros((4, 2), np.float32))
    data = replace(data, planes=[*data.planes[:2], broken])
    _populated_scene()
    before = counts()
    with pytest.raises(RuntimeError, match="array"):  # foreach_set: length mismatch
        import_mod.build_planes(data, bpy.context.scene)
    assert counts() == before
    assert not [m for m in bpy.data.materials if m.name in ("Floor", "Wall")]


def test_result_without_planes_is_refused(tmp_path, write_result, counts):
    folder = write_result(tmp_path / "empty", [], np.zeros((3, 3)), np.array([[0, 1, 2]]),
                          [-1, -1, -1])
    before = counts()
    with pytest.raises(RuntimeError, match="no planes"):
        bpy.ops.airplanes.import_result(directory=str(folder))
    assert counts() == before


def test_plane_names_come_from_kinds(ext):
    data_mod = ext("airplanes_blender.result_data")
    import_mod = ext("airplanes_blender.result_import")
    empty = np.zeros((0, 3), np.float32)

    def name(kind: str, pid: int = 7) -> str:
        plane = data_mod.PlaneRecord(pid, (0, 0, 1), 0.0, (0, 0, 0), 0.0, None, kind, empty,
                                     np.zeros((0, 3), np.int32))
        return import_mod.plane_name(plane)

    assert [name("floor"), name("wall"), name("table_top"), name("ceiling")] == [
        "Floor", "Wall", "Table top", "Ceiling"]
    assert name("") == name("other") == "Plane.007"


def test_z_up_alignment_stands_the_room_upright(room_result, counts):
    # A capture whose up axis is -y (as many phone and OpenCV-frame captures are).
    doc = json.loads((room_result / "planes.json").read_text())
    align = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1.0]])
    doc["up"], doc["z_up_alignment"] = [0, -1, 0], align.tolist()
    (room_result / "planes.json").write_text(json.dumps(doc))
    before = counts()
    assert bpy.ops.airplanes.import_result(directory=str(room_result)) == {"FINISHED"}
    assert counts()["objects"] - before["objects"] == 4  # three planes and their frame
    frame = bpy.data.objects["test-room frame"]
    bpy.context.view_layer.update()
    for obj in frame.children:
        co = np.empty(3 * len(obj.data.vertices), np.float32)
        obj.data.vertices.foreach_get("co", co)
        local = co.reshape(-1, 3) + np.asarray(obj.location)  # capture coordinates
        world = np.array([list(obj.matrix_world @ v.co) for v in obj.data.vertices[:3]])
        np.testing.assert_allclose(world, local[:3] @ align[:3, :3].T, atol=1e-5)


def test_embeddings_arrive_as_a_colour_attribute(room_result):
    from core.results.ply import read_ply, write_ply

    v, f, attrs = read_ply(room_result / "planar_mesh.ply")
    emb = np.stack([np.linspace(-1, 1, len(v)), np.zeros(len(v)), np.ones(len(v))], 1)
    write_ply(room_result / "planar_mesh.ply", v, f,
              {**attrs, **{f"emb_{k}": emb[:, k].astype(np.float32) for k in range(3)}})
    assert bpy.ops.airplanes.import_result(directory=str(room_result)) == {"FINISHED"}
    floor = bpy.data.collections["test-room"].objects["Floor"]
    attr = floor.data.color_attributes["AirPlanes embedding"]
    rgba = np.empty(4 * len(floor.data.vertices), np.float32)
    attr.data.foreach_get("color", rgba)
    rgba = rgba.reshape(-1, 4)
    pid = attrs["plane_id"]
    expect = (emb[pid == floor["plane_id"], 0] + 1) / 2  # scaled over the whole result
    np.testing.assert_allclose(rgba[:, 0], expect, atol=1e-5)
    assert np.all(rgba[:, 3] == 1.0)
