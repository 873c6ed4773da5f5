"""Export: planes as JSON (``airplanes.export_planes``, read back with core.polygons.export) and
through Blender's own exporters; the File menu entries."""

from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

# The result's frame empty: capture +Y stood up as Z, moved (so world != capture coordinates).
ALIGN = [[1, 0, 0, 0.5], [0, 0, -1, 0.0], [0, 1, 0, 0.2], [0, 0, 0, 1]]


def _import_room(room_result) -> dict:
    """The conftest room, under a frame empty; its plane objects by name."""
    doc = json.loads((room_result / "planes.json").read_text())
    doc["z_up_alignment"] = ALIGN
    (room_result / "planes.json").write_text(json.dumps(doc))
    assert bpy.ops.airplanes.import_result(directory=str(room_result)) == {"FINISHED"}
    return {o.name: o for o in bpy.context.scene.objects if "plane_id" in o}


def _world(obj) -> np.ndarray:
    return np.array([obj.matrix_world @ v.co for v in obj.data.vertices])


def _select(objects) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = objects[0]


def test_blender_obj_exporter_takes_the_selected_planes(room_result, tmp_path):
    planes = _import_room(room_result)
    floor, wall = planes["Floor"], planes["Wall"]
    _select([floor, wall])
    path = tmp_path / "planes.obj"
    assert bpy.ops.wm.obj_export(filepath=str(path), export_selected_objects=True,
                                 forward_axis="Y", up_axis="Z", export_materials=True) == \
        {"FINISHED"}
    lines = path.read_text().splitlines()
    objects = [line.split(maxsplit=1)[1] for line in lines if line.startswith("o ")]
    assert sorted(objects) == ["Floor", "Wall"]  # the unselected plane stays out
    v = np.array([[float(x) for x in line.split()[1:4]] for line in lines
                  if line.startswith("v ")])
    expected = np.concatenate([_world(floor), _world(wall)])
    assert len(v) == len(expected)
    np.testing.assert_allclose(np.sort(v, axis=0), np.sort(expected, axis=0), atol=1e-5)
    assert (tmp_path / "planes.mtl").read_text().count("newmtl") == 2


def test_file_menus_hold_the_import_and_export_entries(ext):
    export_entries = bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    import_entries = bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    assert ext("operators.export_planes").menu_func_export in export_entries
    assert ext("operators.import_result").menu_func_import in import_entries
    assert bpy.types.VIEW3D_PT_airplanes_edit.bl_parent_id == "VIEW3D_PT_airplanes"


def test_json_export_reads_back_in_world_coordinates(room_result, tmp_path):
    from core.polygons.export import read_planes_document

    planes = _import_room(room_result)
    floor, wall = planes["Floor"], planes["Wall"]
    _select([floor, wall])
    path = tmp_path / "planes.json"
    assert bpy.ops.airplanes.export_planes(filepath=str(path)) == {"FINISHED"}
    doc = read_planes_document(path)
    assert doc["frame"] == "world" and doc["up"] == [0.0, 0.0, 1.0]
    by_name = {p["name"]: p for p in doc["planes"]}
    assert sorted(by_name) == ["Floor", "Wall"]  # only the selected ones
    for obj in (floor, wall):
        plane = by_name[obj.name]
        assert plane["kind"] == obj["kind"] and plane["id"] == obj["plane_id"]
        assert plane["color"] == pytest.approx(list(obj.active_material.diffuse_color[:3]))
        assert plane["area"] == pytest.approx(obj["area"], rel=0.02)
        assert plane["capture_normal"] == pytest.approx(list(obj["normal"]))
        (polygon,) = plane["polygons"]
        outer = np.asarray(polygon["outer"])
        # On the plane in world coordinates, and spanning the object's world vertices.
        np.testing.assert_allclose(outer @ np.asarray(plane["normal"]) + plane["offset"], 0,
                                   atol=1e-6)
        world = _world(obj)
        np.testing.assert_allclose(outer.min(axis=0), world.min(axis=0), atol=0.03)
        np.testing.assert_allclose(outer.max(axis=0), world.max(axis=0), atol=0.03)
    # The capture's floor z = 0 is the world plane y = 0 under this frame (capture z -> world y).
    assert np.abs(np.asarray(by_name["Floor"]["normal"]) @ [0, 1, 0]) == pytest.approx(1.0)


def test_export_needs_planes_in_the_scene(tmp_path):
    assert not bpy.ops.airplanes.export_planes.poll()
    with pytest.raises(RuntimeError, match="No AirPlanes planes in the scene"):
        bpy.ops.airplanes.export_planes(filepath=str(tmp_path / "x.json"))


def test_one_mesh_import_exports_a_plane_per_material_slot(room_result, tmp_path):
    from core.polygons.export import read_planes_document

    _import_room(room_result)
    bpy.ops.airplanes.export_planes(filepath=str(tmp_path / "objects.json"))
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.airplanes.one_mesh = True
    bpy.ops.airplanes.import_result(directory=str(room_result))
    bpy.ops.object.select_all(action="DESELECT")  # none selected: everything
    assert bpy.ops.airplanes.export_planes(filepath=str(tmp_path / "mesh.json")) == {"FINISHED"}
    objects, mesh = (read_planes_document(tmp_path / f"{n}.json")["planes"]
                     for n in ("objects", "mesh"))
    assert [p["name"] for p in mesh] == ["Floor", "Wall", "Plane.002"]
    by_id = {p["id"]: p for p in objects}
    for plane in mesh:  # the same planes, in the same world coordinates, either way
        other = by_id[plane["id"]]
        assert plane["kind"] == other["kind"] and plane["color"] == other["color"]
        assert plane["normal"] == pytest.approx(other["normal"], abs=1e-6)
        assert plane["offset"] == pytest.approx(other["offset"], abs=1e-5)
        assert plane["area"] == pytest.approx(other["area"], rel=1e-4)
