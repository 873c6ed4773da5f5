"""The evaluation metrics on tiny hand-made cases whose values are worked out by hand."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from core.results.ply import write_ply
from lab.evaluate.geometry import geometry_metrics, nearest_distances
from lab.evaluate.kinds import format_kind_table, kind_group, kind_scores, per_plane_scores
from lab.evaluate.planar import planar_metrics
from lab.evaluate.sampling import face_plane_ids, sample_mesh, triangle_areas
from lab.evaluate.segmentation import (
    rand_index,
    segmentation_covering,
    segmentation_metrics,
    transfer_labels,
    variation_of_information,
)
from lab.evaluate.visibility import visible_in_frames
from tests.meshes import grid as vertex_grid


def grid(origin, e1, e2, n1: int, n2: int):
    """A rectangle origin + [0,1] e1 + [0,1] e2 as an (n1+1) x (n2+1) vertex triangle grid."""
    return vertex_grid(origin, e1, e2, n1 + 1, n2 + 1)


def merge(*parts):
    """Concatenate (vertices, faces, plane_id) meshes."""
    vs, fs, ids, n = [], [], [], 0
    for v, f, pid in parts:
        vs.append(v)
        fs.append(f + n)
        ids.append(np.full(len(v), pid, np.int32))
        n += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ids)


def sample(v, f, ids, n=50_000, seed=0):
    return sample_mesh(v, f, n, np.random.default_rng(seed), face_ids=face_plane_ids(f, ids))


# --- segmentation -------------------------------------------------------------------------------

def test_identical_segmentations_are_perfect_whatever_the_label_values():
    gt = np.array([0, 0, 1, 1, 1, 2, 2, 5, 5, 5])
    pred = np.array([7, 7, -1, -1, -1, 3, 3, 0, 0, 0])  # same partition, other names
    m = segmentation_metrics(gt, pred)
    assert m["voi"] == pytest.approx(0.0, abs=1e-12)
    assert m["ri"] == pytest.approx(1.0, abs=1e-12)
    assert m["sc"] == pytest.approx(1.0, abs=1e-12)


def test_plane_split_in_two_equal_halves():
    gt = np.zeros(8, int)
    pred = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    # H(P|G) = ln 2, H(G|P) = 0.
    assert abs(variation_of_information(gt, pred) - math.log(2)) < 1e-9
    assert abs(variation_of_information(pred, gt) - math.log(2)) < 1e-9
    # Pairs: C(8,2) = 28; agreeing ones are those within a half: 2 * C(4,2) = 12.
    assert rand_index(gt, pred) == pytest.approx(12 / 28, abs=1e-12)
    # Every best IoU is 4/8, both ways.
    assert segmentation_covering(gt, pred) == pytest.approx(0.5, abs=1e-12)


def test_rand_index_of_a_small_case():
    # Items a..e. G = {ab}{cde}, P = {abc}{de}. Of the 10 pairs, ab, de agree on "same" and
    # ad, ae, bd, be on "different": 6 / 10.
    assert rand_index([0, 0, 1, 1, 1], [0, 0, 0, 1, 1]) == pytest.approx(0.6, abs=1e-12)


def test_segmentation_covering_of_a_small_case():
    # G = {abc}{def}, P = {a}{bcdef}. IoUs: G0-P0 1/3, G0-P1 2/6, G1-P1 3/5.
    # G covered by P: (3 * 1/3 + 3 * 3/5) / 6 = 7/15; P covered by G: (1 * 1/3 + 5 * 3/5) / 6 = 5/9.
    gt, pred = [0, 0, 0, 1, 1, 1], [0, 1, 1, 1, 1, 1]
    assert segmentation_covering(gt, pred) == pytest.approx((7 / 15 + 5 / 9) / 2, abs=1e-12)
    # VOI by hand: H(G,P) over cells 1,2,3 of 6; H(G) = ln 2; H(P) over 1,5 of 6.
    def h(*c):
        return -sum(x / 6 * math.log(x / 6) for x in c)

    assert variation_of_information(gt, pred) == pytest.approx(
        2 * h(1, 2, 3) - h(3, 3) - h(1, 5), abs=1e-12)


def test_unlabelled_predicted_vertices_are_one_segment():
    gt_xyz = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    pred_xyz = gt_xyz + 0.01
    labels = transfer_labels(gt_xyz, pred_xyz, np.array([-1, -1, 4, 4]))
    assert labels.tolist() == [-1, -1, 4, 4]
    m = segmentation_metrics(np.array([0, 0, 1, 1]), labels)
    assert m["voi"] == pytest.approx(0.0) and m["sc"] == pytest.approx(1.0)


def test_vertices_shared_by_two_gt_planes_are_found():
    from lab.evaluate.scene import shared_by_planes

    xyz = np.array([[0, 0, 0], [0, 0, 0.0005], [1, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 0]], float)
    ids = np.array([0, 1, 0, 0, 2, -1])  # a 0/1 corner, a duplicate within plane 0, planar/-1
    assert shared_by_planes(xyz, ids, 1e-3).tolist() == [True, True, False, False, False, False]


def test_segmentation_is_fast_on_many_vertices():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 100, 300_000)
    pred = np.where(rng.random(300_000) < 0.9, gt, rng.integers(-1, 120, 300_000))
    m = segmentation_metrics(gt, pred)
    assert 0 < m["voi"] < 2 and 0.9 < m["ri"] < 1 and 0 < m["sc"] < 1


# --- sampling and geometry ----------------------------------------------------------------------

def test_sampling_is_uniform_by_area_and_keeps_plane_ids():
    big = grid([0, 0, 0], [3, 0, 0], [0, 1, 0], 3, 1)  # 3 m^2
    small = grid([0, 0, 1], [1, 0, 0], [0, 1, 0], 2, 2)  # 1 m^2
    v, f, ids = merge((*big, 0), (*small, 1))
    f_ids = face_plane_ids(f, ids)
    assert triangle_areas(v, f).sum() == pytest.approx(4.0)
    s = sample_mesh(v, f, 40_000, np.random.default_rng(1), face_ids=f_ids)
    assert np.mean(s.plane_id == 0) == pytest.approx(0.75, abs=0.01)
    assert np.allclose(s.points[s.plane_id == 1, 2], 1.0)
    assert np.allclose(s.points[s.plane_id == 0, 2], 0.0)
    assert s.points[:, 0].min() >= 0 and s.points[:, 0].max() <= 3 and s.points[:, 1].max() <= 1
    # A triangle whose vertices disagree has no plane.
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    assert face_plane_ids(faces, np.array([2, 2, 2, 3])).tolist() == [2, -1]


@pytest.mark.parametrize("offset_cm, f1", [(3, 100.0), (6, 0.0)])
def test_mesh_offset_gives_that_chamfer(offset_cm, f1):
    v, f = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 1, 1)
    gt = sample_mesh(v, f, 100_000, np.random.default_rng(0)).points
    pred = sample_mesh(v + [0, 0, offset_cm / 100], f, 100_000, np.random.default_rng(1)).points
    m = geometry_metrics(pred, gt)
    assert m["chamfer"] == pytest.approx(offset_cm, abs=0.1)
    assert m["accuracy"] == pytest.approx(offset_cm, abs=0.1)
    assert m["completion"] == pytest.approx(offset_cm, abs=0.1)
    assert m["f1"] == f1 and m["precision"] == f1 and m["recall"] == f1


def test_distances_are_clipped_at_one_metre_and_empty_prediction_is_worst():
    assert nearest_distances(np.zeros((2, 3)), np.array([[0, 0, 5.0]])).tolist() == [1.0, 1.0]
    m = geometry_metrics(np.zeros((0, 3)), np.zeros((5, 3)))
    assert m["accuracy"] == 100 and m["completion"] == 100 and m["f1"] == 0


def test_visibility_masks_an_unseen_plane_out_of_accuracy_not_completion():
    # One camera at the origin looking down +z at a wall 2 m away (z-depth 2 everywhere).
    K = np.array([[32.0, 0, 31.5], [0, 32.0, 23.5], [0, 0, 1]])
    frames = [(np.full((48, 64), 2.0, np.float32), K, np.eye(4))]
    wall = grid([-1, -1, 2], [2, 0, 0], [0, 2, 0], 1, 1)
    behind_gt = grid([-1, -1, -2], [2, 0, 0], [0, 2, 0], 1, 1)  # GT plane behind the camera
    behind_pred = grid([-1, -1, -2.5], [2, 0, 0], [0, 2, 0], 1, 1)  # 50 cm from it, unseen
    gt_v, gt_f, gt_ids = merge((*wall, 0), (*behind_gt, 1))
    pr_v, pr_f, pr_ids = merge((*wall, 0), (*behind_pred, 1))
    gt_s, pred_s = sample(gt_v, gt_f, gt_ids, 100_000, 0), sample(pr_v, pr_f, pr_ids, 100_000, 1)
    gt, pred = gt_s.points, pred_s.points
    seen = visible_in_frames(pred, frames)
    assert np.array_equal(seen, pred[:, 2] > 0)  # the wall is seen, the plane behind is not
    # A point slightly behind the wall is still seen (margin); one 20 cm behind is not.
    probes = np.array([[0, 0, 2.05], [0, 0, 2.2]])
    assert visible_in_frames(probes, frames).tolist() == [True, False]
    ids = {"pred_ids": pred_s.plane_id, "gt_ids": gt_s.plane_id}
    masked = geometry_metrics(pred, gt, seen, **ids)
    unmasked = geometry_metrics(pred, gt, **ids)
    assert masked["accuracy"] < 0.5  # the sampling's own spacing: ~4.5 mm at 12,500 points/m^2
    assert unmasked["accuracy"] == pytest.approx(25.0, abs=1.0)
    # Completion still uses the unseen predicted plane: GT behind the camera is 50 cm from it
    # (it would be clipped to 100 cm if that plane were dropped).
    assert masked["completion"] == pytest.approx(25.0, abs=1.0)
    assert masked["completion"] == unmasked["completion"]
    assert masked["precision"] == pytest.approx(100.0) and unmasked["precision"] < 51


# --- planar -------------------------------------------------------------------------------------

def two_plane_scene():
    floor = grid([0, 0, 0], [2, 0, 0], [0, 2, 0], 4, 4)  # 4 m^2, plane 0
    wall = grid([0, 0, 0.5], [0, 1, 0], [0, 0, 1], 2, 2)  # 1 m^2 on x = 0, plane 1
    return floor, wall


def test_planar_metrics_on_two_planes():
    floor, wall = two_plane_scene()
    gt_v, gt_f, gt_ids = merge((*floor, 0), (*wall, 1))
    # Pred: the floor 2 cm up (id 5), the wall 4 cm into the room (id 3).
    pr_v, pr_f, pr_ids = merge((floor[0] + [0, 0, 0.02], floor[1], 5),
                               (wall[0] + [0.04, 0, 0], wall[1], 3))
    gt, pred = sample(gt_v, gt_f, gt_ids, seed=0), sample(pr_v, pr_f, pr_ids, seed=1)
    areas = np.array([4.0, 1.0])
    m = planar_metrics(gt.points, gt.plane_id, pred.points, pred.plane_id, areas)
    assert [(p["gt_plane"], p["pred_plane"]) for p in m["planes"]] == [(0, 5), (1, 3)]
    assert m["planes"][0]["fidelity"] == pytest.approx(2.0, abs=0.1)
    assert m["planes"][1]["accuracy"] == pytest.approx(4.0, abs=0.1)
    # Area-weighted: (4 * 2 + 1 * 4) / 5 = 2.4 cm for each.
    for key in ("fidelity", "accuracy", "chamfer"):
        assert m[key] == pytest.approx(2.4, abs=0.1)
    # Only the largest plane: its own numbers.
    m1 = planar_metrics(gt.points, gt.plane_id, pred.points, pred.plane_id, areas, top_k=1)
    assert len(m1["planes"]) == 1 and m1["chamfer"] == pytest.approx(2.0, abs=0.1)


def test_planar_metrics_penalise_a_merged_plane_and_a_missing_one():
    floor, wall = two_plane_scene()
    gt_v, gt_f, gt_ids = merge((*floor, 0), (*wall, 1))
    gt = sample(gt_v, gt_f, gt_ids, seed=0)
    areas = np.array([4.0, 1.0])
    # Floor and wall exact but labelled as one plane: fidelity 0, the matched plane's accuracy
    # is measured against each GT plane alone, so it is large.
    merged = sample(gt_v, gt_f, np.zeros(len(gt_v), np.int32), seed=1)
    m = planar_metrics(gt.points, gt.plane_id, merged.points, merged.plane_id, areas)
    assert m["fidelity"] < 0.6  # sampling noise only (~10,000 points/m^2)
    assert m["planes"][1]["accuracy"] > 50  # floor points are far from the wall
    # Only the floor predicted: the wall (0.5..1.5 m above it) matches it at a large distance.
    only_floor = sample(*floor, np.zeros(len(floor[0]), np.int32), seed=1)
    m = planar_metrics(gt.points, gt.plane_id, only_floor.points, only_floor.plane_id, areas)
    assert m["planes"][0]["chamfer"] < 0.6
    assert m["planes"][1]["fidelity"] > 50
    # Nothing predicted: the clip distance everywhere.
    m = planar_metrics(gt.points, gt.plane_id, np.zeros((0, 3)), np.zeros(0, int), areas)
    assert m["chamfer"] == 100.0 and [q["pred_plane"] for q in m["planes"]] == [-1, -1]
    # A predicted plane farther than 1 m from every GT point matches nothing.
    far = sample(floor[0] + [0, 0, 5.0], floor[1], np.full(len(floor[0]), 4, np.int32), seed=1)
    m = planar_metrics(gt.points, gt.plane_id, far.points, far.plane_id, areas)
    assert m["fidelity"] == 100.0 and [q["pred_plane"] for q in m["planes"]] == [-1, -1]


# --- per kind of GT plane -------------------------------------------------------------------------

def test_per_plane_iou_and_largest_share_by_hand():
    gt = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 3, 3])
    pred = np.array([5, 5, 5, -1, 5, 5, 7, 7, 8, 8, -1, -1])
    s = per_plane_scores(gt, pred)
    # plane 0: 3 of its 4 in pred 5, which holds 5 items: IoU 3 / (4 + 5 - 3)
    assert s[0] == {"vertices": 4, "iou": pytest.approx(0.5), "largest": pytest.approx(0.75)}
    # plane 1: all in pred 5, merged with plane 0: whole (largest 1) but IoU 2 / 5
    assert s[1]["iou"] == pytest.approx(0.4) and s[1]["largest"] == pytest.approx(1.0)
    # plane 2: split in halves
    assert s[2]["iou"] == pytest.approx(0.5) and s[2]["largest"] == pytest.approx(0.5)
    # plane 3: only unlabelled predicted vertices, which match nothing
    assert s[3]["iou"] == 0.0 and s[3]["largest"] == 0.0


def test_kind_groups_from_names_and_normals():
    up, side = [0, 0, 1], [1, 0, 0]
    assert kind_group("wall", side) == "walls" and kind_group("floor", up) == "floor"
    assert kind_group("poster", side) == "posters/frames" and kind_group("door", side) == "doors"
    assert kind_group("table_top", up) == "furniture tops" and kind_group("step", up) == (
        "furniture tops")
    # a sill faces up but is no furniture top; neither is a downward face or a side
    assert kind_group("window_reveal", up) == "other" and kind_group("table_bottom", [0, 0, -1]) \
        == "other" and kind_group("cabinet_side", side) == "other"
    assert kind_group("rug", up) == "other"


def test_kind_scores_group_planes_and_leave_out_small_ones():
    gt = np.repeat([0, 1, 2, 3], [100, 100, 100, 10])
    pred = gt.copy()
    pred[100:150] = 9  # wall 1 split in halves
    kinds = {0: ("floor", "floor"), 1: ("wall", "walls"), 2: ("wall", "walls"),
             3: ("poster", "posters/frames")}
    r = kind_scores(gt, pred, kinds, min_vertices=50)
    assert set(r["groups"]) == {"floor", "walls"}  # the 10-vertex poster is left out
    assert r["groups"]["floor"] == {"planes": 1, "iou": 1.0, "largest": 1.0, "matched": 1.0}
    w = r["groups"]["walls"]
    assert w["planes"] == 2 and w["iou"] == pytest.approx(0.75) and w["matched"] == 1.0
    table = format_kind_table({"m": r["groups"]})
    assert "| m | 0.750 (2) | 1.000 (1) |" in table and "posters" not in table


# --- the command line on real files -------------------------------------------------------------

def box_room_gt_mesh(spacing: float = 0.1):
    """The planes of tests/box_room.py as a GT mesh (ids in PLANES order, table sides last)."""
    from tests.box_room import ROOM, TABLE_MAX, TABLE_MIN

    X, Y, Z = ROOM
    lo, hi = TABLE_MIN, TABLE_MAX
    rects = [  # origin, e1, e2
        ([0, 0, 0], [X, 0, 0], [0, Y, 0]), ([0, 0, Z], [X, 0, 0], [0, Y, 0]),
        ([0, 0, 0], [0, Y, 0], [0, 0, Z]), ([X, 0, 0], [0, Y, 0], [0, 0, Z]),
        ([0, 0, 0], [X, 0, 0], [0, 0, Z]), ([0, Y, 0], [X, 0, 0], [0, 0, Z]),
        ([lo[0], lo[1], hi[2]], [hi[0] - lo[0], 0, 0], [0, hi[1] - lo[1], 0]),
        ([lo[0], lo[1], 0], [hi[0] - lo[0], 0, 0], [0, 0, hi[2]]),
        ([lo[0], hi[1], 0], [hi[0] - lo[0], 0, 0], [0, 0, hi[2]]),
        ([lo[0], lo[1], 0], [0, hi[1] - lo[1], 0], [0, 0, hi[2]]),
        ([hi[0], lo[1], 0], [0, hi[1] - lo[1], 0], [0, 0, hi[2]]),
    ]
    parts = []
    for pid, (o, e1, e2) in enumerate(rects):
        n1 = max(1, round(np.linalg.norm(e1) / spacing))
        n2 = max(1, round(np.linalg.norm(e2) / spacing))
        parts.append((*grid(o, e1, e2, n1, n2), pid))
    return merge(*parts)


def box_room_scene(root, box_room_capture):
    """The box room capture plus its GT as the generator writes it (planes_mesh.ply with the
    seen vertices, planes.json with kinds): a scene folder lab/evaluate can score against."""
    import shutil

    from tests.box_room import render_depth

    scene = root / "scene"
    shutil.copytree(box_room_capture, scene)
    v, f, ids = box_room_gt_mesh()
    # Visibility as the generator records it: seen by some frame, depth-tested.
    frames = []
    K = np.loadtxt(scene / "camera-intrinsics.txt")
    for pose_file in sorted(scene.glob("frame-*.pose.txt")):
        pose = np.loadtxt(pose_file)
        frames.append((render_depth(pose), K, pose))
    seen = visible_in_frames(v, frames, margin=0.02)
    assert 0.3 < seen.mean() < 1.0  # e.g. the ceiling is not seen
    (scene / "gt").mkdir()
    write_ply(scene / "gt" / "planes_mesh.ply", v, f,
              {"plane_id": ids, "visible": seen.astype(np.uint8)})
    kinds = ["floor", "ceiling", "wall", "wall", "wall", "wall", "table_top"] + ["table_edge"] * 4
    normals = [[0, 0, 1], [0, 0, -1]] + [[1, 0, 0]] * 4 + [[0, 0, 1]] + [[0, 1, 0]] * 4
    (scene / "gt" / "planes.json").write_text(json.dumps({"planes": [
        {"id": i, "kind": k, "normal": n} for i, (k, n) in enumerate(zip(kinds, normals))]}))
    return scene


def test_evaluate_cli_writes_json(tmp_path, box_room_capture):
    from tests.box_room import SIZE

    scene = box_room_scene(tmp_path, box_room_capture)
    v, f, ids = box_room_gt_mesh()
    depth0 = cv2.imread(str(scene / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth0.shape == SIZE[::-1]

    # The prediction: the same planes 1 cm off, ids renamed, walls x=0 and y=0 merged into one.
    pred = tmp_path / "pred"
    pred.mkdir()
    pred_ids = np.where(np.isin(ids, [2, 4]), 20, 10 - ids).astype(np.int32)
    write_ply(pred / "planar_mesh.ply", v + 0.01, f, {"plane_id": pred_ids})

    out = tmp_path / "metrics.json"
    r = subprocess.run([sys.executable, "-m", "lab", "evaluate", str(pred), str(scene),
                        "--json", str(out), "--points", "50000"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    assert "chamfer (cm)" in r.stdout and "VOI" in r.stdout
    result = json.loads(out.read_text())
    g, s, p = result["geometry"], result["segmentation"], result["planar"]
    # The cameras look across the table from a circle around it: they see the four walls, the
    # floor and the table's top and sides, never the ceiling.
    assert result["counts"]["gt_planes_seen"] == 10 and len(p["planes"]) == 10
    # 1 cm off along each normal, plus the sampling's own spacing (~1.8 cm at 50,000 points in
    # this 62 m^2 room; with the paper's 200,000 it would be ~0.9 cm).
    assert 1.0 < g["chamfer"] < 3.0 and g["f1"] > 95
    assert g["pred_points_visible"] < 0.85 * g["pred_points"]  # the ceiling (a fifth) is unseen
    # Two GT walls in one predicted segment: H(G|P) > 0 only; the other three are exact.
    assert 0.2 < s["voi"] < 1 and 0.7 < s["ri"] < 1 and 0.5 < s["sc"] < 0.95
    by_gt = {q["gt_plane"]: q for q in p["planes"]}
    assert by_gt[2]["pred_plane"] == by_gt[4]["pred_plane"] == 20
    assert by_gt[2]["accuracy"] > 30 and by_gt[3]["accuracy"] < 3 and by_gt[3]["pred_plane"] == 7
    assert all(math.isfinite(result[k][m]) for k, m in [("geometry", "chamfer"), ("segmentation",
               "voi"), ("planar", "fidelity")])
    # Per kind: the two merged walls are whole but share one predicted plane, the others exact.
    iou = {q["id"]: q["iou"] for q in result["kinds"]["planes"]}
    assert iou[0] > 0.99 and iou[3] > 0.99 and iou[5] > 0.99 and iou[6] > 0.99
    assert 0.2 < iou[2] < 0.8 and 0.2 < iou[4] < 0.8 and 1 not in iou  # the ceiling is unseen
    groups = result["kinds"]["groups"]
    assert groups["walls"]["planes"] == 4 and groups["walls"]["matched"] < 1.0
    assert groups["furniture tops"]["planes"] == 1 and "ceiling" not in groups
    assert "| this result |" in r.stdout and "furniture tops" in r.stdout


def test_evaluate_cli_reports_a_missing_result(tmp_path, box_room_capture):
    r = subprocess.run([sys.executable, "-m", "lab", "evaluate", str(tmp_path / "nope"),
                        str(box_room_capture)], capture_output=True, text=True, timeout=60,
                       check=False)
    assert r.returncode == 1 and "not found" in r.stderr


def test_compare_planes_scores_a_result_against_another(tmp_path):
    """A floor of 4 m2 with a 2 m2 wall as the reference; the result has only the floor, 3 cm
    up, and an unlabelled strip that must not count as plane area."""
    fv, ff = vertex_grid([0, 0, 0], [2, 0, 0], [0, 2, 0], 21, 21)
    wv, wf = vertex_grid([0, 0, 0], [0, 0, 1], [2, 0, 0], 11, 21)
    ref = tmp_path / "ref"
    ref.mkdir()
    write_ply(ref / "planar_mesh.ply", np.concatenate([fv, wv]), np.concatenate([ff, wf + len(fv)]),
              {"plane_id": np.r_[np.zeros(len(fv)), np.ones(len(wv))].astype(np.int32)})
    sv, sf = vertex_grid([0, 3, 0], [1, 0, 0], [0, 1, 0], 5, 5)
    res = tmp_path / "res"
    res.mkdir()
    write_ply(res / "planar_mesh.ply", np.concatenate([fv + [0, 0, 0.03], sv]),
              np.concatenate([ff, sf + len(fv)]),
              {"plane_id": np.r_[np.full(len(fv), 7), np.full(len(sv), -1)].astype(np.int32)})
    out = tmp_path / "cmp.json"
    r = subprocess.run([sys.executable, "-m", "lab", "compare-planes", str(ref), str(res),
                        "--json", str(out), "--points", "40000"],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    c = json.loads(out.read_text())
    assert c["reference"] == {"planes": 2, "area_m2": pytest.approx(6.0)}
    assert c["result"] == {"planes": 1, "area_m2": pytest.approx(4.0)}
    assert c["area_share"] == pytest.approx(2 / 3)
    g = c["geometry"]
    assert g["precision"] == pytest.approx(100.0)  # every floor point within 10 cm of the floor
    assert 60 < g["recall"] < 72  # the wall's third of the points (less its foot) is missed
    assert "66.7% of the reference" in r.stdout
    r = subprocess.run([sys.executable, "-m", "lab", "compare-planes", str(ref),
                        str(tmp_path / "nope")], capture_output=True, text=True, timeout=60,
                       check=False)
    assert r.returncode == 1 and "nope" in r.stderr
