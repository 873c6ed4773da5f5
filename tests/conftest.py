"""Shared fixtures: paths and small generated captures with known planes."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REDKITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def redkitchen() -> Path:
    if not REDKITCHEN.is_dir():
        pytest.skip(f"7-Scenes RedKitchen not found at {REDKITCHEN}")
    return REDKITCHEN


@pytest.fixture(scope="session")
def box_room_capture(tmp_path_factory) -> Path:
    """A 4 x 3 x 2.5 m box room with a table, as a 7-Scenes-layout capture with exact depth."""
    from tests.box_room import write_box_room_capture

    return write_box_room_capture(tmp_path_factory.mktemp("box_room"))
