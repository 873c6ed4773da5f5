"""Record3D ``.r3d`` files, as the app shares them: a zip of a Record3D export.

::

    metadata        the JSON of :mod:`core.readers.record3d` (no extension)
    rgbd/<i>.jpg    colour
    rgbd/<i>.depth  LZFSE-compressed float32 depth (metres)
    rgbd/<i>.conf   LZFSE-compressed uint8 confidence (ARKit's 0, 1, 2)
    icon, sound.aac ...  not read

The members the reader needs (and nothing else) are extracted once into the capture's cache
(:mod:`core.readers.cache`), into a temporary folder renamed when complete, then read as a
Record3D folder. A member name that is not one of these, or a zip that does not open, is
refused naming the file. Decoding the depth needs an LZFSE decoder (PyPI ``pyliblzfse``); without
one the capture is colour-only, with a warning saying what to install.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import zipfile
from dataclasses import replace
from pathlib import Path

from ..capture import Capture
from ..errors import CaptureError
from . import record3d
from .cache import capture_cache

LOOKS_FOR = "a .r3d file (Record3D's shared export, a zip)"
_MEMBER = re.compile(r"^(metadata(\.json)?|rgbd/\d+\.(jpg|jpeg|depth|conf|png|exr))$",
                     re.IGNORECASE)


def looks_like(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() == ".r3d"


def _members(path: Path, archive: zipfile.ZipFile) -> list[zipfile.ZipInfo]:
    wanted = [m for m in archive.infolist()
              if not m.is_dir() and _MEMBER.match(m.filename.replace("\\", "/"))]
    names = {m.filename.replace("\\", "/").lower() for m in wanted}
    if not names & {"metadata", "metadata.json"}:
        raise CaptureError(f"{path}: not a Record3D export (no 'metadata' in the zip)")
    return wanted


def _extract(path: Path) -> Path:
    """The folder holding ``path``'s extracted members, made once per file version."""
    st = path.stat()
    key = f"{path.resolve()}|{st.st_size}|{st.st_mtime_ns}"
    out = capture_cache(path) / f"r3d-{hashlib.sha1(key.encode()).hexdigest()[:12]}"
    if out.is_dir():
        return out
    try:
        archive = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise CaptureError(f"{path}: cannot open the .r3d file as a zip ({exc})") from None
    with archive:
        members = _members(path, archive)
        need = sum(m.file_size for m in members)
        out.parent.mkdir(parents=True, exist_ok=True)
        free = shutil.disk_usage(out.parent).free
        if need > free * 0.9:
            raise CaptureError(f"{path}: extracting needs {need / 2**30:.1f} GiB, the cache at "
                               f"{out.parent} has {free / 2**30:.1f} GiB free; set "
                               "AIRPLANES_CACHE_DIR to a larger disk")
        tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            for m in members:
                target = tmp / m.filename.replace("\\", "/")
                target.parent.mkdir(parents=True, exist_ok=True)
                with archive.open(m) as src, open(target, "wb") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
            os.replace(tmp, out)
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            if out.is_dir():  # another process finished the same extraction first
                return out
            raise CaptureError(f"{path}: cannot extract ({exc})") from None
    return out


def read(path: Path) -> Capture:
    folder = _extract(path)
    try:
        capture = record3d.read(folder)
    except CaptureError as exc:  # name the .r3d the user gave, then the member
        raise CaptureError(f"{path}: {exc}") from None
    return replace(capture, root=path, format="record3d",
                   metadata={**capture.metadata, "source": str(path), "extracted": str(folder)})
