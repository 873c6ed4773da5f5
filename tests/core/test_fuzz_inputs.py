"""Fuzzing (issue #16): valid captures, result folders, PLY files, planes documents and worker
flags, mutated by Hypothesis; every case must end in a valid result or a clear error (an
AirPlanesError, a ValueError naming the file, exit status 1 or 2), never another exception or a
hang.

A short budget runs with the suite; the long run is
``AIRPLANES_FUZZ_EXAMPLES=500 .venv/bin/python -m pytest tests/core/test_fuzz_inputs.py
-p no:cacheprovider`` (README, Bad input and faults). Each property counts its cases and
outcomes in ``FUZZ_COUNTS`` and, with ``AIRPLANES_FUZZ_REPORT=FILE``, writes them as JSON.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import tempfile
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from core.cli import polygons as polygons_cli  # noqa: E402
from core.cli.reconstruct import parse_config  # noqa: E402
from core.config import config_fields, field_option, field_type  # noqa: E402
from core.depth.sensor import load_color_for_depth, load_depth  # noqa: E402
from core.errors import AirPlanesError  # noqa: E402
from core.imageio import load_color  # noqa: E402
from core.polygons.export import read_planes_document  # noqa: E402
from core.readers import read_capture  # noqa: E402
from core.results.ply import read_ply, write_ply  # noqa: E402
from core.results.writer import ResultWriter  # noqa: E402

EXAMPLES = int(os.environ.get("AIRPLANES_FUZZ_EXAMPLES", "15"))
HANG_SECONDS = 60
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=False,
                suppress_health_check=list(HealthCheck))
FUZZ_COUNTS: dict[str, Counter] = {}


def _count(prop: str, outcome: str) -> None:
    FUZZ_COUNTS.setdefault(prop, Counter())[outcome] += 1


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    path = os.environ.get("AIRPLANES_FUZZ_REPORT")
    if path:
        Path(path).write_text(json.dumps({k: dict(v) for k, v in FUZZ_COUNTS.items()}, indent=1))


@contextlib.contextmanager
def no_hang(what: str):
    """Fail the case (instead of the whole run stalling) when it takes over HANG_SECONDS."""
    def alarm(signum, frame):
        raise AssertionError(f"hang: {what} took over {HANG_SECONDS} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(HANG_SECONDS)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@contextlib.contextmanager
def scratch():
    folder = Path(tempfile.mkdtemp(prefix="fuzz-"))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# Mutations.

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=12)
    | st.sampled_from(["../../../../etc/passwd", "/etc/hostname", "", ".", "a\x00b"]),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                   max_size=4),
    max_leaves=12)


def _nodes(doc, path=()):
    """Every (path, value) of a JSON document."""
    yield path, doc
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(
        doc, list) else ()
    for key, value in items:
        yield from _nodes(value, path + (key,))


def mutate_json(data, draw):
    """Replace, delete or duplicate one node of a JSON document."""
    nodes = list(_nodes(data))
    path, _ = nodes[draw(st.integers(0, len(nodes) - 1))]
    if not path:
        return draw(JSON_VALUES)
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    action = draw(st.sampled_from(["replace", "delete", "duplicate", "number"]))
    key = path[-1]
    if action == "delete":
        del parent[key]
    elif action == "duplicate" and isinstance(parent, list):
        parent.insert(key, parent[key])
    elif action == "number":
        parent[key] = draw(st.sampled_from([0, -1, 1e308, -1e308, 1e-308, 2**63, float("nan"),
                                            float("inf"), 0.5, 1e6]))
    else:
        parent[key] = draw(JSON_VALUES)
    return data


def mutate_bytes(data: bytes, draw) -> bytes:
    """Truncate, flip bytes in, empty or splice one binary file."""
    action = draw(st.sampled_from(["truncate", "flip", "empty", "splice", "append"]))
    if action == "empty" or not data:
        return b""
    if action == "truncate":
        return data[:draw(st.integers(0, len(data) - 1))]
    if action == "append":
        return data + draw(st.binary(min_size=1, max_size=64))
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        at = draw(st.integers(0, len(out) - 1))
        if action == "flip":
            out[at] ^= draw(st.integers(1, 255))
        else:
            out[at:at + 4] = draw(st.binary(min_size=0, max_size=8))
    return bytes(out)


def mutate_text(text: str, draw) -> str:
    """Change one whitespace-separated token, or drop or add a line, of a text file."""
    lines = text.splitlines() or [""]
    i = draw(st.integers(0, len(lines) - 1))
    action = draw(st.sampled_from(["token", "drop", "add", "garbage"]))
    if action == "drop":
        del lines[i]
    elif action == "add":
        lines.insert(i, " ".join(draw(st.lists(st.sampled_from(
            ["0", "1", "-1", "nan", "inf", "1e308", "x", "#", "1e-308"]), max_size=6))))
    elif action == "garbage":
        lines[i] = draw(st.text(max_size=30))
    else:
        tokens = lines[i].split() or [""]
        tokens[draw(st.integers(0, len(tokens) - 1))] = draw(st.sampled_from(
            ["nan", "inf", "-inf", "0", "-1", "1e308", "abc", "", "1e-320", "99999999999"]))
        lines[i] = " ".join(tokens)
    return "\n".join(lines) + "\n"


def mutate_image(path: Path, draw) -> None:
    """Replace an image by another of a different size, aspect, depth or channel count."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        path.write_bytes(mutate_bytes(path.read_bytes(), draw))
        return
    h, w = image.shape[:2]
    action = draw(st.sampled_from(["resize", "aspect", "8bit", "16bit", "channels", "zeros",
                                   "constant"]))
    if action == "resize":
        image = cv2.resize(image, (max(1, w // 2), max(1, h // 2)))
    elif action == "aspect":
        image = cv2.resize(image, (w, max(1, h // 3)))
    elif action == "8bit":
        image = (image // 256 if image.dtype == np.uint16 else image).astype(np.uint8)
    elif action == "16bit":
        image = image.astype(np.uint16) * 257
    elif action == "channels":
        image = np.dstack([image] * 3)[..., :3] if image.ndim == 2 else image[..., 0]
    elif action == "zeros":
        image = np.zeros_like(image)
    else:
        image = np.full_like(image, draw(st.sampled_from([1, 255, 65535 % 256, 7])))
    cv2.imwrite(str(path), image)


def mutate_folder(root: Path, draw) -> str:
    """Apply one to three mutations to the files under ``root``; say which."""
    done = []
    for _ in range(draw(st.integers(1, 3))):
        files = sorted(p for p in root.rglob("*") if p.is_file())
        if not files:
            break
        path = files[draw(st.integers(0, len(files) - 1))]
        kind = draw(st.sampled_from(["content", "content", "delete"]))
        done.append(f"{kind} {path.relative_to(root)}")
        if kind == "delete":
            path.unlink()
        elif path.suffix == ".json":
            try:
                doc = json.loads(path.read_text())
            except ValueError:
                path.write_bytes(mutate_bytes(path.read_bytes(), draw))
                continue
            path.write_text(json.dumps(mutate_json(doc, draw)))
        elif path.suffix == ".txt":
            path.write_text(mutate_text(path.read_text(errors="replace"), draw))
        elif path.suffix.lower() in (".png", ".jpg", ".jpeg") and draw(st.booleans()):
            mutate_image(path, draw)
        else:
            path.write_bytes(mutate_bytes(path.read_bytes(), draw))
    return "; ".join(done)


# Captures of every format, written once, copied and mutated per case.

@pytest.fixture(scope="module")
def captures(tmp_path_factory, box_room_capture) -> dict[str, Path]:
    from tests.core import test_readers as tr

    root = tmp_path_factory.mktemp("fuzz-captures")
    seven = root / "7scenes"
    seven.mkdir()
    shutil.copy(box_room_capture / "camera-intrinsics.txt", seven)
    for i in range(3):
        for kind in ("color.png", "depth.png", "pose.txt"):
            shutil.copy(box_room_capture / f"frame-{i:06d}.{kind}", seven)
    colmap = root / "colmap"
    tr.write_colmap_model(colmap / "sparse" / "0", binary=False)
    tr.write_colmap_images(colmap / "images")
    colmap_bin = root / "colmap-bin"
    tr.write_colmap_model(colmap_bin / "sparse" / "0", binary=True)
    tr.write_colmap_images(colmap_bin / "images")
    return {"7scenes": seven, "scannet": tr.write_scannet(root / "scannet"),
            "nerfstudio": tr.write_transforms(root / "nerfstudio", depth=True),
            "colmap": colmap, "colmap-bin": colmap_bin,
            "arkit": tr.write_capture_json(root / "arkit", depth="png"),
            "record3d": tr.write_record3d(root / "record3d", depth="png")}


def _load_frames(capture) -> None:
    for frame in capture.frames[:2]:
        if frame.depth_path is not None:
            depth = load_depth(capture, frame, (64, 48))
            assert depth.shape == (48, 64) and np.all(np.isfinite(depth))
            load_color_for_depth(frame, (64, 48))
        else:
            assert load_color(frame, (64, 48)).shape == (48, 64, 3)


@FUZZ
@given(data=st.data(), fmt=st.sampled_from(["7scenes", "scannet", "nerfstudio", "colmap",
                                           "colmap-bin", "arkit", "record3d"]))
def test_readers_give_a_capture_or_a_clear_error(captures, fmt, data, monkeypatch):
    with scratch() as tmp:
        monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp / "cache"))
        root = Path(shutil.copytree(captures[fmt], tmp / fmt))
        what = mutate_folder(root, data.draw)
        try:
            with no_hang(f"{fmt}: {what}"):
                _load_frames(read_capture(root))
            _count(f"reader {fmt}", "read")
        except AirPlanesError as exc:
            assert str(exc), what
            _count(f"reader {fmt}", "clear error")


# PLY files and planes documents: the result folder's two files, and the polygons command.

def _result_folder(folder: Path) -> Path:
    folder.mkdir(parents=True)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [0, 1, 1]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 5], [0, 5, 4]])
    write_ply(folder / "planar_mesh.ply", v, f, {"plane_id": np.array([0, 0, 0, 0, 1, 1],
                                                                      np.int32),
                                                 "red": np.full(6, 200, np.uint8)})
    planes = [{"id": 0, "normal": [0, 0, 1], "offset": 0.0, "centroid": [0.5, 0.5, 0],
               "area": 1.0, "vertex_count": 4, "color": [1, 0, 0], "kind": "floor"},
              {"id": 1, "normal": [1, 0, 0], "offset": 0.0, "centroid": [0, 0.5, 0.5],
               "area": 0.5, "vertex_count": 2, "color": [0, 1, 0], "kind": "wall"}]
    (folder / "planes.json").write_text(json.dumps({"version": 1, "up": [0, 0, 1],
                                                    "planes": planes}))
    (folder / "report.json").write_text(json.dumps({"complete": True}))
    return folder


@FUZZ
@given(data=st.data())
def test_ply_reader_gives_a_mesh_or_a_clear_error(data):
    with scratch() as tmp:
        path = _result_folder(tmp / "r") / "planar_mesh.ply"
        raw = path.read_bytes()
        header_end = raw.index(b"end_header\n")
        if data.draw(st.booleans()):  # the header, line by line
            header = mutate_text(raw[:header_end].decode(), data.draw).encode()
            path.write_bytes(header + raw[header_end:])
        else:
            path.write_bytes(mutate_bytes(raw, data.draw))
        try:
            with no_hang("read_ply"):
                v, f, attrs = read_ply(path)
            assert v.shape[1] == 3 and f.shape[1] == 3 and (not len(f) or f.max() < len(v))
            _count("ply reader", "read")
        except ValueError as exc:
            assert str(path) in str(exc)
            _count("ply reader", "clear error")


@FUZZ
@given(data=st.data())
def test_polygons_command_gives_a_document_or_a_clear_error(data):
    with scratch() as tmp:
        folder = _result_folder(tmp / "r")
        what = mutate_folder(folder, data.draw)
        out = tmp / "planes-out.json"
        args = [str(folder), "--out", str(out)] + (["--close-gaps"] if data.draw(
            st.booleans()) else [])
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err), \
                no_hang(f"polygons: {what}"):
            code = polygons_cli.main(args)
        assert code in (0, 1), what
        if code == 0:
            read_planes_document(out)  # what it wrote reads back and validates
        else:
            assert err.getvalue().startswith("error: ") and "Traceback" not in err.getvalue()
        _count("polygons command", "document" if code == 0 else "clear error")


@pytest.mark.parametrize("plane_id", [1e308, -1e308, -1, 2**31])
def test_polygons_command_refuses_a_plane_id_out_of_range(plane_id):
    """Found by the fuzzer: an id of 1e308 overflowed numpy's bincount with a traceback."""
    with scratch() as tmp:
        folder = _result_folder(tmp / "r")
        meta = json.loads((folder / "planes.json").read_text())
        meta["planes"][0]["id"] = plane_id
        (folder / "planes.json").write_text(json.dumps(meta))
        err = io.StringIO()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = polygons_cli.main([str(folder), "--out", str(tmp / "out.json")])
        assert code == 1
        assert err.getvalue().startswith("error: ") and "is not an id" in err.getvalue()
        assert not (tmp / "out.json").exists()


@FUZZ
@given(data=st.data())
def test_planes_document_reader(data):
    with scratch() as tmp:
        out = tmp / "doc.json"
        folder = _result_folder(tmp / "r")
        with contextlib.redirect_stdout(io.StringIO()):
            assert polygons_cli.main([str(folder), "--out", str(out)]) == 0
        doc = json.loads(out.read_text())
        out.write_text(json.dumps(mutate_json(doc, data.draw)))
        try:
            read_planes_document(out)
            _count("planes document reader", "read")
        except ValueError as exc:
            assert str(out) in str(exc)
            _count("planes document reader", "clear error")


# The result writer over mutated earlier results.

@FUZZ
@given(data=st.data())
def test_result_writer_over_a_damaged_earlier_result(data):
    with scratch() as tmp:
        out = tmp / "out"
        with ResultWriter(out) as w:
            w.write_json("report.json", {"complete": True})
            w.write_json("planes.json", {"planes": []})
            w.commit()
        (out / "notes.txt").write_text("mine")
        mutate_folder(out, data.draw)
        before = {p.name: p.read_bytes() for p in out.iterdir()
                  if p.name not in ("report.json", "planes.json", ".airplanes-result.json")}
        try:
            with ResultWriter(out) as w:
                w.write_json("report.json", {"complete": True, "new": 1})
                w.commit()
        except AirPlanesError:
            _count("result writer", "clear error")
            return
        assert json.loads((out / "report.json").read_text())["new"] == 1
        after = {p.name: p.read_bytes() for p in out.iterdir()}
        assert all(after.get(k) == v for k, v in before.items())  # nothing else lost
        _count("result writer", "committed")


# The worker's flags.

def _flag_values(f):
    kind, opt = field_type(f), field_option(f)
    if kind is bool:
        return st.sampled_from([[f"--{f.name.replace('_', '-')}"],
                                [f"--no-{f.name.replace('_', '-')}"]])
    values = ["-1", "0", "1", "nan", "inf", "-inf", "1e308", "1e-300", "abc", "",
              "99999999999999999999999", "0x10", "1_000", " 2 "]
    if opt.choices:
        values += [c[0] for c in opt.choices] + ["AUTO", "none"]
    bounds = [x for x in (opt.min, opt.max) if x is not None]
    values += [repr(b) for b in bounds] + [repr(b * 1.0000001 + 1e-12) for b in bounds]
    return st.sampled_from(values).map(lambda v: [f"--{f.name.replace('_', '-')}", v])


FLAGS = st.lists(st.sampled_from(config_fields()).flatmap(_flag_values), max_size=6)


@FUZZ
@given(flags=FLAGS)
def test_worker_flags_parse_or_exit_2(flags):
    argv = ["capture", "--out", "out"] + [x for pair in flags for x in pair]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            _, config = parse_config(argv)
    except SystemExit as stop:
        assert stop.code == 2 and "error:" in err.getvalue(), argv
        _count("worker flags", "usage error (2)")
        return
    assert parse_config(["capture", "--out", "out", *config.to_argv()])[1] == config
    assert isinstance(config.memory_budget_bytes(), int) and config.memory_budget_bytes() >= 0
    _count("worker flags", "parsed")
