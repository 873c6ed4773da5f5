"""Export: planes as JSON (``airplanes.export_planes``, read back with core.plane_export) and
through Blender's own exporters; the File menu entries."""

from __future__ import annotations

import json

import bpy
import numpy as np

# The result's frame empty: capture -Y up stood Z-up, moved (so world != capture coordinates).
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
