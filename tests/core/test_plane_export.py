"""The planes JSON document (core/polygons/export.py) and the headless ``python -m core polygons``
command on a real worker result folder."""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from core.polygons.export import (
    document_polygons,
    planes_document,
    read_planes_document,
    write_planes_document,
)
from core.polygons.gaps import close_gaps
from tests.core.test_plane_gaps import room_polygons, shared_stretch
from tests.core.test_plane_polygons import box_room_planar


def room_document(closed: bool = True) -> dict:
    polys = room_polygons()
    names = list(polys)
    flat = close_gaps(list(polys.values())) if closed else list(polys.values())
    records = [{"id": k, "name": name.capitalize(), "kind": name.split("_")[0],
                "color": [0.1 * k, 0.5, 1.0]} for k, name in enumerate(names)]
    return planes_document([[p] for p in flat], records, up=[0, 0, 1])


def test_document_fields():
    doc = room_document()
    assert {k: doc[k] for k in ("format", "version", "units", "frame", "up")} == {
        "format": "airplanes-planes", "version": 1, "units": "metres", "frame": "world",
        "up": [0.0, 0.0, 1.0]}
    floor = doc["planes"][0]
    assert floor["name"] == "Floor" and floor["kind"] == "floor" and floor["id"] == 0
    assert set(floor) == {"id", "name", "kind", "color", "normal", "offset", "area", "polygons"}
    planar = box_room_planar()
    np.testing.assert_allclose(floor["normal"], planar.normals[0])
    assert floor["offset"] == pytest.approx(planar.offsets[0])
    assert floor["area"] > planar.areas[0]  # gaps closed: a little larger than the mesh
    assert len(floor["polygons"]) == 1 and len(floor["polygons"][0]["holes"]) == 1


def test_round_trip_keeps_shared_edges(tmp_path):
    doc = room_document()
    path = tmp_path / "planes.json"
    write_planes_document(path, doc)
    back = read_planes_document(path)
    assert back == json.loads(json.dumps(doc))
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    polys = document_polygons(back)
    names = [p["name"] for p in back["planes"]]
    wall, floor = polys[names.index("Wall_x0")][0], polys[0][0]
    s_wall, s_floor = shared_stretch(wall, floor)
    assert len(s_wall) >= 2
    assert s_wall.min() == pytest.approx(s_floor.min(), abs=1e-6)
    assert wall.area() == pytest.approx(back["planes"][names.index("Wall_x0")]["area"])


def test_extra_keys_survive_a_round_trip(tmp_path):
    """Writers may add their own keys (Blender adds the capture-frame plane); readers keep them."""
    doc = room_document(closed=False)
    doc["planes"][0]["capture_offset"] = 1.25
    doc["producer"] = "test"
    write_planes_document(tmp_path / "p.json", doc)
    back = read_planes_document(tmp_path / "p.json")
    assert back["planes"][0]["capture_offset"] == 1.25 and back["producer"] == "test"


def test_a_plane_without_polygons_takes_the_record_plane():
    doc = planes_document([[]], [{"id": 3, "name": "Plane.003", "kind": "other",
                                  "color": [1, 0, 0], "normal": [0, 1, 0], "offset": -2.0}])
    assert doc["planes"][0]["normal"] == [0, 1, 0] and doc["planes"][0]["area"] == 0
    with pytest.raises(ValueError, match="plane record 0 .id 3. has no polygons"):
        planes_document([[]], [{"id": 3, "name": "x", "kind": "other", "color": [1, 0, 0]}])
    with pytest.raises(ValueError, match="lacks name"):
        planes_document([[]], [{"id": 3, "kind": "other", "color": [1, 0, 0]}])


def _broken(doc, change):
    doc = copy.deepcopy(doc)
    change(doc)
    return doc


@pytest.mark.parametrize("change, field", [
    (lambda d: d.update(format="obj"), "format"),
    (lambda d: d.update(version=2), "version"),
    (lambda d: d.update(units="feet"), "units"),
    (lambda d: d.update(up=[0, 1]), "up"),
    (lambda d: d["planes"][1].pop("normal"), r"planes\[1\]\.normal: missing"),
    (lambda d: d["planes"][1].update(normal=[0, 0, 2]), r"planes\[1\]\.normal: expected unit"),
    (lambda d: d["planes"][2].update(color=[0, 0, 3]), r"planes\[2\]\.color"),
    (lambda d: d["planes"][2].update(id="2"), r"planes\[2\]\.id"),
    (lambda d: d["planes"][0]["polygons"][0]["outer"][2].append(1.0),
     r"planes\[0\]\.polygons\[0\]\.outer\[2\]: expected 3 finite numbers"),
    (lambda d: d["planes"][0]["polygons"][0]["holes"][0].__setitem__(1, [0, "x", 0]),
     r"planes\[0\]\.polygons\[0\]\.holes\[0\]\[1\]"),
    (lambda d: d["planes"][0]["polygons"][0].update(outer=[[0, 0, 0], [1, 0, 0]]),
     r"planes\[0\]\.polygons\[0\]\.outer: expected a list of at least 3 points"),
])
def test_reader_names_the_file_and_the_field(tmp_path, change, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_broken(room_document(closed=False), change)))
    with pytest.raises(ValueError, match=rf"bad\.json: {field}"):
        read_planes_document(path)


def test_reader_refuses_non_json_and_missing_files(tmp_path):
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"x\.json: not valid JSON"):
        read_planes_document(tmp_path / "x.json")
    with pytest.raises(ValueError, match=r"nope\.json: no such file"):
        read_planes_document(tmp_path / "nope.json")


def test_writer_refuses_a_bad_document_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "planes.json"
    write_planes_document(path, room_document(closed=False))
    before = path.read_bytes()
    with pytest.raises(ValueError, match="version"):
        write_planes_document(path, _broken(room_document(), lambda d: d.update(version=0)))
    assert path.read_bytes() == before


@pytest.fixture(scope="module")
def result_folder(tmp_path_factory, box_room_capture):
    out = tmp_path_factory.mktemp("result")
    subprocess.run([sys.executable, "-m", "core", "reconstruct", str(box_room_capture),
                    "--out", str(out), "--method", "geometry", "--max-depth", "5"],
                   check=True, capture_output=True, timeout=300)
    return out


def test_polygons_command_on_a_worker_result(result_folder, tmp_path, repo_root):
    out = tmp_path / "planes.json"
    run = subprocess.run([sys.executable, "-m", "core", "polygons", str(result_folder),
                          "--out", str(out), "--close-gaps"],
                         capture_output=True, text=True, timeout=120, cwd=repo_root)
    assert run.returncode == 0, run.stderr
    doc = read_planes_document(out)
    meta = json.loads((result_folder / "planes.json").read_text())
    assert [p["id"] for p in doc["planes"]] == [p["id"] for p in meta["planes"]]
    assert doc["up"] == meta["up"]
    names = [p["name"] for p in doc["planes"]]
    assert "Floor" in names and sum(n.startswith("Wall") for n in names) >= 4
    assert len(set(names)) == len(names)
    assert "planes:" in run.stdout and "polygon vertices" in run.stdout
    floor = doc["planes"][names.index("Floor")]
    polys = document_polygons(doc)
    walls = [polys[k][0] for k, n in enumerate(names) if n.startswith("Wall") and polys[k]]
    shared = [len(shared_stretch(w, polys[names.index("Floor")][0])[0]) >= 2 for w in walls]
    assert sum(shared) >= 4  # the room's walls meet the floor on a shared edge
    assert floor["area"] > 0


def test_polygons_command_names_a_missing_file(tmp_path, repo_root):
    run = subprocess.run([sys.executable, "-m", "core", "polygons", str(tmp_path),
                          "--out", str(tmp_path / "x.json")],
                         capture_output=True, text=True, timeout=60, cwd=repo_root)
    assert run.returncode == 1 and "planes.json: missing" in run.stderr


def test_the_polygon_modules_need_numpy_only(repo_root):
    """They run inside Blender's own Python, which has numpy and nothing else."""
    code = ("import sys, core.polygons.outline, core.polygons.gaps, core.polygons.export, "
            "core.cli.polygons; "
            "print(sorted(m for m in ('torch', 'scipy', 'cv2', 'skimage') if m in sys.modules))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=repo_root, check=True)
    assert run.stdout.strip() == "[]"
