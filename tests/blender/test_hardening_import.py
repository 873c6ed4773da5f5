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
