"""#16's fuzzing harness (tests/core/test_fuzz_inputs.py) over the readers of #18: each capture,
written by its reader test, damaged at random (files deleted, JSON values changed, text and bytes
mutated, images resized or re-encoded), gives a capture or a clear error, never a traceback or a
hang. ``AIRPLANES_FUZZ_EXAMPLES=500`` runs more cases; ``AIRPLANES_FUZZ_REPORT=FILE`` writes the
outcome counts."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from core.errors import AirPlanesError  # noqa: E402
from core.readers import read_capture  # noqa: E402
from tests.core.test_fuzz_inputs import (  # noqa: E402, F401 (_report: the counts' JSON)
    FUZZ,
    _count,
    _load_frames,
    _report,
    mutate_folder,
    no_hang,
    scratch,
)

FORMATS = ["tum", "replica", "polycam", "arkitscenes", "metashape", "realitycapture", "r3d"]


@pytest.fixture(scope="module")
def new_captures(tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """format -> (folder to copy and mutate, the path inside it to read)."""
    from tests.core import test_readers_arkitscenes as arkitscenes
    from tests.core import test_readers_metashape as metashape
    from tests.core import test_readers_polycam as polycam
    from tests.core import test_readers_realitycapture as rc
    from tests.core import test_readers_record3d_zip as r3d
    from tests.core import test_readers_replica as replica
    from tests.core import test_readers_tum as tum

    root = tmp_path_factory.mktemp("fuzz-new-captures")
    tum.write_tum(root / "tum" / "rgbd_dataset_freiburg3_x")
    replica.write_replica(root / "replica" / "room0")
    polycam.write_polycam(root / "polycam")
    arkitscenes.write_arkitscenes(root / "arkitscenes")
    metashape.write_xml(root / "metashape")
    rc.write_rc(root / "realitycapture")
    r3d.write_r3d(root / "r3d" / "Room.r3d")
    return {"tum": (root / "tum", "rgbd_dataset_freiburg3_x"),
            "replica": (root / "replica", "room0"), "polycam": (root / "polycam", "."),
            "arkitscenes": (root / "arkitscenes", arkitscenes.VIDEO),
            "metashape": (root / "metashape", "cameras.xml"),
            "realitycapture": (root / "realitycapture", "."),
            "r3d": (root / "r3d", "Room.r3d")}


@FUZZ
@given(data=st.data(), fmt=st.sampled_from(FORMATS))
def test_new_readers_give_a_capture_or_a_clear_error(new_captures, fmt, data, monkeypatch):
    folder, inside = new_captures[fmt]
    with scratch() as tmp:
        monkeypatch.setenv("AIRPLANES_CACHE_DIR", str(tmp / "cache"))
        root = Path(shutil.copytree(folder, tmp / fmt))
        what = mutate_folder(root, data.draw)
        try:
            with no_hang(f"{fmt}: {what}"):
                _load_frames(read_capture(root / inside))
            _count(f"reader {fmt}", "read")
        except AirPlanesError as exc:
            assert str(exc), what
            _count(f"reader {fmt}", "clear error")
