"""Nothing lost: commands delete only what they wrote (issue #16)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

from lab.synth.generate import generate_scene


def run_worker(repo_root, *args, env=None) -> tuple[subprocess.CompletedProcess, list[dict]]:
    proc = subprocess.run([sys.executable, "-m", "core", "reconstruct", *map(str, args)],
                          cwd=repo_root, capture_output=True, text=True, timeout=600, env=env)
    return proc, [json.loads(line) for line in proc.stdout.splitlines()]


def _keep(out):
    """A user's files inside the online mode's partials folder."""
    (out / "partials" / "00002").mkdir(parents=True)
    (out / "partials" / "notes.txt").write_text("mine")
    (out / "partials" / "00002" / "kept.txt").write_text("mine too")


def _kept(out) -> bool:
    return ((out / "partials" / "notes.txt").read_text() == "mine"
            and (out / "partials" / "00002" / "kept.txt").read_text() == "mine too")


def test_online_failing_before_it_starts_keeps_the_users_partials(repo_root, tmp_path):
    out = tmp_path / "out"
    _keep(out)
    proc, lines = run_worker(repo_root, tmp_path / "no-such-capture", "--out", out, "--online")
    assert proc.returncode == 1 and lines[-1]["type"] == "error", proc.stderr[-2000:]
    assert _kept(out)
    assert sorted(p.name for p in (out / "partials").iterdir()) == ["00002", "notes.txt"]


def test_online_run_removes_only_the_partials_it_wrote(repo_root, box_room_capture, tmp_path):
    out = tmp_path / "out"
    _keep(out)
    proc, lines = run_worker(repo_root, box_room_capture, "--out", out, "--online",
                             "--online-every", 2, "--max-keyframes", 4)
    assert proc.returncode == 0, proc.stderr[-2000:]
    announced = [m["partial"]["out"] for m in lines if "partial" in m]
    assert announced and str(out / "partials" / "00002") not in announced  # not overwritten
    assert _kept(out)
    assert sorted(p.name for p in (out / "partials").iterdir()) == ["00002", "notes.txt"]
    assert (out / "planes.json").is_file()


def test_synth_regenerating_keeps_files_it_did_not_write(tmp_path):
    out = tmp_path / "scene"
    args = dict(preset="simple", size=(32, 24), renderer="raster")
    generate_scene(out, 1, frames=3, **args)
    (out / "notes.txt").write_text("mine")
    (out / "gt" / "labels.csv").write_text("mine too")
    report = generate_scene(out, 2, frames=2, **args)
    assert (out / "notes.txt").read_text() == "mine"
    assert (out / "gt" / "labels.csv").read_text() == "mine too"
    assert not (out / "frame-000002.pose.txt").exists()  # the old scene's own extra frame: gone
    assert set(report["files"]) <= {p.relative_to(out).as_posix() for p in out.rglob("*")
                                    if p.is_file()}
    assert json.loads((out / "gt" / "report.json").read_text())["seed"] == 2


def test_synth_refuses_a_folder_that_is_not_a_scene_before_rendering(tmp_path, capsys):
    from lab.synth.cli import main as synth_main

    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    (tmp_path / "file").write_text("x")
    for out in (tmp_path / "mine", tmp_path / "file"):
        start = time.monotonic()  # rendering 400 frames first took minutes
        assert synth_main([str(out), "--seed", "1", "--frames", "400", "--renderer", "raster"]) == 1
        assert "is not a synthetic scene" in capsys.readouterr().err
        assert time.monotonic() - start < 30
    assert (tmp_path / "mine" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "mine"]


def test_synth_flags_are_range_checked_at_parse_time(tmp_path, capsys):
    import pytest

    from lab.synth.cli import main as synth_main

    for flag, value in [("--threads", "0"), ("--samples", "-1"), ("--frames", "1"),
                        ("--gt-spacing", "nan"), ("--seed", "-3")]:
        argv = [str(tmp_path / "s"), "--seed", "1", flag, value]
        with pytest.raises(SystemExit) as stop:
            synth_main(argv)
        assert stop.value.code == 2 and f"argument {flag}: " in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_rebaking_textures_keeps_a_users_texture_named_files(repo_root, box_room_capture,
                                                             tmp_path):
    """``python -m core texture`` removes only images its earlier bake listed: a user's
    ``texture_*.png`` in the result folder stays (it removed every unlisted one)."""
    out = tmp_path / "result"
    proc, _ = run_worker(repo_root, box_room_capture, "--out", out, "--method", "geometry",
                         "--max-keyframes", 4, "--texture")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (out / "texture_mine.png").write_bytes(b"mine")
    (out / "texture_999.png").write_bytes(b"mine too")
    proc = subprocess.run([sys.executable, "-m", "core", "texture", str(out), "--texel", "0.03"],
                          cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (out / "texture_mine.png").read_bytes() == b"mine"
    assert (out / "texture_999.png").read_bytes() == b"mine too"
    listed = {p["image"] for p in json.loads((out / "textures.json").read_text())["planes"]}
    assert listed and all((out / name).is_file() for name in listed)
