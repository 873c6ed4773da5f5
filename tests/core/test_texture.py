"""Photo textures (core/texture): a box room painted with a known pattern of world position,
reconstructed and textured by the real worker, checked texel by texel against the paint."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from tests.box_room import SIZE, K, write_box_room_capture


def paint(points: np.ndarray) -> np.ndarray:
    """The room's colour (..., 3) 0..1 at world points: red rises with height (the floor is
    0.1, the table top 0.34), green and blue are waves along the walls and the floor."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    r = 0.1 + 0.8 * np.clip(z / 2.5, 0, 1)
    g = 0.5 + 0.35 * np.sin(2 * np.pi * (x + y) / 0.6)
    b = 0.5 + 0.35 * np.cos(2 * np.pi * (x - y + z) / 0.8)
    return np.stack([r, g, b], axis=-1)


def repaint(root, darken_odd: float = 1.0) -> None:
    """Overwrite the capture's colour images with the paint seen from each camera (odd frames
    scaled by ``darken_odd``, an exposure change)."""
    u, v = np.meshgrid(np.arange(SIZE[0]), np.arange(SIZE[1]))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    for i, pose_path in enumerate(sorted(root.glob("frame-*.pose.txt"))):
        name = pose_path.name[:-len(".pose.txt")]
        pose = np.loadtxt(pose_path)
        depth = cv2.imread(str(root / f"{name}.depth.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        world = (rays * depth[..., None]) @ pose[:3, :3].T + pose[:3, 3]
        rgb = paint(world) * (darken_odd if i % 2 else 1.0)
        bgr = np.round(np.clip(rgb, 0, 1)[..., ::-1] * 255).astype(np.uint8)
        cv2.imwrite(str(root / f"{name}.color.png"), bgr)


def worker(repo_root, *args):
    proc = subprocess.run([sys.executable, "-m", "core", *map(str, args)], cwd=repo_root,
                          capture_output=True, text=True, timeout=600)
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    return proc, lines


@pytest.fixture(scope="module")
def painted_result(repo_root, tmp_path_factory):
    root = write_box_room_capture(tmp_path_factory.mktemp("painted") / "capture")
    repaint(root)
    out = tmp_path_factory.mktemp("painted_result") / "result"
    proc, lines = worker(repo_root, "reconstruct", root, "--out", out, "--method", "geometry",
                         "--texture")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert lines[-1]["type"] == "done"
    (out.parent / "progress.json").write_text(json.dumps(lines))  # for the progress test
    return out


def test_progress_gives_the_texture_stage_its_share(painted_result):
    """reconstruct --texture: the texture stage has its weight between planarize and write and
    the bar never goes back; a run without --texture has no texture share to jump over."""
    from core.config import ReconstructionConfig
    from core.pipeline import stage_weights

    lines = json.loads((painted_result.parent / "progress.json").read_text())
    progress = [x for x in lines if x["type"] == "progress"]
    values = [x["progress"] for x in progress]
    assert values == sorted(values)
    start = {}
    for x in progress:
        start.setdefault(x["stage"], x["progress"])
    weights = stage_weights(ReconstructionConfig(texture=True))
    total = sum(weights.values())
    share = start["write"] - start["texture"]
    assert abs(share - weights["texture"] / total) < 1e-3
    assert share > 0.05  # the bake is a visible part of the bar
    texture_lines = [x for x in progress if x["stage"] == "texture"]
    assert len(texture_lines) > 2 and texture_lines[-1]["progress"] <= start["write"]
    assert "texture" not in stage_weights(ReconstructionConfig())


def texel_errors(result, plane_filter=None):
    """Per plane: (paint at the seen texels' centres, their baked colour)."""
    from core.texture.files import read_textures

    doc = read_textures(result)
    out = {}
    for p in doc["planes"]:
        if plane_filter is not None and not plane_filter(p):
            continue
        image = cv2.cvtColor(cv2.imread(p["path"], cv2.IMREAD_UNCHANGED), cv2.COLOR_BGRA2RGBA)
        w, h = p["size"]
        assert image.shape == (h, w, 4)
        rows, cols = np.nonzero(image[..., 3] == 255)
        centres = (np.asarray(p["origin"]) + ((cols + 0.5) * p["texel"])[:, None]
                   * np.asarray(p["u_axis"]) + ((h - rows - 0.5) * p["texel"])[:, None]
                   * np.asarray(p["v_axis"]))
        out[p["id"]] = (paint(centres), image[rows, cols, :3] / 255.0)
    return doc, out


def test_textures_match_the_paint(painted_result):
    doc, per_plane = texel_errors(painted_result)
    planes = json.loads((painted_result / "planes.json").read_text())["planes"]
    assert len(doc["planes"]) == len(planes) >= 6
    truth = np.concatenate([t for t, _ in per_plane.values()])
    baked = np.concatenate([b for _, b in per_plane.values()])
    assert len(truth) > 50_000  # 1 cm texels over a 4 x 3 x 2.5 m room
    psnr = 10 * np.log10(1 / np.mean((truth - baked) ** 2))
    assert psnr > 28, psnr
    for pid, (t, b) in per_plane.items():  # every plane, not just the big ones
        assert np.median(np.abs(t - b)) < 0.04, pid
    for p in doc["planes"]:
        assert p["seen"] > 0.5 and 0 <= p["filled"] <= 1 - p["seen"] + 1e-6
    manifest = painted_result / ".airplanes-result.json"
    if manifest.is_file():  # the result writer lists the images with the rest of the result
        assert {p["image"] for p in doc["planes"]} <= set(json.loads(manifest.read_text())
                                                          ["files"])


def test_plane_vertices_map_into_their_image(painted_result):
    from core.results.ply import read_ply
    from core.texture.files import plane_uv, read_textures

    vertices, _, attrs = read_ply(painted_result / "planar_mesh.ply")
    for p in read_textures(painted_result)["planes"]:
        uv = plane_uv(p, vertices[attrs["plane_id"] == p["id"]])
        assert uv.min() > 0 and uv.max() < 1, p["id"]


def _bake_floor(result, **params):
    """Bake only the floor again, directly, with BakeParams overrides."""
    from core.cli.polygons import read_result
    from core.config import ReconstructionConfig
    from core.depth.keyframes import load_keyframe_depth
    from core.readers import read_capture
    from core.texture.bake import BakeParams
    from core.texture.result import bake_planes
    from core.texture.views import load_views

    report = json.loads((result / "report.json").read_text())
    capture = read_capture(report["capture"])
    keep = list(range(len(capture.frames)))
    config = ReconstructionConfig()
    frames = load_keyframe_depth(capture, keep, config)
    views = load_views(capture.subset(keep), frames, 640, 1 << 30)
    records, _, (vertices, faces, plane_id) = read_result(result)
    floor = [r for r in records if r["kind"] == "floor"]
    assert len(floor) == 1
    planes = [(r["id"], np.asarray(r["normal"]), r["offset"]) for r in floor]
    charts, images, stats = bake_planes(planes, vertices, faces, plane_id, views,
                                        BakeParams(**params), 1 << 30)
    chart, image = charts[0], images[0]
    seen = image[..., 3] == 255
    return chart.points(seen), image[seen][:, :3] / 255.0, stats


def test_no_colour_from_a_view_where_something_stands_in_front(painted_result):
    """The table hides part of the floor from most cameras: floor texels must keep the floor's
    red (0.1), not the table's (0.1 to 0.34). Without the depth test they do not."""
    points, rgb, _ = _bake_floor(painted_result)
    near_table = _around_the_table(points)
    assert near_table.sum() > 1000
    assert np.percentile(rgb[near_table, 0], 99) < 0.15
    points, rgb, _ = _bake_floor(painted_result, depth_tolerance=100.0)
    near_table = _around_the_table(points)
    assert np.percentile(rgb[near_table, 0], 99) > 0.15  # the table bleeds onto the floor


def _around_the_table(points):
    """Floor points 5 to 40 cm from the table's sides (the band within 5 cm of its base is
    where one pixel of these 160x120 images covers both)."""
    from tests.box_room import TABLE_MAX, TABLE_MIN

    gap = np.maximum(np.maximum(TABLE_MIN[:2] - points[:, :2], points[:, :2] - TABLE_MAX[:2]),
                     0)
    dist = np.linalg.norm(gap, axis=1)
    return (dist > 0.05) & (dist < 0.4)


def test_exposure_gains_even_out_views(repo_root, tmp_path):
    root = write_box_room_capture(tmp_path / "capture", n_frames=12)
    repaint(root, darken_odd=0.75)
    out = tmp_path / "result"
    proc, _ = worker(repo_root, "reconstruct", root, "--out", out, "--method", "geometry")
    assert proc.returncode == 0, proc.stderr
    gains = np.asarray(_bake_floor(out)[2]["gains"])
    ratio = gains[1::2].mean(0) / gains[0::2].mean(0)
    assert np.allclose(ratio, 1 / 0.75, rtol=0.06), ratio
    flat = np.asarray(_bake_floor(out, exposure=False)[2]["gains"])
    assert np.allclose(flat, 1.0)


def test_texture_command_rebakes_and_keeps_the_result(repo_root, painted_result, tmp_path):
    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    before = (result / "planes.json").read_bytes()
    proc, lines = worker(repo_root, "texture", result, "--texel", "0.02")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert lines[-1]["type"] == "done" and lines[-1]["summary"]["planes"] >= 6
    doc = json.loads((result / "textures.json").read_text())
    assert doc["texel"] == 0.02 and all(p["texel"] == 0.02 for p in doc["planes"])
    assert (result / "planes.json").read_bytes() == before
    assert (result / "planar_mesh.ply").is_file() and (result / "report.json").is_file()
    old = json.loads((painted_result / "textures.json").read_text())["planes"][0]["size"]
    assert doc["planes"][0]["size"][0] < old[0]  # half the texels a side


def test_texture_command_uses_the_results_colour_intrinsics(repo_root, painted_result, tmp_path):
    """A result made with --color-intrinsics is rebaked with them: here a focal length 10% off
    the capture's true 120 px puts colour on the wrong texels, which the paint shows."""
    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    report = json.loads((result / "report.json").read_text())
    report["config"]["color_intrinsics"] = "108,108,79.5,59.5"
    (result / "report.json").write_text(json.dumps(report))
    proc, _ = worker(repo_root, "texture", result)
    assert proc.returncode == 0, proc.stdout + proc.stderr

    def error(folder):
        _, per_plane = texel_errors(folder)
        return float(np.mean(np.concatenate([np.abs(t - b).ravel()
                                             for t, b in per_plane.values()])))

    right, wrong = error(painted_result), error(result)
    assert right < 0.03 and wrong > 2 * right


def _listing(folder):
    return sorted((p.name, p.stat().st_size) for p in folder.iterdir())


def test_texel_out_of_range_is_refused_and_nothing_changes(repo_root, painted_result,
                                                            tmp_path):
    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    before = _listing(result)
    proc, _ = worker(repo_root, "texture", result, "--texel", "0.0005")
    assert proc.returncode == 2 and "--texel" in proc.stderr
    assert _listing(result) == before


@pytest.mark.parametrize("side", ["min", "max"])
def test_texel_flag_takes_its_range_from_the_config_field(tmp_path, capsys, side):
    """The texture command's --texel is checked by the config field ``texel`` (one source)."""
    from core.cli.texture import main
    from core.config import check_value, config_fields, field_option

    f = next(f for f in config_fields() if f.name == "texel")
    bound = getattr(field_option(f), side)
    value = bound / 2 if side == "min" else bound * 2
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path), "--texel", str(value)])
    assert exc.value.code == 2
    assert check_value(f, value) in capsys.readouterr().err
    assert check_value(f, bound) == ""  # the bound itself is allowed


def test_charts_over_the_budget_are_refused_with_the_texel_that_fits():
    # The box room fits the budget even at the smallest allowed texel (1 mm), so the budget
    # check is exercised directly: per-side limit, then the total.
    from core.errors import MemoryBudgetError
    from core.texture.charts import check_budget

    with pytest.raises(MemoryBudgetError, match=r"plane 3 .*limit per side; use --texel"):
        check_budget([(0, 100, 100), (3, 9000, 10)], 0.001, 8192, 60_000_000)
    with pytest.raises(MemoryBudgetError, match=r"over the budget of 60 M; use --texel"):
        check_budget([(0, 8000, 8000)], 0.001, 8192, 60_000_000)
    check_budget([(0, 8000, 7000)], 0.001, 8192, 60_000_000)  # 56 M texels: fits


def test_missing_capture_is_named_and_nothing_changes(repo_root, painted_result, tmp_path):
    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    report = json.loads((result / "report.json").read_text())
    report["capture"] = str(tmp_path / "moved-away")
    (result / "report.json").write_text(json.dumps(report))
    before = _listing(result)
    proc, lines = worker(repo_root, "texture", result)
    assert proc.returncode == 1 and lines[-1]["type"] == "error"
    assert "moved-away" in lines[-1]["message"] and "internal error" not in lines[-1]["message"]
    assert _listing(result) == before


def test_capture_whose_images_moved_is_named(repo_root, painted_result, tmp_path):
    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    capture = tmp_path / "capture"
    shutil.copytree(json.loads((result / "report.json").read_text())["capture"], capture)
    report = json.loads((result / "report.json").read_text())
    report["capture"] = str(capture)
    (result / "report.json").write_text(json.dumps(report))
    (capture / "frame-000003.color.png").unlink()
    proc, lines = worker(repo_root, "texture", result)
    assert proc.returncode == 1 and lines[-1]["type"] == "error"
    assert "frame-000003" in lines[-1]["message"]


def test_read_textures_names_a_moved_image(painted_result, tmp_path):
    from core.texture.files import read_textures

    result = tmp_path / "result"
    shutil.copytree(painted_result, result)
    (result / "texture_000.png").rename(tmp_path / "elsewhere.png")
    with pytest.raises(ValueError, match="texture_000.png"):
        read_textures(result)
    (result / "textures.json").write_text("{\"format\": \"airplanes-textures\"}")
    with pytest.raises(ValueError, match="textures.json"):
        read_textures(result)


def test_chart_texels_and_uvs_agree():
    from core.texture.charts import plane_chart

    normal = np.array([0.0, -1.0, 0.0])  # the wall y = 3
    verts = np.array([[0.5, 3, 0.2], [1.7, 3, 0.2], [1.7, 3, 1.0], [0.5, 3, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    chart = plane_chart(7, normal, 3.0, verts, faces, texel=0.01, margin=0.05)
    assert abs(chart.footprint.sum() * 1e-4 - 1.2 * 0.8) < 0.03  # the footprint's area
    assert chart.region.sum() > chart.footprint.sum()
    pts = chart.points(chart.footprint)
    assert np.allclose(pts[:, 1], 3.0, atol=1e-5)  # on the plane
    uv = chart.uv(pts) * [chart.width, chart.height]
    rows, cols = np.nonzero(chart.footprint)
    assert np.allclose(uv[:, 0], cols + 0.5, atol=1e-3)
    assert np.allclose(uv[:, 1], chart.height - rows - 0.5, atol=1e-3)
