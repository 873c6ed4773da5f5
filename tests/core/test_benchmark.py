"""The benchmark: its registry, splits, scene cache and table, and a two-scene smoke run."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from lab.benchmark import cli
from lab.benchmark.methods import METHODS, Method, resolve
from lab.benchmark.splits import SPLITS, SceneSpec, default_cache, scene_dir, synth_command

REPO = Path(__file__).resolve().parents[2]


def test_methods_registry():
    assert {"geometry", "geometry-noisy"} <= set(METHODS)
    assert METHODS["geometry"].variant == "clean" and METHODS["geometry-noisy"].variant == "noisy"
    assert METHODS["geometry"].worker_args == ("--method", "geometry")
    assert [m.name for m in resolve("geometry-noisy, geometry")] == ["geometry-noisy", "geometry"]
    assert resolve(None) == [m for m in METHODS.values() if m.default]
    with pytest.raises(KeyError, match="unknown method"):
        resolve("geometry,nope")
    oracle = Method("oracle", ("--instances", "{scene}/gt/instances"))
    assert oracle.args_for(Path("/s")) == ["--instances", "/s/gt/instances"]
    with pytest.raises(ValueError):
        Method("x", (), variant="blurry")


def test_splits_are_fixed_disjoint_and_mix_presets():
    val, test = SPLITS["val"], SPLITS["test"]
    assert len(val) >= 10 and len(test) >= 10
    assert not {s.seed for s in val} & {s.seed for s in test}
    for split in (val, test):
        assert len({s.preset for s in split[:2]}) == 2  # a two-scene smoke run sees two kinds
        assert len({s.preset for s in split}) >= 4
    if importlib.util.find_spec("lab.synth.presets"):
        from lab.synth.presets import PRESETS

        assert {s.preset for s in val + test} <= set(PRESETS)


def test_scene_cache_names_and_generator_command(tmp_path, monkeypatch):
    spec = SceneSpec(1000, "simple")
    assert scene_dir(tmp_path, "val", spec, False, None, []) == tmp_path / "val" / "1000-simple"
    noisy = scene_dir(tmp_path, "val", spec, True, 12, ["--size", "160x120"])
    assert noisy.parent == tmp_path / "val" and noisy.name.startswith("1000-simple-noisy-f12-x")
    assert noisy != scene_dir(tmp_path, "val", spec, True, 12, ["--size", "320x240"])
    cmd = synth_command(tmp_path / "o", spec, True, 12, ["--size", "160x120"])
    assert cmd[:4] == [sys.executable, "-m", "lab", "synth"]
    assert cmd[4:] == [str(tmp_path / "o"), "--seed", "1000", "--preset", "simple",
                       "--depth-noise", "--frames", "12", "--size", "160x120"]
    monkeypatch.setenv("AIRPLANES_CACHE", str(tmp_path / "c"))
    assert default_cache() == tmp_path / "c"
    monkeypatch.delenv("AIRPLANES_CACHE")
    assert default_cache().name == "synth"


def test_a_scene_another_run_finished_meanwhile_is_kept(tmp_path, monkeypatch):
    """Two benchmark runs generating one scene at once: the later one must not replace the folder
    the earlier one's worker may already be reading."""
    import lab.benchmark.splits as splits

    spec = SceneSpec(1000, "simple")
    final = scene_dir(tmp_path, "val", spec, False, None, [])
    script = ("import pathlib, sys\n"
              "for d, tag in ((pathlib.Path(sys.argv[1]), 'ours'), "
              "(pathlib.Path(sys.argv[2]), 'theirs')):\n"
              "    (d / 'gt').mkdir(parents=True, exist_ok=True)\n"
              "    (d / 'camera-intrinsics.txt').write_text(tag)\n"
              "    (d / 'gt' / 'planes_mesh.ply').write_text(tag)\n")
    monkeypatch.setattr(splits, "synth_command",
                        lambda out, *a: [sys.executable, "-c", script, str(out), str(final)])
    got = splits.ensure_scene(tmp_path, "val", spec)
    assert got == final and (final / "camera-intrinsics.txt").read_text() == "theirs"
    assert [p.name for p in final.parent.iterdir()] == [final.name]  # our partial copy is gone


def _row(method, chamfer, ok=True, seconds=2.0):
    row = {"method": method, "ok": ok}
    if ok:
        row.update(geometry={"chamfer": chamfer, "f1": 50.0},
                   segmentation={"voi": 1.0, "ri": 0.9, "sc": 0.5},
                   planar={"fidelity": 3.0, "accuracy": 4.0, "chamfer": 3.5}, seconds=seconds,
                   stage_seconds={"fusion": seconds / 2, "grouping": seconds / 2})
    return row


def test_summary_means_metrics_and_takes_median_seconds():
    methods = resolve("geometry,geometry-noisy")
    rows = [_row("geometry", 2.0, seconds=1.0), _row("geometry", 4.0, seconds=3.0),
            _row("geometry", 0, ok=False), _row("geometry-noisy", 5.0, seconds=10.0)]
    summary = cli.summarise(rows, methods)
    g = summary["geometry"]
    assert g["geometry.chamfer"] == 3.0 and g["scored"] == 2 and g["failed"] == 1
    assert g["median_seconds"] == 2.0
    assert g["median_stage_seconds"] == {"fusion": 1.0, "grouping": 1.0}
    table = cli.format_tables(summary)
    lines = table.splitlines()
    assert lines[0].startswith(
        "| method | scenes | chamfer ↓ | F1 ↑ | VOI ↓ | RI ↑ | SC ↑ | fidelity ↓ | accuracy ↓")
    assert ("| geometry | 2 (1 failed) | 3.00 | 50.00 | 1.000 | 0.900 | 0.500 | 3.00 | 4.00 | 3.50 "
            "| 2.0 |") in lines
    assert "| method | fusion | grouping |" in table


def test_summary_pools_kinds_over_scenes_and_prints_them():
    methods = resolve("geometry")
    plane = {"kind": "wall", "group": "walls", "vertices": 100, "largest": 1.0}
    rows = [_row("geometry", 2.0), _row("geometry", 2.0)]
    rows[0]["kinds"] = {"planes": [{**plane, "id": 1, "iou": 0.9}, {**plane, "id": 2, "iou": 0.3},
                                   {**plane, "id": 0, "kind": "floor", "group": "floor",
                                    "iou": 1.0}]}
    rows[1]["kinds"] = {"planes": [{**plane, "id": 1, "iou": 0.6}]}
    summary = cli.summarise(rows, methods)
    walls = summary["geometry"]["kinds"]["walls"]
    assert walls["planes"] == 3 and walls["iou"] == pytest.approx(0.6)
    assert walls["matched"] == pytest.approx(2 / 3)
    assert "| geometry | 0.600 (3) | 1.000 (1) |" in cli.format_tables(summary)


def test_json_is_rewritten_whole_after_each_row(tmp_path):
    out = tmp_path / "run.json"
    methods = resolve("geometry")
    rows = [_row("geometry", 2.0)]
    cli._write_json(str(out), {"split": "val"}, rows, methods, 0.0, complete=False)
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and len(doc["rows"]) == 1 and doc["split"] == "val"
    rows.append(_row("geometry", 4.0))
    cli._write_json(str(out), {"split": "val"}, rows, methods, 0.0, complete=True)
    doc = json.loads(out.read_text())
    assert doc["complete"] is True and doc["summary"]["geometry"]["geometry.chamfer"] == 3.0
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]  # no partial file left


def test_bad_method_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--split", "val", "--methods", "nope"])
    assert exc.value.code == 2 and "unknown method" in capsys.readouterr().err


def test_a_failed_worker_run_is_reported_not_raised(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.json").write_text("{}")  # a stale result must not be taken for this run's
    run = cli.run_worker(METHODS["geometry"], tmp_path / "no-such-scene", out, timeout=120)
    assert not run["ok"] and "not found" in run["error"] and run["report"] is None


@pytest.mark.slow
def test_two_scene_smoke_run(tmp_path):
    out = tmp_path / "bench.json"
    cmd = [sys.executable, "-m", "lab", "benchmark", "--split", "val", "--scenes", "2",
           "--frames", "12", "--synth-args=--size 160x120 --renderer raster --gt-spacing 0.04",
           "--points", "50000", "--cache", str(tmp_path / "cache"),
           "--methods", "geometry,geometry-noisy,airplanes", "--json", str(out)]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stdout + r.stderr[-3000:]
    assert "| method | scenes | chamfer ↓ |" in r.stdout
    assert "| geometry | 2 |" in r.stdout and "| geometry-noisy | 2 |" in r.stdout
    doc = json.loads(out.read_text())
    assert "| airplanes | 2 |" in r.stdout
    assert len(doc["rows"]) == 6 and all(row["ok"] for row in doc["rows"])
    for row in doc["rows"]:
        for _, group, key, _ in cli.COLUMNS:
            assert math.isfinite(row[group][key]), (row["scene"], row["method"], group, key)
        assert row["seconds"] > 0 and row["stage_seconds"]
    noisy = [r for r in doc["rows"] if r["method"] == "geometry-noisy"]
    assert all(Path(r["scene_dir"], "gt", "depth_clean").is_dir() for r in noisy)
    # A second run reuses the cached scenes (nothing generated again).
    r2 = subprocess.run(cmd[:-4] + ["--methods", "geometry", "--scenes", "1"], cwd=REPO,
                        capture_output=True, text=True, timeout=600, check=False)
    assert r2.returncode == 0 and "generating" not in r2.stderr


def test_rescore_reproduces_the_workers_grouping_and_reports_a_broken_row(tmp_path,
                                                                           box_room_capture):
    """Regrouping a saved result with unchanged code gives the worker's own scores; a row whose
    result folder lost its mesh.ply fails alone (exit 1)."""
    from lab.evaluate import evaluate_scene
    from tests.core.test_metrics import box_room_scene

    scene = box_room_scene(tmp_path, box_room_capture)
    rows = []
    for name in ("a", "b"):
        out = tmp_path / "results" / name
        run = cli.run_worker(METHODS["geometry"], scene, out, timeout=300)
        assert run["ok"], run["error"]
        r = evaluate_scene(out, scene, n_points=20_000)
        rows.append({"split": "val", "scene": name, "seed": len(rows), "preset": "box",
                     "method": "geometry", "variant": "clean", "ok": True,
                     "scene_dir": str(scene), "result_dir": str(out),
                     "segmentation": r["segmentation"], "planar": r["planar"]})
    (tmp_path / "results" / "b" / "mesh.ply").unlink()
    run_json = tmp_path / "run.json"
    run_json.write_text(json.dumps({"split": "val", "settings": {"points": 20_000, "seed": 0},
                                    "rows": rows}))
    out = tmp_path / "after.json"
    r = subprocess.run([sys.executable, "-m", "lab.benchmark.rescore", str(run_json), str(out),
                        "--results", str(tmp_path / "regrouped")], cwd=REPO,
                       capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 1, r.stdout + r.stderr
    doc = json.loads(out.read_text())
    good, bad = doc["rows"]
    assert good["ok"] and not bad["ok"] and "mesh.ply" in bad["error"]
    assert good["segmentation"]["voi"] == pytest.approx(rows[0]["segmentation"]["voi"], abs=1e-9)
    assert good["planar"]["chamfer"] == pytest.approx(rows[0]["planar"]["chamfer"], abs=1e-9)
    assert (tmp_path / "regrouped" / "val" / "geometry" / "scene" / "planar_mesh.ply").is_file()
    assert "| geometry | 1 (1 failed) |" in r.stdout and "walls" in r.stdout
    # One folder, no ground truth needed: the same planes, with colours and the report.
    folder = tmp_path / "folder"
    r = subprocess.run([sys.executable, "-m", "lab.benchmark.rescore", "--folder",
                        rows[0]["result_dir"], str(scene), str(folder)], cwd=REPO,
                       capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stderr
    planes = json.loads((folder / "planes.json").read_text())["planes"]
    n = len(json.loads((Path(rows[0]["result_dir"]) / "planes.json").read_text())["planes"])
    assert len(planes) == n and all(len(p["color"]) == 3 for p in planes)
    assert (folder / "report.json").is_file() and (folder / "planar_mesh.ply").is_file()


def test_rescore_set_reads_config_fields_and_refuses_unknown_names():
    """``rescore --set NAME=VALUE`` gives typed config overrides (the colour split for
    geometry-only, as the #22 rows were made); a name that is no config field stops the run."""
    from lab.benchmark.rescore import parse_overrides

    got = parse_overrides(["color_split_geometry=true", "color-split-delta=12", "cues=oracle"])
    assert got == {"color_split_geometry": True, "color_split_delta": 12, "cues": "oracle"}
    from core.config import ReconstructionConfig

    assert ReconstructionConfig(method="geometry", **got).color_split_params() is not None
    assert ReconstructionConfig(method="geometry").color_split_params() is None
    assert ReconstructionConfig(method="airplanes").color_split_params() is not None
    with pytest.raises(SystemExit, match="no_such_field"):
        parse_overrides(["no_such_field=1"])
