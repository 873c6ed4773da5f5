"""Folders a killed run left behind, and how the next run knows they were that run's.

A run that writes folders it cannot always remove itself (a SIGKILL gives it no chance: the
online mode's partial folders, ``python -m lab synth``'s staging folder) puts an owner marker in
each: its pid, the host and the process's start time. A later run removes such a folder only when
the marker is there, names this host, and its owner is dead (no such pid, or the pid now belongs to
a process started at another time). Anything without a readable marker is left alone.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
from pathlib import Path

OWNER_MARKER = ".airplanes-owner.json"


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks since boot (Linux ``/proc``), else None."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def owner_record(kind: str, **extra: str) -> dict:
    """What a marker holds for this process (``extra``: what the kind needs to clean up)."""
    return {"kind": kind, "pid": os.getpid(), "host": socket.gethostname(),
            "started": _start_time(os.getpid()), **extra}


def mark_owner(folder: Path, kind: str, **extra: str) -> None:
    """Write the owner marker of this process into ``folder``."""
    with open(folder / OWNER_MARKER, "w", encoding="utf-8") as fh:
        json.dump(owner_record(kind, **extra), fh)


def read_owner(folder: Path) -> dict | None:
    try:
        with open(folder / OWNER_MARKER, encoding="utf-8") as fh:
            owner = json.load(fh)
    except (OSError, ValueError, RecursionError):
        return None
    ok = isinstance(owner, dict) and isinstance(owner.get("pid"), int) and owner["pid"] > 0
    return owner if ok else None


def owner_alive(owner: dict) -> bool:
    """Whether the process a marker names still runs (True when that cannot be known)."""
    if owner.get("host") != socket.gethostname():
        return True  # another machine's (a shared folder): not ours to judge
    pid = owner["pid"]
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's), or the system cannot say
    started = owner.get("started")
    now = _start_time(pid)
    return started is None or now is None or now == started  # a reused pid: not the owner


def dead_owned(folder: Path, kinds: tuple[str, ...]) -> dict | None:
    """``folder``'s marker when it is of one of ``kinds`` and its owner is dead, else None."""
    owner = read_owner(folder) if folder.is_dir() and not folder.is_symlink() else None
    if owner is None or owner.get("kind") not in kinds or owner_alive(owner):
        return None
    return owner


def remove_dead_owned(folders, kind: str) -> list[str]:
    """Remove each of ``folders`` whose marker is of ``kind`` and whose owner is dead; return
    their names."""
    removed = []
    for folder in folders:
        if dead_owned(folder, (kind,)) is not None:
            shutil.rmtree(folder, ignore_errors=True)
            if not folder.exists():
                removed.append(folder.name)
    return removed


def clean_stale_partials(partials: Path) -> list[str]:
    """The online mode's partial folders (and their staged copies) that a killed run left in
    ``partials``; the caller holds the output folder's lock."""
    if not partials.is_dir() or partials.is_symlink():
        return []
    return remove_dead_owned(sorted(partials.iterdir()), "online-partial")
