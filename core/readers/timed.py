"""Helpers for formats whose files are matched by timestamp (TUM RGB-D, ARKitScenes).

Text lists of ``timestamp value...`` lines (``#`` comments), nearest-timestamp association as the
TUM benchmark's ``associate.py`` defines it (each pair at most ``max_difference`` seconds apart,
each entry used once, closest pairs first), and poses interpolated between the two trajectory
samples around a time (translation linearly, rotation by slerp).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import CaptureError


def read_timed_lines(path: Path, columns: int, what: str) -> list[tuple[float, list[str], int]]:
    """(timestamp, the other fields, line number) of each data line of ``path``."""
    if not path.is_file():
        raise CaptureError(f"missing file: {path}")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise CaptureError(f"{path}: cannot read ({exc})") from None
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != columns:
            raise CaptureError(f"{path}, line {number}: expected {columns} fields ({what}), got "
                               f"{len(fields)}")
        try:
            stamp = float(fields[0])
        except ValueError:
            raise CaptureError(f"{path}, line {number}: '{fields[0]}' is not a timestamp") from None
        rows.append((stamp, fields[1:], number))
    if not rows:
        raise CaptureError(f"{path}: no entries ({what})")
    return rows


def associate(a: np.ndarray, b: np.ndarray, max_difference: float) -> list[tuple[int, int]]:
    """Index pairs (i, j), a[i] and b[j] at most ``max_difference`` apart, closest first, each
    index used once; sorted by i."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) == 0 or len(b) == 0:
        return []
    order = np.argsort(b)
    sb = b[order]
    candidates = []
    for i, t in enumerate(a):  # the neighbours on either side in sorted b: O(n log n)
        k = int(np.searchsorted(sb, t))
        for j in (k - 1, k, k + 1):
            if 0 <= j < len(sb) and abs(sb[j] - t) <= max_difference:
                candidates.append((abs(sb[j] - t), i, int(order[j])))
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in sorted(candidates):
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray, at: np.ndarray,
                      max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Poses at times ``at`` from trajectory samples (``stamps`` sorted, ``poses`` (n, 4, 4)):
    (poses (m, 4, 4), ok (m,) bool). A time is ok when it lies between two samples at most
    ``max_gap`` apart, or within ``max_gap`` / 2 of the first or last one."""
    at = np.asarray(at, np.float64)
    out = np.repeat(np.eye(4)[None], len(at), axis=0)
    ok = np.zeros(len(at), bool)
    k = np.clip(np.searchsorted(stamps, at), 1, len(stamps) - 1) if len(stamps) > 1 else None
    for m, t in enumerate(at):
        exact = np.flatnonzero(np.abs(stamps - t) <= 1e-9)
        if len(exact):
            out[m], ok[m] = poses[exact[0]], True
            continue
        if k is None:
            continue
        i0, i1 = k[m] - 1, k[m]
        t0, t1 = stamps[i0], stamps[i1]
        if t0 <= t <= t1 and t1 - t0 <= max_gap:
            w = (t - t0) / (t1 - t0)
            rot = Slerp([0.0, 1.0], Rotation.from_matrix(poses[[i0, i1], :3, :3]))([w])
            out[m, :3, :3] = rot.as_matrix()[0]
            out[m, :3, 3] = (1 - w) * poses[i0, :3, 3] + w * poses[i1, :3, 3]
            ok[m] = True
        else:
            near = int(np.argmin(np.abs(stamps - t)))
            if abs(stamps[near] - t) <= max_gap / 2:
                out[m], ok[m] = poses[near], True
    return out, ok
