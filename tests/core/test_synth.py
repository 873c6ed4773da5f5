"""Synthetic scene generator: geometry, ground truth, sensor model, determinism, Cycles alignment.

Scenes here are tiny (a few frames at 64x48 or so, coarse GT spacing) so the file runs in seconds;
one test renders with the real bpy Cycles.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.capture import validate_pose
from core.readers import read_capture
from core.results.ply import read_ply
from lab.synth import builders as B
from lab.synth.camera import free_space, look_rotation
from lab.synth.cli import main as synth_main
from lab.synth.generate import build, generate_scene
from lab.synth.gt import Visibility, planes_table
from lab.synth.noise import apply_sensor_noise, sigma
from lab.synth.presets import PRESETS, build_scene
from lab.synth.raycast import Geometry, cast
from lab.synth.tessellate import gt_mesh

REPO = Path(__file__).resolve().parents[2]
SMALL = (64, 48)


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


@pytest.fixture(scope="module")
def noisy_scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "simple"
    generate_scene(out, seed=7, preset="simple", frames=6, size=SMALL, depth_noise=True,
                   renderer="raster", gt_spacing=0.05)
    return out


def _box_room(wall_mat_color=(0.5, 0.5, 0.5)):
    """A 4 x 3 x 2.5 m room with a poster 6 mm proud of the x = 4 wall."""
    b = B.SceneBuilder([(0.0, 0.0, 4.0, 3.0)], 2.5, "test", 0)
    plain = b.material("plain", {"type": "plain", "color": wall_mat_color, "amp": 0.0})
    glow = b.material("glow", {"type": "plain", "color": (1.0, 1.0, 1.0), "amp": 0.0}, emission=1.0)
    B.room_shell(b, None, plain, plain, plain)
    wall = next(w for w in b.walls if np.allclose(w.n, [-1, 0, 0]))
    poster = b.rect(wall.point(0.9, 0.8, 0.006), wall.u * 0.7, B.UP * 0.9, b.new_plane("poster"),
                    glow)
    b.prim("ellipsoid", (3.0, 0.9, 1.0), np.eye(3) * 0.2, glow, "sphere")
    B.finish_walls(b)
    return b.scene, wall, poster


def _pose(position, yaw, pitch=0.0, roll=0.0) -> np.ndarray:
    P = np.eye(4)
    P[:3, :3] = look_rotation(yaw, pitch, roll)
    P[:3, 3] = position
    return P


# ---------------------------------------------------------------------------------------------
# Geometry


def test_depth_is_analytic_for_a_wall_and_the_floor():
    scene, _, _ = _box_room()
    geom = Geometry(scene)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    o = np.array([1.0, 1.1, 1.2])
    hits = cast(geom, K, _pose(o, 0.0), SMALL, shading=True)  # looking along +x at the x = 4 wall
    walls = np.array([scene.rects[s].kind == "wall" and abs(scene.rects[s].normal[0] + 1) < 1e-9
                      if 0 <= s < len(scene.rects) else False
                      for s in hits.surface.ravel()]).reshape(hits.surface.shape)
    assert walls.sum() > 500
    # A fronto-parallel wall 3 m ahead has z-depth 3 m at every pixel that sees it.
    np.testing.assert_allclose(hits.depth[walls], 3.0, atol=1e-9)
    # The floor, 1.2 m below the camera: z = 1.2 * fy / (v - cy).
    floor = np.array([s >= 0 and s < len(scene.rects) and scene.rects[s].kind == "floor"
                      for s in hits.surface.ravel()]).reshape(hits.surface.shape)
    v = np.nonzero(floor)[0]
    np.testing.assert_allclose(hits.depth[floor], 1.2 * K[1, 1] / (v - K[1, 2]), rtol=1e-9)
    # Normals face the camera.
    assert np.all(np.einsum("hwk,hwk->hw", hits.normal, hits.rays)[hits.surface >= 0] < 0)


def test_sphere_depth_matches_the_quadric():
    scene, _, _ = _box_room()
    geom = Geometry(scene)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    o = np.array([1.0, 0.9, 1.0])
    hits = cast(geom, K, _pose(o, 0.0), SMALL)
    m = hits.surface == len(scene.rects)
    assert m.sum() > 10
    P = o + hits.depth[m][:, None] * hits.rays[m]
    np.testing.assert_allclose(np.linalg.norm(P - [3.0, 0.9, 1.0], axis=1), 0.2, atol=1e-9)
    # The centre pixel looks straight at the sphere: depth = 2 m - r.
    assert hits.depth[23, 31] == pytest.approx(1.8, abs=2e-3)


@pytest.mark.parametrize("preset", PRESETS)
def test_presets_are_closed_rooms_with_cameras_in_free_space(preset):
    scene, geom, K, poses, _, _ = build(3, preset, 40, SMALL)
    assert 2.4 <= scene.height <= 3.2
    assert poses.shape == (40, 4, 4)
    grid, dist = free_space(scene)
    for P in poses:
        validate_pose(P, "synth")
        x, y, z = P[:3, 3]
        assert 1.0 < z < scene.height - 0.3
        i, j = int((x - grid.x0) / B.GRID), int((y - grid.y0) / B.GRID)
        assert dist[i, j] >= 0.3, "camera too close to a wall or furniture"
    for P in poses[::8]:
        d = cast(geom, K, P, SMALL, shading=False).depth
        assert np.all(np.isfinite(d)), "a ray left the room"
        assert np.mean((d > 0.5) & (d < 4.5)) > 0.7
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    cos = (np.einsum("nij,nij->n", poses[:-1, :3, :3], poses[1:, :3, :3]) - 1) / 2
    turns = np.rad2deg(np.arccos(np.clip(cos, -1, 1)))
    # About one keyframe step (10 cm or 10 degrees) between frames, never a jump.
    assert np.median(np.maximum(steps / 0.1, turns / 10)) == pytest.approx(1.1, abs=0.15)
    assert steps.max() < 0.2 and turns.max() < 20


def test_hard_cases_are_present():
    kinds = set()
    for preset in ("living", "office", "bedroom", "lshape"):
        kinds |= set(build_scene(preset, 1, np.random.default_rng(1)).plane_kinds)
    for k in ("door", "window", "poster", "frame", "picture", "whiteboard", "tv", "table_top",
              "shelf", "cabinet_face", "desk", "bed", "box_face", "step", "platform", "wall",
              "floor", "ceiling"):
        assert k in kinds, k


def test_lshape_room_has_six_walls():
    scene = build_scene("lshape", 2, np.random.default_rng(2))
    assert len(scene.floor_boxes) == 2
    assert scene.plane_kinds.count("wall") == 6


# ---------------------------------------------------------------------------------------------
# Ground truth


def test_capture_reads_back_with_rigid_poses(noisy_scene):
    cap = read_capture(noisy_scene)
    assert len(cap.frames) == 6 and cap.has_depth
    K = np.loadtxt(noisy_scene / "camera-intrinsics.txt")
    assert K[0, 0] == pytest.approx(K[1, 1])
    hfov = 2 * np.degrees(np.arctan(SMALL[0] / 2 / K[0, 0]))
    assert 60 <= hfov <= 70
    for f in cap.frames:
        assert f.color_size == SMALL and f.depth_size == SMALL
        R = f.cam_to_world[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-8)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-8)


def test_instance_masks_agree_with_depth_and_planes(noisy_scene):
    planes = {p["id"]: p
              for p in json.loads((noisy_scene / "gt" / "planes.json").read_text())["planes"]}
    K = np.loadtxt(noisy_scene / "camera-intrinsics.txt")
    u, v = np.meshgrid(np.arange(SMALL[0]), np.arange(SMALL[1]))
    checked = 0
    for k in range(6):
        inst = _read(noisy_scene / "gt" / "instances" / f"frame-{k:06d}.png")
        assert inst.dtype == np.uint16
        depth = _read(noisy_scene / "gt" / "depth_clean" / f"frame-{k:06d}.depth.png") / 1000.0
        pose = np.loadtxt(noisy_scene / f"frame-{k:06d}.pose.txt")
        assert np.all(depth > 0)
        X = np.stack([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth, depth], -1)
        W = X @ pose[:3, :3].T + pose[:3, 3]
        for pid in np.unique(inst[inst > 0]) - 1:
            p = planes[int(pid)]
            dist = W[inst == pid + 1] @ np.array(p["normal"]) + p["offset"]
            assert np.abs(dist).max() < 2e-3, p["kind"]  # depth is rounded to mm
            checked += 1
    assert checked > 10


def test_plane_equations_fit_the_gt_mesh(noisy_scene):
    V, F, attrs = read_ply(noisy_scene / "gt" / "planes_mesh.ply")
    assert set(attrs) == {"plane_id", "visible"}
    assert attrs["plane_id"].dtype == np.int32 and attrs["visible"].dtype == np.uint8
    planes = json.loads((noisy_scene / "gt" / "planes.json").read_text())["planes"]
    assert {"id", "normal", "offset", "area", "kind"} <= set(planes[0])
    ids = attrs["plane_id"]
    assert (ids == -1).any() and set(np.unique(ids[ids >= 0])) == {p["id"] for p in planes}
    for p in planes:
        pts = V[ids == p["id"]].astype(np.float64)
        assert np.abs(pts @ np.array(p["normal"]) + p["offset"]).max() < 1e-5, p["kind"]
        assert np.linalg.norm(p["normal"]) == pytest.approx(1.0)
    vis = attrs["visible"].astype(bool)
    assert 0.02 < vis.mean() < 1.0
    assert len(F) > len(V) and F.max() < len(V)


def test_posters_are_separate_planes_just_proud_of_their_wall():
    scene = build_scene("living", 4, np.random.default_rng(4))
    planes = planes_table(scene)
    walls = [p for p in planes if p["kind"] == "wall"]
    flat = [p for p in planes if p["kind"] in ("poster", "picture", "frame", "whiteboard", "tv")]
    assert flat
    for p in flat:
        n = np.array(p["normal"])
        wall = max(walls,
                   key=lambda w: np.dot(w["normal"], n) - 10 * abs(w["offset"] - p["offset"]))
        assert np.dot(wall["normal"], n) == pytest.approx(1.0)
        gap = wall["offset"] - p["offset"]  # n . x + d = 0 with n into the room
        assert 0.003 - 1e-9 <= gap <= 0.012 + 1e-9, (p["kind"], gap)
        assert p["id"] != wall["id"]


def test_wall_behind_a_poster_is_not_visible():
    scene, wall, poster = _box_room()
    geom = Geometry(scene)
    V, F, pid, surf = gt_mesh(scene, 0.05)
    vis = Visibility(V, surf, geom)
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    P = _pose((1.0, 1.3, 1.25), -0.05)
    vis.update(cast(geom, K, P, SMALL, shading=False), K, P)
    n, d = wall.n, -wall.n @ wall.origin
    on_wall = (pid == wall.plane_id) & (np.abs(V @ n + d) < 1e-6)
    a = (V - poster.origin) @ poster.u / (poster.u @ poster.u)
    b = (V - poster.origin) @ poster.v / (poster.v @ poster.v)
    behind = on_wall & (a > 0.05) & (a < 0.95) & (b > 0.05) & (b < 0.95)
    assert behind.sum() > 50 and not vis.visible[behind].any()
    assert vis.visible[pid == poster.plane_id].mean() > 0.9
    assert vis.visible[on_wall & ~behind].any()


# ---------------------------------------------------------------------------------------------
# Sensor model


def test_noise_grows_with_depth_and_grazing_angles_lose_depth():
    rng = np.random.default_rng(0)
    h, w = 120, 160
    near, far = np.full((h, w), 1.0), np.full((h, w), 4.0)
    cos = np.ones((h, w))
    dn, df = apply_sensor_noise(near, cos, rng), apply_sensor_noise(far, cos, rng)
    en, ef = (dn - near)[dn > 0], (df - far)[df > 0]
    assert 0.5 * sigma(1.0) < en.std() < 3 * sigma(1.0)
    assert ef.std() > 4 * en.std()
    assert np.mean(dn > 0) > 0.95  # a few random dropouts only
    graze = apply_sensor_noise(np.full((h, w), 2.0), np.full((h, w), np.cos(np.deg2rad(85))), rng)
    assert np.mean(graze > 0) < 0.02
    # Edges: a step in depth loses the pixels along it.
    step = np.where(np.arange(w)[None, :] < w // 2, 1.5, 3.0) * np.ones((h, 1))
    ds = apply_sensor_noise(step, cos, rng)
    assert np.mean(ds[:, w // 2 - 1:w // 2 + 1] == 0) > 0.6
    # Out of range.
    assert not apply_sensor_noise(np.full((h, w), 0.3), cos, rng).any()


def test_noisy_capture_keeps_clean_depth(noisy_scene):
    noisy = _read(noisy_scene / "frame-000000.depth.png")
    clean = _read(noisy_scene / "gt" / "depth_clean" / "frame-000000.depth.png")
    assert noisy.dtype == clean.dtype == np.uint16
    noisy, clean = noisy.astype(int), clean.astype(int)
    valid = noisy > 0
    assert 0.5 < valid.mean() < 1.0
    assert np.abs(noisy - clean)[valid].mean() > 0.5
    assert np.median(np.abs(noisy - clean)[valid]) < 30


# ---------------------------------------------------------------------------------------------
# Determinism, atomic output, command line


def test_same_seed_gives_identical_files(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for out in (a, b):
        generate_scene(out, seed=11, preset="default", frames=4, size=SMALL, depth_noise=True,
                       renderer="raster", gt_spacing=0.1)
    files = sorted(p.relative_to(a) for p in a.rglob("*")
                   if p.is_file() and p.name != "report.json")
    assert len(files) > 4 * 4
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    c = tmp_path / "c"
    generate_scene(c, seed=12, preset="default", frames=4, size=SMALL, renderer="raster",
                   gt_spacing=0.1)
    assert (c / "gt" / "planes.json").read_bytes() != (a / "gt" / "planes.json").read_bytes()


def test_failed_run_leaves_nothing(tmp_path, monkeypatch):
    import lab.synth.generate as G

    def boom(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(G, "write_ply", boom)
    with pytest.raises(RuntimeError):
        generate_scene(tmp_path / "scene", seed=1, preset="simple", frames=3, size=SMALL,
                       renderer="raster", gt_spacing=0.1)
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_a_scene_and_refuses_other_folders(tmp_path, capsys):
    out = tmp_path / "scene"
    args = [str(out), "--seed", "2", "--preset", "simple", "--frames", "3", "--size", "48x36",
            "--renderer", "raster", "--gt-spacing", "0.1", "--color-format", "jpg"]
    assert synth_main(args) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["complete"] and report["frames"] == 3
    assert ((out / "frame-000002.color.jpg").is_file()
            and (out / "gt" / "instances" / "frame-000000.png").is_file())
    assert not (out / "gt" / "depth_clean").exists()
    assert synth_main(args) == 0  # replaces its own earlier scene
    other = tmp_path / "other"
    other.mkdir()
    (other / "precious.txt").write_text("keep")
    assert synth_main([str(other)] + args[1:]) == 1
    assert (other / "precious.txt").read_text() == "keep"
    with pytest.raises(SystemExit):
        synth_main([str(out), "--seed", "1", "--preset", "castle"])


def test_core_never_imports_bpy():
    hits = subprocess.run(["git", "grep", "-nE", r"^\s*(import bpy|from bpy)", "--", "core/"],
                          cwd=REPO, capture_output=True, text=True).stdout
    assert hits == ""


# ---------------------------------------------------------------------------------------------
# Cycles


@pytest.mark.skipif(importlib.util.find_spec("bpy") is None, reason="bpy is not installed")
def test_cycles_edges_match_the_ray_cast_masks_and_repeat(tmp_path):
    """Emissive poster and sphere on dark walls, an off-centre principal point and a rolled camera:
    the rendered shapes must sit where the ray caster puts them, within a pixel."""
    from lab.synth.render import render_cycles
    from lab.synth.textures import srgb_to_linear

    scene, _, poster = _box_room(wall_mat_color=(0.03, 0.03, 0.03))
    W, H = SMALL
    K = np.array([[48.0, 0, W / 2 - 0.5 + 4.0], [0, 48.0, H / 2 - 0.5 - 3.0], [0, 0, 1]])
    P = _pose((1.0, 1.4, 1.3), 0.1, np.deg2rad(5), np.deg2rad(8))
    hits = cast(Geometry(scene), K, P, SMALL, shading=False)
    seconds, cpu = render_cycles(scene, K, P[None], ["frame-000000"], SMALL, tmp_path, samples=4,
                                 seed=0)
    img = srgb_to_linear(
        _read(tmp_path / "frame-000000.color.png")[:, :, ::-1] / 255.0).mean(axis=2)
    lit = img > 0.5
    poster_idx = next(i for i, r in enumerate(scene.rects) if r is poster)
    for mask in (hits.surface == poster_idx, hits.surface == len(scene.rects)):
        assert mask.sum() > 20
        region = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
        seen = lit & region
        # Centroids agree to a fraction of a pixel; pixels that disagree lie on the mask's edge.
        ys, xs = np.nonzero(mask)
        ys2, xs2 = np.nonzero(seen)
        assert abs(xs.mean() - xs2.mean()) < 0.25 and abs(ys.mean() - ys2.mean()) < 0.25
        edge = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) != cv2.erode(
            mask.astype(np.uint8), np.ones((3, 3), np.uint8))
        assert not np.any((seen != mask) & region & ~edge)
    assert len(seconds) == 1 and cpu > 0
    # A fixed seed renders the same file again.
    again = tmp_path / "again"
    again.mkdir()
    render_cycles(scene, K, P[None], ["frame-000000"], SMALL, again, samples=4, seed=0)
    assert ((again / "frame-000000.color.png").read_bytes()
            == (tmp_path / "frame-000000.color.png").read_bytes())


# ---------------------------------------------------------------------------------------------
# The varied generator (val2 / test2)


def test_varied_rooms_draw_wider_ranges_than_the_recipes():
    from lab.synth.varied import camera_style

    walls, offsets, styles, shapes = set(), [], set(), set()
    for seed in range(8):
        scene = build_scene("varied", seed, np.random.default_rng(seed))
        wall_mat = next(r.material for r in scene.rects if r.kind == "wall")
        walls.add(scene.materials[wall_mat].texture["type"])
        shapes.add(len(scene.floor_boxes))
        planes = planes_table(scene)
        wall_planes = [p for p in planes if p["kind"] == "wall"]
        for p in planes:
            if p["kind"] in ("poster", "whiteboard", "tv", "door"):
                n = np.array(p["normal"])
                near = [w["offset"] - p["offset"] for w in wall_planes
                        if np.dot(w["normal"], n) > 0.999 and abs(w["offset"] - p["offset"]) < 0.1]
                offsets += near
        styles.add(camera_style(np.random.default_rng(seed))["sway"])
    assert "wallpaper" in walls and len(walls) >= 3
    assert shapes == {1, 2}
    assert min(offsets) < 0.006 and max(offsets) > 0.015  # proud planes beyond 3-12 mm
    assert len(styles) >= 2


def test_cabinet_row_is_two_touching_tops_of_one_height():
    from lab.synth.varied import cabinet_row

    for seed in range(5):
        b = B.SceneBuilder([(0.0, 0.0, 4.0, 3.0)], 2.5, "test", seed)
        plain = b.material("plain", {"type": "plain", "color": (0.5, 0.5, 0.5), "amp": 0.0})
        B.room_shell(b, None, plain, plain, plain)
        assert cabinet_row(b, np.random.default_rng(seed), (plain, plain), plain)
        tops = [r for r in b.scene.rects if r.kind == "cabinet" and abs(r.normal[2]) > 0.99]
        assert len(tops) == 2 and tops[0].plane_id != tops[1].plane_id
        assert tops[0].origin[2] == pytest.approx(tops[1].origin[2])
        corners = [np.array([r.origin, r.origin + r.u, r.origin + r.v, r.origin + r.u + r.v])
                   for r in tops]
        gap = min(np.linalg.norm(a - c) for a in corners[0] for c in corners[1])
        assert gap < 1e-6  # they share an edge


def test_wallpaper_texture_has_stripes():
    from lab.synth.textures import make_texture

    img = make_texture({"type": "wallpaper", "color": (0.8, 0.7, 0.6), "color2": (0.5, 0.4, 0.3),
                        "stripes": 8, "seed": 1, "size": 64}).astype(float)
    columns = img.mean(axis=(0, 2))
    assert columns.max() - columns.min() > 40


def test_tiles_texture_takes_any_tile_count():
    """A tile count that does not divide the image size (varied seed 3008 drew 6 tiles on 256
    pixels and crashed) gives that many tiles, as a multiple does."""
    from lab.synth.textures import make_texture

    for count in (4, 6, 7):
        img = make_texture({"type": "tiles", "color": (0.7, 0.7, 0.7), "count": count, "seed": 2,
                            "size": 256, "jitter": 0.0}).astype(float)
        grout = img.mean(axis=(0, 2)) < img.mean() - 10  # grout columns are darker
        assert (grout & ~np.roll(grout, 1)).sum() == count  # one band per tile edge (it wraps)


def test_new_splits_use_the_varied_preset_and_leave_the_old_ones_alone():
    from lab.benchmark.splits import SPLITS

    assert [s.seed for s in SPLITS["val"]] == list(range(1000, 1012))
    assert [s.seed for s in SPLITS["test"]] == list(range(2000, 2012))
    for name in ("val2", "test2"):
        assert len(SPLITS[name]) == 6 and {s.preset for s in SPLITS[name]} == {"varied"}
    seeds = [s.seed for split in SPLITS.values() for s in split]
    assert len(seeds) == len(set(seeds))
