"""A result whose planes have no vertices is refused, not imported as empty objects (#16)."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

PLANE = {"id": 0, "normal": [0, 0, 1], "offset": 0.0, "area": 0.5, "kind": "floor"}


@pytest.mark.parametrize("vertices, plane_id", [
    (np.zeros((0, 3)), []),  # no vertices at all
    (np.eye(3), [-1, -1, -1]),  # vertices, none of them the listed plane's
])
def test_a_result_with_no_plane_vertices_does_not_import(tmp_path, write_result, counts,
                                                          vertices, plane_id):
    faces = np.array([[0, 1, 2]]) if len(vertices) else np.zeros((0, 3), int)
    folder = write_result(tmp_path / "r", [PLANE], vertices, faces, plane_id)
    before = counts()
    with pytest.raises(RuntimeError, match="no vertices"):
        bpy.ops.airplanes.import_result(directory=str(folder))
    assert counts() == before


def test_a_result_far_from_the_origin_imports_in_its_own_frame(tmp_path, counts):
    """A re-centred result (double x y z, #16) imports with each plane object at its centroid
    in the capture's frame and its vertices around it at full precision."""
    import json

    from core.results.ply import read_ply, write_ply

    shift = np.array([1.0e6, -2.0e6, 1.0e6])
    grid = np.array([[x, y, 0.0] for x in (0.0, 0.37, 1.01) for y in (0.0, 0.53, 1.29)])
    vertices = grid + shift
    faces = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    folder = tmp_path / "far"
    folder.mkdir()
    write_ply(folder / "planar_mesh.ply", vertices, faces,
              {"plane_id": np.zeros(len(vertices), np.int32)}, double=True)
    centroid = vertices.mean(axis=0)
    (folder / "planes.json").write_text(json.dumps({"version": 1, "planes": [{
        **PLANE, "offset": -shift[2], "centroid": centroid.tolist()}]}))
    assert read_ply(folder / "planar_mesh.ply")[0].dtype == np.float64
    before = counts()
    assert bpy.ops.airplanes.import_result(directory=str(folder)) == {"FINISHED"}
    assert counts()["objects"] == before["objects"] + 1
    obj = next(o for o in bpy.data.objects if o.type == "MESH")
    # Blender holds the location in float32: within its rounding (6-12 cm out here).
    assert np.abs(np.asarray(obj.location) - centroid).max() <= 0.13
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    local = np.sort(co.reshape(-1, 3), axis=0)
    assert np.abs(local - np.sort(vertices - centroid, axis=0)).max() < 1e-5  # the shape, exact
