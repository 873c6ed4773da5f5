"""The one way the newer readers turn a path written in a capture file into a file on disk.

Tools write paths in their own ways: Windows separators (``images\\0001.jpg``, as instant-ngp's
own sample data has), ``./`` prefixes, names without an extension, upper-case extensions
(``IMG_0001.JPG``). :func:`resolve_capture_path` accepts all of these and, through
:func:`core.readers.common.contained`, refuses a path that leads out of the capture folder
(``..``, absolute paths elsewhere) unless ``--allow-outside-paths`` is given, so a capture file
cannot make a reader open files elsewhere. Every error names ``where`` (the capture file, and
the frame).
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath

from ..errors import CaptureError
from .common import contained

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
_KNOWN_SUFFIXES = IMAGE_SUFFIXES + (".tif", ".tiff", ".exr", ".npy", ".depth", ".conf")


def _parts(value: str) -> tuple[str, ...]:
    """The path's components, whichever separator it was written with."""
    if "\\" in value or PureWindowsPath(value).drive:
        return PureWindowsPath(value).parts
    return PurePosixPath(value).parts


def _case_insensitive(folder: Path, name: str) -> Path | None:
    """``folder / name`` when it exists, else the one entry whose name matches ignoring case."""
    if (folder / name).exists():
        return folder / name
    if not folder.is_dir():
        return None
    lower = name.lower()
    matches = [p for p in folder.iterdir() if p.name.lower() == lower]
    return matches[0] if len(matches) == 1 else None


def _with_suffix(path: Path, suffixes: tuple[str, ...]) -> Path | None:
    if path.is_file():
        return path
    found = _case_insensitive(path.parent, path.name)
    if found is not None and found.is_file():
        return found
    for suffix in suffixes:
        for s in (suffix, suffix.upper()):
            candidate = path.parent / f"{path.name}{s}"
            if candidate.is_file():
                return candidate
    return None


def resolve_capture_path(root: Path, value: object, where: str,
                         suffixes: tuple[str, ...] = ()) -> Path:
    """The file a capture file names with ``value``, relative to ``root`` unless absolute.

    Separators may be ``/`` or ``\\``; a missing extension is tried with ``suffixes``; a name
    that differs only in case from the file on disk is accepted when only one file matches.
    """
    if not isinstance(value, str) or not value.strip():
        raise CaptureError(f"{where}: expected a file name, got {value!r}")
    parts = _parts(value.strip())
    windows_drive = PureWindowsPath(value).drive
    if windows_drive and not Path(value).is_absolute():
        raise CaptureError(f"{where}: '{value}' is an absolute Windows path; give the capture "
                           "with paths relative to its folder")
    absolute = Path(value).is_absolute()
    rel = [p for p in parts if p not in (".", "")]
    path = Path(*rel) if rel else Path(".")
    path = contained(Path(root), path if absolute else Path(root) / path, where)
    has_suffix = path.suffix.lower() in _KNOWN_SUFFIXES  # "frame.0001" has none
    found = _with_suffix(path, () if has_suffix else suffixes)
    if found is None:
        raise CaptureError(f"{where}: missing file {path}")
    return found
