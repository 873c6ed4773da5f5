"""Every bad input a clear message (issue #16): the worker, the readers, the polygons command and
the Blender import's reader refuse with an error naming the file, frame or flag; no traceback."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.cli.reconstruct import parse_config
from core.depth.sensor import load_color_for_depth, load_depth
from core.errors import CaptureError, OutputError
from core.readers import read_capture
from core.readers.common import outside_paths_allowed
from core.results.ply import read_ply, write_ply
from core.results.writer import CHECKPOINT_ENV, ResultWriter
from tests.box_room import SIZE


def run(repo_root, *args, timeout=600) -> tuple[subprocess.CompletedProcess, list[dict]]:
    proc = subprocess.run([sys.executable, "-m", "core", *map(str, args)], cwd=repo_root,
                          capture_output=True, text=True, timeout=timeout)
    lines = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    return proc, lines


def _error(proc, lines) -> str:
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and lines[-1]["type"] == "error"
    assert "internal error" not in lines[-1]["message"]
    return lines[-1]["message"]


@pytest.fixture()
def capture(box_room_capture, tmp_path) -> Path:
    """A copy of the box room to damage."""
    return Path(shutil.copytree(box_room_capture, tmp_path / "capture"))


# The worker, end to end.

def test_out_naming_a_file_or_another_folder(repo_root, box_room_capture, tmp_path):
    (tmp_path / "taken").write_text("x")
    message = _error(*run(repo_root, "reconstruct", box_room_capture, "--out", tmp_path / "taken"))
    assert "is a file" in message and str(tmp_path / "taken") in message
    assert (tmp_path / "taken").read_text() == "x"


def test_a_concurrent_run_into_the_same_out_is_refused(repo_root, box_room_capture, tmp_path):
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "core", "reconstruct", str(box_room_capture),
                              "--out", str(out), "--method", "geometry", "--max-keyframes", "2"],
                             cwd=repo_root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=dict(os.environ, **{CHECKPOINT_ENV: "staged"}))
    try:  # it stops itself just before its commit, holding the lock
        assert os.WIFSTOPPED(os.waitpid(first.pid, os.WUNTRACED)[1])
        message = _error(*run(repo_root, "reconstruct", box_room_capture, "--out", out))
        assert f"another run (pid {first.pid})" in message and str(out) in message
    finally:
        first.kill()
        first.wait()


def test_deeply_nested_json_and_outside_paths(repo_root, tmp_path):
    deep = tmp_path / "deep"
    deep.mkdir()
    (deep / "transforms.json").write_text("[" * 100_000 + "]" * 100_000)
    message = _error(*run(repo_root, "reconstruct", deep / "transforms.json", "--out",
                          tmp_path / "out"))
    assert "transforms.json" in message and "nested too deeply" in message

    evil = tmp_path / "evil"
    evil.mkdir()
    (evil / "transforms.json").write_text(json.dumps({
        "fl_x": 100, "fl_y": 100, "cx": 32, "cy": 24, "w": 64, "h": 48,
        "frames": [{"file_path": "../../../../etc/passwd", "transform_matrix": np.eye(4).tolist()},
                   {"file_path": "/etc/hostname", "transform_matrix": np.eye(4).tolist()}]}))
    message = _error(*run(repo_root, "reconstruct", evil, "--out", tmp_path / "out"))
    assert "outside the capture folder" in message and "--allow-outside-paths" in message
    message = _error(*run(repo_root, "reconstruct", evil, "--out", tmp_path / "out",
                          "--allow-outside-paths"))
    assert "outside the capture" not in message  # let through, then refused as not an image


@pytest.mark.parametrize("flag", ["--voxel-size", "--max-depth", "--keyframe-translation",
                                  "--max-width", "--mlp-iterations", "--online-every",
                                  "--idle-timeout", "--scale", "--trunc-voxels", "--seed",
                                  "--memory-budget-gib", "--meanshift-bandwidth"])
def test_negative_numeric_flags_are_refused_at_parse_time(flag, capsys):
    with pytest.raises(SystemExit) as stop:
        parse_config(["capture", "--out", "x", flag, "-1"])
    assert stop.value.code == 2 and flag in capsys.readouterr().err


def test_tiny_voxel_size_is_refused_at_parse_time(capsys):
    with pytest.raises(SystemExit):
        parse_config(["capture", "--out", "x", "--voxel-size", "1e-6"])
    assert "--voxel-size: must be at least 0.005 m" in capsys.readouterr().err


# The polygons command.

def _result(folder: Path, ply_header_type: str = "int") -> Path:
    folder.mkdir()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    write_ply(folder / "planar_mesh.ply", v, [[0, 1, 2]], {"plane_id": np.zeros(3, np.int32)})
    (folder / "planes.json").write_text(json.dumps({"version": 1, "planes": [
        {"id": 0, "normal": [0, 0, 1], "offset": 0.0, "centroid": [0.3, 0.3, 0], "area": 0.5,
         "color": [1, 0, 0], "kind": "floor"}]}))
    if ply_header_type != "int":
        data = (folder / "planar_mesh.ply").read_bytes()
        (folder / "planar_mesh.ply").write_bytes(
            data.replace(b"property int plane_id", f"property {ply_header_type} plane_id".encode()))
    return folder


def test_polygons_unknown_ply_type_deep_json_and_bad_flags(repo_root, tmp_path):
    proc, _ = run(repo_root, "polygons", _result(tmp_path / "a", "int128"), "--out",
                  tmp_path / "a.json")
    assert proc.returncode == 1 and "unknown PLY property type 'int128'" in proc.stderr
    assert "Traceback" not in proc.stderr
    folder = _result(tmp_path / "b")
    (folder / "planes.json").write_text('{"planes": ' + "[" * 100_000 + "]" * 100_000 + "}")
    proc, _ = run(repo_root, "polygons", folder, "--out", tmp_path / "b.json")
    assert proc.returncode == 1 and "nested too deeply" in proc.stderr
    proc, _ = run(repo_root, "polygons", folder, "--out", tmp_path / "b.json", "--tolerance", "-1")
    assert proc.returncode == 2 and "--tolerance" in proc.stderr


def test_file_outputs_never_overwrite_a_result_and_name_a_bad_path(repo_root, tmp_path):
    """``--out RESULT/planes.json`` (polygons) or ``--mesh RESULT/planar_mesh.ply`` (nerfstudio
    frame) would replace the result's own file with another format: refused, the result intact;
    a folder or a path under a file is named as such."""
    folder = _result(tmp_path / "r")
    (folder / "report.json").write_text(json.dumps({"complete": True}))
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    (tmp_path / "file").write_text("x")
    for out, message in [(folder / "planes.json", "is a file of the result"),
                         (folder / "report.json", "is a file of the result"),
                         (tmp_path, "is a folder"), (tmp_path / "file" / "p.json", "not a folder")]:
        proc, _ = run(repo_root, "polygons", folder, "--out", out)
        assert proc.returncode == 1 and message in proc.stderr and str(out) in proc.stderr
        assert "Traceback" not in proc.stderr
    dataparser = tmp_path / "dp.json"
    dataparser.write_text(json.dumps({"transform": np.eye(4)[:3].tolist(), "scale": 1.0}))
    proc = subprocess.run([sys.executable, "-m", "core.readers.nerfstudio_frame", str(folder),
                           str(dataparser), "--out", str(tmp_path / "ns.json"), "--mesh",
                           str(folder / "planar_mesh.ply")], cwd=repo_root, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 1 and "--mesh" in proc.stderr and "file of the result" in proc.stderr
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    proc, _ = run(repo_root, "polygons", folder, "--out", folder / "polygons.json")
    assert proc.returncode == 0, proc.stderr  # a new file in the folder is fine


def test_ply_reader_names_what_is_wrong(tmp_path):
    folder = _result(tmp_path / "r")
    path = folder / "planar_mesh.ply"
    data = path.read_bytes()
    cases = {b"element vertex 3": (b"element vertex 300", "truncated"),
             b"property float x": (b"property float q", "lacks x"),
             b"element face 1": (b"element face x", "malformed header line")}
    for old, (new, message) in cases.items():
        path.write_bytes(data.replace(old, new))
        with pytest.raises(ValueError, match=message):
            read_ply(path)
    path.write_bytes(data[:-4])
    with pytest.raises(ValueError, match="truncated"):
        read_ply(path)


# Per-frame checks, by the readers and loaders the worker uses.

def test_depth_of_another_aspect_8_bit_or_wrong_unit_is_refused(capture):
    name = "frame-000003.depth.png"
    depth = cv2.imread(str(capture / name), cv2.IMREAD_UNCHANGED)
    square = cv2.resize(depth, (SIZE[0], SIZE[0]), interpolation=cv2.INTER_NEAREST)
    cases = [(square, "aspect"), ((depth // 256).astype(np.uint8), "8-bit depth"),
             (np.full_like(depth, 5), "median depth 0.005 m")]
    for image, message in cases:
        cv2.imwrite(str(capture / name), image)
        cap = read_capture(capture)
        with pytest.raises(CaptureError, match=message) as err:
            load_depth(cap, cap.frames[3])
        assert name in str(err.value)
    cv2.imwrite(str(capture / "frame-000000.depth.png"), square)  # the first frame sets the size
    with pytest.raises(CaptureError, match="frame-000000.depth.png: depth image is 160x160"):
        read_capture(capture)


def test_colour_of_another_aspect_and_missing_colour(capture):
    name = "frame-000003.color.png"
    color = cv2.imread(str(capture / name))
    cv2.imwrite(str(capture / name), cv2.resize(color, (SIZE[0], SIZE[0] // 3)))
    cap = read_capture(capture)
    with pytest.raises(CaptureError, match="aspect") as err:
        load_color_for_depth(cap.frames[3], SIZE)
    assert name in str(err.value)
    (capture / name).unlink()
    cap = read_capture(capture)
    assert cap.metadata["skipped_frames"] == ["frame-000003"]
    assert "pose but no colour image" in cap.metadata["warnings"][0]


def test_capture_paths_stay_inside_unless_allowed(tmp_path):
    from tests.core.test_readers import write_transforms

    root = write_transforms(tmp_path / "ns")
    outside = tmp_path / "outside.png"
    shutil.copy(next((root / "images" / "sub").iterdir()), outside)
    meta = json.loads((root / "transforms.json").read_text())
    meta["frames"][0]["file_path"] = "../outside.png"
    (root / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(CaptureError, match="outside the capture folder"):
        read_capture(root / "transforms.json")
    meta["frames"][0]["file_path"] = str(outside)
    (root / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(CaptureError, match="outside.png is outside the capture folder"):
        read_capture(root / "transforms.json")
    with outside_paths_allowed(True):
        assert any(f.color_path == outside for f in read_capture(root / "transforms.json").frames)


# Output faults.

def test_a_full_disk_while_writing_is_an_error_naming_the_folder(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OutputError, match="disk is full"):
        with ResultWriter(out) as writer:
            raise OSError(errno.ENOSPC, "No space left on device", str(writer.path("mesh.ply")))
    assert not out.exists()


def test_an_unwritable_parent_is_an_error(repo_root, box_room_capture):
    message = _error(*run(repo_root, "reconstruct", box_room_capture, "--out",
                          f"/proc/airplanes-{time.time_ns()}/out"))
    assert "/proc/airplanes-" in message


def test_volume_memory_estimate_does_not_wrap():
    """A capture spanning thousands of kilometres: the TSDF estimate is a Python int (int64's
    np.prod wrapped to a small or negative number and passed the budget check)."""
    from core.fusion.tsdf import estimate_volume_bytes

    dims = np.array([10**7, 10**7, 10**7], np.int64)
    assert int(np.prod(dims)) != 10**21  # what numpy alone gives: wrapped
    assert estimate_volume_bytes(dims) >= 28 * 10**21
