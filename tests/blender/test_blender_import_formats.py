"""Import Posed Capture takes the newer capture formats: a file (``.r3d``, Metashape ``.xml``) or a
folder (TUM RGB-D), each written by the same writers as the reader tests, through the real
operator and the worker's readers."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

pytest.importorskip("cv2")  # the capture writers below make real image files with OpenCV

from tests.core import test_readers_metashape as metashape  # noqa: E402
from tests.core import test_readers_record3d_zip as r3d  # noqa: E402
from tests.core import test_readers_tum as tum  # noqa: E402


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp_path / "cache"))


def _cameras(collection_name: str) -> dict:
    collection = bpy.data.collections[collection_name]
    return {o.name: o for o in collection.objects if o.type == "CAMERA"}, collection


@pytest.mark.parametrize("kind", ["r3d", "metashape", "tum"])
def test_import_posed_capture_takes_the_format(tmp_path, kind):
    if kind == "r3d":
        path = r3d.write_r3d(tmp_path / "Room.r3d")
        result = bpy.ops.airplanes.import_capture(filepath=str(path))
        expected, K, fmt = r3d.N, r3d.K, "record3d"
    elif kind == "metashape":
        path = metashape.write_xml(tmp_path / "photos")
        result = bpy.ops.airplanes.import_capture(filepath=str(path))
        expected, K, fmt = metashape.N, metashape.K, "metashape"
    else:
        path = tum.write_tum(tmp_path / "rgbd_dataset_freiburg3_office")
        result = bpy.ops.airplanes.import_capture(directory=str(path))
        expected, K, fmt = tum.N, tum.FR3_K, "tum"
    assert result == {"FINISHED"}
    name = path.name if kind == "r3d" else path.parent.name if kind == "metashape" else path.name
    cams, collection = _cameras(name)
    assert len(cams) == expected and collection["capture_format"] == fmt
    np.testing.assert_allclose(np.reshape(next(iter(cams.values()))["K"], (3, 3)), K)
