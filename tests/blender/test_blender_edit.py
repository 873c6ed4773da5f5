"""Plane editing through ``bpy.ops.airplanes.*`` on imported result folders: geometry checked in
the capture frame (custom properties) and in world coordinates."""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import bpy
import numpy as np
import pytest

from tests.meshes import grid

REPO = Path(__file__).resolve().parents[2]

# The frame empty of these results: capture +Y stood up as Z (+90 degrees about X), moved.
ALIGN = [[1, 0, 0, 0.5], [0, 0, -1, 0.0], [0, 1, 0, 0.2], [0, 0, 0, 1]]


def _rotation(axis: str, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _result(tmp_path, write_result, parts, name="result"):
    """A result folder from ``parts``: dicts with vertices, faces, normal, offset, kind, area."""
    vertices, faces, plane_id, planes, base = [], [], [], [], 0
    for pid, part in enumerate(parts):
        v, f = np.asarray(part["vertices"], float), np.asarray(part["faces"])
        vertices.append(v)
        faces.append(f + base)
        plane_id += [pid] * len(v)
        base += len(v)
        planes.append({"id": pid, "normal": list(part["normal"]), "offset": part["offset"],
                       "centroid": v.mean(axis=0).tolist(), "area": part.get("area", 1.0),
                       "vertex_count": len(v), "color": [0.5, 0.5, 0.5],
                       "kind": part.get("kind", "wall")})
    folder = write_result(tmp_path / name, planes, np.concatenate(vertices),
                          np.concatenate(faces), plane_id)
    doc = json.loads((folder / "planes.json").read_text())
    doc["z_up_alignment"] = ALIGN
    (folder / "planes.json").write_text(json.dumps(doc))
    return folder


def _wall_half(y0: float, tilt_deg: float, n: int = 6) -> dict:
    """Half of the wall x = 1 (capture frame), y in [y0, y0 + 1], z in [0, 2], turned by
    ``tilt_deg`` about z around its own centre."""
    v, f = grid((1.0, y0, 0.0), (0, 1, 0), (0, 0, 2), n, n)
    centre = np.array([1.0, y0 + 0.5, 1.0])
    r = _rotation("z", tilt_deg)
    v = (v - centre) @ r.T + centre
    normal = r @ np.array([1.0, 0.0, 0.0])
    return {"vertices": v, "faces": f, "normal": normal, "offset": -float(normal @ centre),
            "area": 2.0}


def _import(folder) -> list:
    assert bpy.ops.airplanes.import_result(directory=str(folder)) == {"FINISHED"}
    return sorted((o for o in bpy.context.scene.objects if "plane_id" in o),
                  key=lambda o: o["plane_id"])


def _select(objects, active=None) -> None:
    bpy.ops.object.select_all(action="DESELECT")
    for obj in objects:
        obj.select_set(True)
    bpy.context.view_layer.objects.active = active or objects[0]


def _capture_points(obj) -> np.ndarray:
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    m = np.array(obj.parent.matrix_world.inverted() @ obj.matrix_world)
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(min(1.0, abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b))))


def test_merge_two_tilted_halves_gives_the_true_wall(tmp_path, write_result):
    folder = _result(tmp_path, write_result, [_wall_half(0.0, 3.0), _wall_half(1.0, -3.0)])
    a, b = _import(folder)
    assert _angle_deg(a["normal"], (1, 0, 0)) == pytest.approx(3.0, abs=1e-3)
    _select([a, b], active=a)

    assert bpy.ops.airplanes.merge_planes() == {"FINISHED"}
    planes = [o for o in bpy.context.scene.objects if "plane_id" in o]
    assert len(planes) == 1
    merged = planes[0]
    assert _angle_deg(merged["normal"], (1, 0, 0)) < 1.0
    assert merged["vertex_count"] == 72 and len(merged.data.polygons) == 100
    points = _capture_points(merged)
    np.testing.assert_allclose(points @ np.asarray(merged["normal"]) + merged["offset"], 0,
                               atol=1e-5)
    assert merged["area"] == pytest.approx(4.0, rel=0.01)
    # In the scene the capture's wall x = 1 is the world plane x = 1.5 (the frame's move).
    world = np.array([merged.matrix_world @ v.co for v in merged.data.vertices])
    assert np.abs(world[:, 0] - 1.5).max() < 0.03
    # The canonical form: the object sits at the centroid, the mesh centred on it.
    np.testing.assert_allclose(np.asarray(merged.location), points.mean(axis=0), atol=1e-5)


def test_merge_needs_two_planes_and_says_so(tmp_path, write_result):
    a, _b = _import(_result(tmp_path, write_result, [_wall_half(0.0, 3.0),
                                                      _wall_half(1.0, -3.0)]))
    _select([a])
    assert not bpy.ops.airplanes.merge_planes.poll()
    with pytest.raises(RuntimeError, match="at least two AirPlanes plane"):
        bpy.ops.airplanes.merge_planes()
    bpy.ops.object.select_all(action="DESELECT")
    with pytest.raises(RuntimeError, match="Select one or more AirPlanes plane"):
        bpy.ops.airplanes.refit_plane()
    # Planes of two results (two frames) are not merged: the error says why, nothing changes.
    before = set(bpy.data.objects)
    _import(_result(tmp_path, write_result, [_wall_half(0.0, 3.0)], name="other"))
    (other,) = [o for o in set(bpy.data.objects) - before if "plane_id" in o]
    _select([a, other])
    with pytest.raises(RuntimeError, match="different frames"):
        bpy.ops.airplanes.merge_planes()
    assert len([o for o in bpy.data.objects if "plane_id" in o]) == 3


def test_every_edit_is_undoable_and_merge_is_undone(ext, tmp_path, write_result):
    for cls in ext("operators.edit_planes").CLASSES:
        assert "UNDO" in cls.bl_options, cls.bl_idname
    a, b = _import(_result(tmp_path, write_result, [_wall_half(0.0, 3.0),
                                                     _wall_half(1.0, -3.0)]))
    names, normal = sorted([a.name, b.name]), list(a["normal"])
    _select([a, b], active=a)
    bpy.ops.ed.undo_push(message="before merge")
    bpy.ops.airplanes.merge_planes()
    # Background Blender skips the undo push an UNDO operator gets in the UI: do it here.
    bpy.ops.ed.undo_push(message="Merge Planes")
    assert len([o for o in bpy.data.objects if "plane_id" in o]) == 1
    bpy.ops.ed.undo()
    planes = sorted((o for o in bpy.data.objects if "plane_id" in o), key=lambda o: o.name)
    assert [o.name for o in planes] == names
    assert list(bpy.data.objects[names[0]]["normal"]) == pytest.approx(normal)


def _patches(count: int, densest: int = 3) -> dict:
    """``count`` separate 1 x 1 m patches of the floor z = 0, 2 m apart, of 3x3 vertices, the
    last of ``densest`` x ``densest``."""
    grids = [grid((2.0 * k, 0, 0), (1, 0, 0), (0, 1, 0), densest if k == count - 1 else 3,
                  densest if k == count - 1 else 3) for k in range(count)]
    base = np.cumsum([0] + [len(g[0]) for g in grids])
    v = np.concatenate([g[0] for g in grids])
    f = np.concatenate([g[1] + b for g, b in zip(grids, base)])
    return {"vertices": v, "faces": f, "normal": (0, 0, 1), "offset": 0.0, "kind": "floor",
            "area": float(count)}


def test_split_gives_one_plane_per_connected_part(tmp_path, write_result):
    (floor,) = _import(_result(tmp_path, write_result, [_patches(3, densest=5)]))
    _select([floor])
    assert bpy.ops.airplanes.split_plane() == {"FINISHED"}
    assert floor.name == "Floor" and floor["vertex_count"] == 25  # the largest part stays
    parts = sorted((o for o in bpy.context.scene.objects if "plane_id" in o),
                   key=lambda o: o.location.x)
    assert len(parts) == 3
    assert sorted(o["plane_id"] for o in parts) == [0, 1, 2]
    assert len({o.active_material.name for o in parts}) == 3
    assert len({tuple(o.color) for o in parts}) == 3
    for k, part in enumerate(parts):
        assert len(part.data.vertices) == part["vertex_count"] == (25 if k == 2 else 9)
        assert part["area"] == pytest.approx(1.0)
        assert part["kind"] == "floor" and list(part["normal"]) == [0.0, 0.0, 1.0]
        assert _capture_points(part)[:, 0].min() == pytest.approx(2.0 * k, abs=1e-5)
        assert part.parent is not None and part.users_collection == floor.users_collection


def test_refit_after_moving_vertices(tmp_path, write_result):
    (wall,) = _import(_result(tmp_path, write_result, [_wall_half(0.0, 0.0)]))
    # Turn the wall's vertices by 20 degrees about z by hand, as an artist would in Edit Mode.
    co = np.empty(3 * len(wall.data.vertices), np.float32)
    wall.data.vertices.foreach_get("co", co)
    turned = co.reshape(-1, 3) @ _rotation("z", 20.0).T.astype(np.float32)
    wall.data.vertices.foreach_set("co", turned.ravel())
    wall.data.update()
    _select([wall])
    assert bpy.ops.airplanes.refit_plane() == {"FINISHED"}
    truth = _rotation("z", 20.0) @ np.array([1.0, 0, 0])
    assert _angle_deg(wall["normal"], truth) < 1e-3
    assert float(np.asarray(wall["normal"]) @ truth) > 0  # still facing the same side
    points = _capture_points(wall)
    np.testing.assert_allclose(points @ np.asarray(wall["normal"]) + wall["offset"], 0,
                               atol=1e-5)
    assert wall["area"] == pytest.approx(2.0, rel=1e-4)


def test_snap_moves_only_the_selected_vertices_onto_the_plane(tmp_path, write_result):
    (wall,) = _import(_result(tmp_path, write_result, [_wall_half(0.0, 0.0)]))
    co = np.empty(3 * len(wall.data.vertices), np.float32)
    wall.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[:, 0] += np.linspace(-0.1, 0.1, len(co), dtype=np.float32)  # off the plane x = 1
    wall.data.vertices.foreach_set("co", co.ravel())
    _select([wall])
    assert not bpy.ops.airplanes.snap_to_plane.poll()  # Object Mode: nothing to snap
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="DESELECT")  # else edges and faces select all vertices
    bpy.ops.object.mode_set(mode="OBJECT")
    selected = np.arange(len(co)) % 2 == 0
    wall.data.vertices.foreach_set("select", selected)
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.airplanes.snap_to_plane() == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    distance = _capture_points(wall) @ np.asarray(wall["normal"]) + wall["offset"]
    assert np.abs(distance[selected]).max() < 1e-5
    np.testing.assert_allclose(distance[~selected], co[~selected, 0], atol=1e-5)


def _floor_piece(x0: float, z: float = 0.0, size: float = 1.0, kind: str = "floor") -> dict:
    v, f = grid((x0, 0, z), (size, 0, 0), (0, size, 0), 2, 2)
    return {"vertices": v, "faces": f, "normal": (0, 0, 1), "offset": -z, "kind": kind,
            "area": size * size}


def test_select_coplanar_and_similar(tmp_path, write_result):
    parts = [_floor_piece(0.0), _floor_piece(2.0, z=0.01),
             _floor_piece(4.0, z=0.7, kind="horizontal"), _floor_piece(6.0, size=0.3),
             _wall_half(0.0, 0.0)]
    a, b, table, small, wall = _import(_result(tmp_path, write_result, parts))
    _select([a])
    assert bpy.ops.airplanes.select_coplanar(max_angle=5, max_distance=0.05) == {"FINISHED"}
    assert {o.name for o in bpy.context.selected_objects} == {a.name, b.name, small.name}
    _select([a])
    assert bpy.ops.airplanes.select_similar(area_tolerance=0.25) == {"FINISHED"}
    assert {o.name for o in bpy.context.selected_objects} == {a.name, b.name}


def test_delete_small_and_recolour(tmp_path, write_result):
    parts = [_floor_piece(0.0), _floor_piece(2.0, size=0.3), _floor_piece(4.0, size=0.2)]
    big, small, tiny = _import(_result(tmp_path, write_result, parts))
    _select([big, small, tiny])
    assert bpy.ops.airplanes.recolor_planes(mode="DISTINCT", shift=3) == {"FINISHED"}
    colors = {tuple(round(c, 4) for c in o.active_material.diffuse_color) for o in
              (big, small, tiny)}
    assert len(colors) == 3
    assert bpy.ops.airplanes.recolor_planes(mode="SINGLE", color=(1, 0, 0)) == {"FINISHED"}
    for obj in (big, small, tiny):
        assert tuple(obj.active_material.diffuse_color) == pytest.approx((1, 0, 0, 1))
        assert tuple(obj.color) == pytest.approx((1, 0, 0, 1))
    names = big.name
    assert bpy.ops.airplanes.delete_small_planes(min_area=0.5) == {"FINISHED"}
    assert [o.name for o in bpy.context.scene.objects if "plane_id" in o] == [names]


@pytest.fixture(scope="module")
def sample_result(worker_python, tmp_path_factory):
    """A real worker result: the shipped sample room, geometry-only (a few seconds), or the
    result folder $AIRPLANES_TEST_RESULT."""
    if os.environ.get("AIRPLANES_TEST_RESULT"):
        return Path(os.environ["AIRPLANES_TEST_RESULT"])
    out = tmp_path_factory.mktemp("sample") / "result"
    subprocess.run([worker_python, "-m", "core", "reconstruct", str(REPO / "samples" /
                    "simple-room"), "--out", str(out), "--method", "geometry"],
                   cwd=REPO, check=True, capture_output=True)
    return out


def _mesh_area(obj) -> float:
    obj.data.calc_loop_triangles()
    return sum(t.area for t in obj.data.loop_triangles)


def test_simplify_replaces_the_jagged_floor_by_a_clean_polygon(ext, sample_result):
    planes = _import(sample_result)
    floor = max(planes, key=lambda o: o["area"])
    assert floor["kind"] == "floor"
    area, count = _mesh_area(floor), len(floor.data.vertices)
    _select([floor])
    assert bpy.ops.airplanes.simplify_planes(tolerance=0.02) == {"FINISHED"}
    assert _mesh_area(floor) == pytest.approx(area, rel=0.01)
    assert floor["area"] == pytest.approx(area, rel=0.01)
    assert len(floor.data.vertices) < count / 20
    assert max(len(p.vertices) for p in floor.data.polygons) > 3  # n-gons, not triangles
    distance = _capture_points(floor) @ np.asarray(floor["normal"]) + floor["offset"]
    assert np.abs(distance).max() < 1e-5
    # The clean faces give back their outline exactly (what export and gap closing read).
    cleanup = ext("airplanes_blender.plane_cleanup")
    (outline,) = cleanup.plane_polygons(floor, _capture_points(floor), np.asarray(floor["normal"]),
                                        floor["offset"], 0.02)
    assert outline.area() == pytest.approx(floor["area"], rel=1e-6)
    assert outline.vertex_count == len(floor.data.vertices)


def test_one_mesh_import_has_a_material_slot_per_plane(room_result):
    bpy.context.scene.airplanes.one_mesh = True
    assert bpy.ops.airplanes.import_result(directory=str(room_result)) == {"FINISHED"}
    (obj,) = [o for o in bpy.data.collections["test-room"].objects if o.type == "MESH"]
    mesh = obj.data
    assert obj["airplanes_planes"] == 3 and len(mesh.materials) == 3
    assert [m["kind"] for m in mesh.materials] == ["floor", "wall", ""]
    assert [m.name for m in mesh.materials] == ["Floor", "Wall", "Plane.002"]
    assert len({tuple(m.diffuse_color) for m in mesh.materials}) == 3
    slot = np.empty(len(mesh.polygons), np.int32)
    mesh.polygons.foreach_get("material_index", slot)
    ids = np.empty(len(mesh.polygons), np.int32)
    mesh.attributes["plane_id"].data.foreach_get("value", ids)
    np.testing.assert_array_equal(np.bincount(slot), [8, 4, 2])  # the faces of each plane
    np.testing.assert_array_equal(ids, slot)
    # Every face's vertices lie on the plane its material records (capture frame, no frame here).
    co = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", co)
    corners = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    normals = np.array([m["normal"] for m in mesh.materials])[np.repeat(slot, 3)]
    offsets = np.array([m["offset"] for m in mesh.materials])[np.repeat(slot, 3)]
    distance = np.sum(co.reshape(-1, 3)[corners] * normals, axis=1) + offsets
    np.testing.assert_allclose(distance, 0, atol=1e-5)
    # The plane tools need one object per plane: they say so.
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    with pytest.raises(RuntimeError, match="one object per plane"):
        bpy.ops.airplanes.split_plane()


def test_close_gaps_makes_wall_and_floor_share_an_edge(tmp_path, write_result):
    fv, ff = grid((0.1, 0, 0), (1.9, 0, 0), (0, 2, 0), 8, 8)  # 10 cm short of the wall
    wv, wf = grid((0, 0, 0.08), (0, 2, 0), (0, 0, 1.92), 8, 8)  # 8 cm above the floor
    parts = [{"vertices": fv, "faces": ff, "normal": (0, 0, 1), "offset": 0.0, "kind": "floor"},
             {"vertices": wv, "faces": wf, "normal": (1, 0, 0), "offset": 0.0, "kind": "wall"}]
    floor, wall = _import(_result(tmp_path, write_result, parts))
    bpy.ops.object.select_all(action="DESELECT")  # none selected: all planes
    assert bpy.ops.airplanes.close_gaps(max_gap=0.15, min_angle=30) == {"FINISHED"}
    # Both now have an edge on the corner line x = 0, z = 0, over the same stretch of it.
    stretches = []
    for obj in (floor, wall):
        points = _capture_points(obj)
        on_line = points[(np.abs(points[:, 0]) < 1e-5) & (np.abs(points[:, 2]) < 1e-5)]
        assert len(on_line) >= 2, obj.name
        stretches.append((on_line[:, 1].min(), on_line[:, 1].max()))
    np.testing.assert_allclose(stretches[0], stretches[1], atol=2e-3)
    assert stretches[0] == pytest.approx((0.0, 2.0), abs=5e-3)
    for obj in (floor, wall):  # still exactly on their planes
        distance = _capture_points(obj) @ np.asarray(obj["normal"]) + obj["offset"]
        assert np.abs(distance).max() < 1e-5
    assert floor["area"] == pytest.approx(4.0, rel=0.02)
    assert wall["area"] == pytest.approx(4.0, rel=0.02)


def _on_line(points: np.ndarray, a, b) -> np.ndarray:
    """The points that lie on both planes ``a`` and ``b`` (objects' stored planes)."""
    near = [np.abs(points @ np.asarray(o["normal"]) + o["offset"]) < 1e-5 for o in (a, b)]
    return points[near[0] & near[1]]


def test_real_room_walls_meet_the_floor_after_cleanup(sample_result):
    planes = _import(sample_result)
    _select(planes)
    assert bpy.ops.airplanes.simplify_planes() == {"FINISHED"}
    assert bpy.ops.airplanes.close_gaps() == {"FINISHED"}
    floor = max(planes, key=lambda o: o["area"])
    walls = sorted((o for o in planes if o["kind"] == "wall"), key=lambda o: -o["area"])[:2]
    for wall in walls:  # the two largest walls now stand on the floor along a shared edge
        along = np.cross(floor["normal"], wall["normal"])
        spans = []
        for obj in (floor, wall):
            s = _on_line(_capture_points(obj), floor, wall) @ along
            assert len(s) >= 2, (wall.name, obj.name)
            spans.append((s.min(), s.max()))
        (lo_f, hi_f), (lo_w, hi_w) = spans
        assert min(hi_f, hi_w) - max(lo_f, lo_w) > 0.9 * min(hi_f - lo_f, hi_w - lo_w) > 1.0


def test_a_plane_too_small_to_simplify_leaves_all_unchanged(tmp_path, write_result):
    parts = [_patches(1), _floor_piece(3.0, size=0.03)]
    big, tiny = _import(_result(tmp_path, write_result, parts))
    _select([big, tiny])
    with pytest.raises(RuntimeError, match="no polygon left at a tolerance of 0.02 m"):
        bpy.ops.airplanes.simplify_planes(tolerance=0.02)
    assert len(big.data.vertices) == 9 and not big.get("clean_outline")


def _wall_with_window() -> dict:
    """The wall x = 0, 3 m wide and 2 m high on a 5 cm grid, with a 1 x 1 m window cut out."""
    v, f = grid((0, 0, 0), (0, 3, 0), (0, 0, 2), 61, 41)
    centre = v[f].mean(axis=1)
    window = (np.abs(centre[:, 1] - 1.5) < 0.5) & (np.abs(centre[:, 2] - 1.0) < 0.5)
    return {"vertices": v, "faces": f[~window], "normal": (1, 0, 0), "offset": 0.0,
            "area": 5.0}


def test_simplify_keeps_a_window_as_a_hole(ext, tmp_path, write_result):
    (wall,) = _import(_result(tmp_path, write_result, [_wall_with_window()]))
    _select([wall])
    assert bpy.ops.airplanes.simplify_planes(tolerance=0.02) == {"FINISHED"}
    assert _mesh_area(wall) == pytest.approx(5.0, rel=0.01)
    assert len(wall.data.vertices) == 8  # the outline's 4 corners and the window's 4
    (outline,) = ext("airplanes_blender.plane_cleanup").plane_polygons(
        wall, _capture_points(wall), np.asarray(wall["normal"]), wall["offset"], 0.02)
    assert len(outline.outer) == 4 and [len(h) for h in outline.holes] == [4]
    assert outline.area() == pytest.approx(5.0, rel=0.01)
