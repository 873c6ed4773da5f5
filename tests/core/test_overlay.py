"""lab/evaluate/overlay.py: plane colours rasterised over a capture's photographs (box room)."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np

from core.results.ply import write_ply
from lab.evaluate.overlay import occlude, paint, rasterize
from tests.box_room import SIZE, K, camera_path, render_depth
from tests.core.test_metrics import box_room_gt_mesh

# planes of box_room_gt_mesh in order: floor, ceiling, walls x=0, x=4, y=0, y=3, table top, sides
PLANES = [((0, 0, 1), 0.0), ((0, 0, 1), -2.5), ((1, 0, 0), 0.0), ((1, 0, 0), -4.0),
          ((0, 1, 0), 0.0), ((0, 1, 0), -3.0), ((0, 0, 1), -0.75), ((0, 1, 0), -1.0),
          ((0, 1, 0), -1.8), ((1, 0, 0), -1.5), ((1, 0, 0), -2.5)]


def _face_labels(f, ids):
    return ids[f[:, 0]].astype(np.int64)


def test_rasterised_depth_and_labels_match_the_ray_cast_room():
    v, f, ids = box_room_gt_mesh(spacing=0.25)
    pose = camera_path(8)[3]
    labels, depth = rasterize(v, f, _face_labels(f, ids), K, pose, SIZE)
    truth = render_depth(pose)
    covered = labels >= 0
    assert covered.mean() > 0.98  # a closed room: every pixel sees some plane
    err = np.abs(depth[covered] - truth[covered])
    assert np.median(err) < 1e-4 and (err < 0.01).mean() > 0.97  # misses only at plane edges
    # Each pixel's point lies on the plane it is labelled with (the z-buffer kept the nearest).
    u, w = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (w - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    world = (rays * depth[..., None]) @ pose[:3, :3].T + pose[:3, 3]
    n = np.array([PLANES[i][0] for i in labels[covered]], float)
    d = np.array([PLANES[i][1] for i in labels[covered]])
    off = np.abs((world[covered] * n).sum(1) + d)
    assert (off < 0.01).mean() > 0.97
    assert {0, 6}.issubset(set(np.unique(labels[covered]).tolist()))  # floor and table top seen


def test_nearer_sensor_depth_hides_the_plane_and_paint_uses_plane_colours():
    labels = np.zeros((4, 6), np.int64)
    labels[:, 3:] = 1
    depth = np.full((4, 6), 3.0)
    sensor = np.full((4, 6), 3.02)  # within the tolerance: the plane is what the sensor sees
    sensor[0, 0] = 1.0  # something in front
    sensor[1, 0] = 0.0  # no depth: kept
    out = occlude(labels, depth, sensor)
    assert out[0, 0] == -1 and out[1, 0] == 0 and (out[:, 3:] == 1).all()
    assert (occlude(labels, depth, None) == labels).all()
    img = paint(np.zeros((4, 6, 3)), out, {0: np.array([0, 1.0, 0]), 1: np.array([1.0, 0, 0])},
                alpha=0.5)
    assert np.allclose(img[2, 1], [0, 0.5, 0]) and np.allclose(img[2, 5], [0.5, 0, 0])
    assert np.allclose(img[0, 0], 0)  # hidden: the photograph as it was
    assert img[2, 3].sum() < img[2, 4].sum()  # the border between the planes is darkened


def test_cli_writes_a_strip_of_the_chosen_frames(tmp_path, box_room_capture):
    result = tmp_path / "result"
    result.mkdir()
    v, f, ids = box_room_gt_mesh(spacing=0.25)
    write_ply(result / "planar_mesh.ply", v, f, {"plane_id": ids.astype(np.int32)})
    colors = {0: [0.0, 1.0, 0.0]}
    (result / "planes.json").write_text(json.dumps({"planes": [
        {"id": i, "normal": list(n), "offset": d, "color": colors.get(i, [0.0, 0.0, 1.0])}
        for i, (n, d) in enumerate(PLANES)]}))
    (result / "report.json").write_text(json.dumps({
        "capture": str(box_room_capture), "keyframes": [f"frame-{i:06d}" for i in range(24)]}))
    out = tmp_path / "strip.jpg"
    r = subprocess.run([sys.executable, "-m", "lab.evaluate.overlay", str(result), str(out),
                        "--count", "3", "--width", "80"], capture_output=True, text=True,
                       timeout=120, check=False)
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))
    assert img.shape == (60, 240, 3)
    assert r.stdout.count("% of pixels on a plane") == 3
    # The first panel is the first keyframe: its floor pixels green, the rest blue (BGR).
    from core.capture import scale_intrinsics

    labels, _ = rasterize(v, f, _face_labels(f, ids), scale_intrinsics(K, SIZE, (80, 60)),
                          camera_path(24)[0], (80, 60))
    inner = cv2.erode((labels == 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    other = cv2.erode((labels > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert inner.sum() > 100 and other.sum() > 100
    floor, rest = img[:, :80][inner].mean(0), img[:, :80][other].mean(0)
    assert floor[1] > floor[0] + 40 and rest[0] > rest[1] + 40
    # A frame the capture lacks is a clear error, nothing written.
    bad = tmp_path / "bad.jpg"
    r = subprocess.run([sys.executable, "-m", "lab.evaluate.overlay", str(result), str(bad),
                        "--frames", "frame-999999"], capture_output=True, text=True,
                       timeout=120, check=False)
    assert r.returncode == 1 and "frame-999999" in r.stderr and not bad.exists()


def test_matched_colours_follow_the_reference_plane_each_plane_overlaps(tmp_path):
    from lab.evaluate.overlay import matched_colors

    pts = np.array([[0, 0, 0], [0.1, 0, 0], [5, 0, 0], [5.1, 0, 0], [9, 9, 9], [9.1, 9, 9]], float)
    faces = np.array([[0, 1, 0], [2, 3, 2], [4, 5, 4]])
    for name, ids, colors in [("ref", [0, 0, 1, 1, -1, -1], [[1, 0, 0], [0, 1, 0]]),
                              ("res", [1, 1, 0, 0, 2, 2], [[0, 0, 1]] * 3)]:
        folder = tmp_path / name
        folder.mkdir()
        write_ply(folder / "planar_mesh.ply", pts, faces, {"plane_id": np.array(ids, np.int32)})
        (folder / "planes.json").write_text(json.dumps({"planes": [
            {"id": i, "color": c} for i, c in enumerate(colors)]}))
    got = matched_colors(tmp_path / "res", tmp_path / "ref")
    assert np.allclose(got[1], [1, 0, 0]) and np.allclose(got[0], [0, 1, 0])
    # plane 2 overlaps no reference plane: a colour of its own, neither of the reference's
    assert not np.allclose(got[2], [1, 0, 0]) and not np.allclose(got[2], [0, 1, 0])
