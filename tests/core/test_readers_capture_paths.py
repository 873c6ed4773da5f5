"""The path resolver of the newer readers: paths as tools write them in capture files."""

from __future__ import annotations

import pytest

from core.errors import CaptureError
from core.readers.capture_paths import IMAGE_SUFFIXES, resolve_capture_path
from core.readers.common import outside_paths_allowed


@pytest.fixture()
def root(tmp_path):
    (tmp_path / "images").mkdir()
    for name in ("0001.jpg", "IMG_0002.JPG", "frame.0003.png"):
        (tmp_path / "images" / name).write_bytes(b"x")
    return tmp_path


@pytest.mark.parametrize("value, expected", [
    ("images/0001.jpg", "images/0001.jpg"),
    ("images\\0001.jpg", "images/0001.jpg"),  # Windows separators
    (".\\images\\0001.jpg", "images/0001.jpg"),
    ("./images/0001", "images/0001.jpg"),  # no extension
    ("images/IMG_0002", "images/IMG_0002.JPG"),  # upper-case extension on disk
    ("images/img_0002.jpg", "images/IMG_0002.JPG"),  # another case than on disk
    ("images/frame.0003", "images/frame.0003.png"),  # a dot that is not an extension
])
def test_paths_as_tools_write_them(root, value, expected):
    assert resolve_capture_path(root, value, "x.json", IMAGE_SUFFIXES) == root / expected


def test_bad_paths_name_the_file(root):
    with pytest.raises(CaptureError, match=r"x.json \(frame 3\): missing file .*0009"):
        resolve_capture_path(root, "images/0009", "x.json (frame 3)", IMAGE_SUFFIXES)
    with pytest.raises(CaptureError, match="outside the capture folder"):
        resolve_capture_path(root / "images", "..\\..\\etc\\passwd", "x.json")
    with pytest.raises(CaptureError, match="outside the capture folder"):
        resolve_capture_path(root / "images", str(root / "elsewhere.jpg"), "x.json")  # absolute
    with outside_paths_allowed(True):  # --allow-outside-paths
        assert resolve_capture_path(root / "images", "../images/0001.jpg", "x.json") == \
            root / "images" / ".." / "images" / "0001.jpg"
    with pytest.raises(CaptureError, match="absolute Windows path"):
        resolve_capture_path(root, "C:\\Users\\me\\0001.jpg", "x.json")
    with pytest.raises(CaptureError, match="expected a file name"):
        resolve_capture_path(root, 12, "x.json")
