"""nerfstudio's training frame: ``dataparser_transforms.json``, and planes moved into it.

``ns-train`` writes ``outputs/<name>/<method>/<time>/dataparser_transforms.json``::

    {"transform": [[3x4]], "scale": s}

Its dataparser orients and centres the poses: a point ``x`` of the data's original frame lands at
``s * (T @ [x, 1])`` in the frame of the trained model (and of what ``ns-export`` writes). When
``transforms.json`` records an ``applied_transform`` ``A`` (what ``ns-process-data`` applied to
the COLMAP frame), ``T`` starts from the frame before it, so from ``transforms.json``'s frame (the
capture's, see :mod:`core.readers.nerfstudio`) the map is ``s * T @ A^-1``.

:func:`to_nerfstudio_matrix` gives that 4x4 similarity; :func:`planes_in_frame` moves planes.json
entries by a similarity (``n . x + d = 0``: ``n' = R n``, ``d' = s (d - n' . t)``, centroids
moved, areas times ``s^2``). ``python -m core.readers.nerfstudio_frame RESULT DATAPARSER_JSON
--out FILE [--mesh FILE.ply]`` writes a result's planes (and its planar mesh) in nerfstudio's
frame.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from ..errors import CaptureError, OutputError
from ..results.writer import check_output_file
from .common import as_matrix, number, read_json

DATAPARSER_JSON = "dataparser_transforms.json"


def _affine(value, where: str) -> np.ndarray:
    """A 3x4 (or 4x4) JSON matrix as 4x4."""
    try:
        size = np.asarray(value, dtype=np.float64).size
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: expected a 3x4 matrix of numbers") from None
    T = np.eye(4)
    T[:3] = as_matrix(value, (4, 4), where)[:3] if size == 16 else as_matrix(value, (3, 4), where)
    return T


def read_dataparser(path: Path) -> tuple[np.ndarray, float]:
    """(4x4 rigid T, scale s) of a ``dataparser_transforms.json``."""
    data = read_json(path)
    if "transform" not in data:
        raise CaptureError(f"{path}: missing 'transform'")
    T = _affine(data["transform"], f"{path} 'transform'")
    R = T[:3, :3]
    if not np.isfinite(T).all() or np.abs(R @ R.T - np.eye(3)).max() > 1e-4:
        raise CaptureError(f"{path}: 'transform' is not a rotation and translation")
    s = number(data, "scale", str(path))
    if s <= 0:
        raise CaptureError(f"{path}: 'scale' must be positive, got {s}")
    return T, s


def to_nerfstudio_matrix(dataparser: Path, applied_transform=None) -> np.ndarray:
    """The 4x4 similarity from the capture's (``transforms.json``'s) frame to nerfstudio's."""
    T, s = read_dataparser(dataparser)
    M = np.diag([s, s, s, 1.0]) @ T
    if applied_transform is not None:
        M = M @ np.linalg.inv(_affine(applied_transform, "transforms.json 'applied_transform'"))
    return M


def planes_in_frame(planes: list[dict], M: np.ndarray) -> list[dict]:
    """planes.json entries moved by the similarity ``M`` (``x' = s R x + t``)."""
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    R, t = M[:3, :3] / s, M[:3, 3]
    out = []
    for p in planes:
        n = R @ np.asarray(p["normal"], float)
        # n . x + d = 0 with x = R^T (x' - t) / s: n' . x' + (s d - n' . t) = 0
        moved = {**p, "normal": n.tolist(), "offset": float(s * p["offset"] - n @ t)}
        if "centroid" in p:
            moved["centroid"] = (M[:3, :3] @ np.asarray(p["centroid"], float) + t).tolist()
        if "area" in p:
            moved["area"] = float(p["area"]) * s * s
        out.append(moved)
    return out


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=1), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CaptureError(f"cannot write {path} ({exc})") from None


def _write_mesh(source: Path, out: Path, M: np.ndarray) -> None:
    """``source``'s vertices (and normals) moved by the similarity ``M``, written to ``out``."""
    from ..results.ply import read_ply, write_ply

    try:
        vertices, faces, attributes = read_ply(source)
    except (OSError, ValueError) as exc:
        raise CaptureError(f"{source}: cannot read ({exc})") from None
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    moved = vertices.astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    if all(k in attributes for k in ("nx", "ny", "nz")):
        n = np.stack([attributes[k] for k in ("nx", "ny", "nz")], 1) @ (M[:3, :3] / s).T
        attributes = {**attributes, **{k: n[:, i].astype(attributes[k].dtype)
                                       for i, k in enumerate(("nx", "ny", "nz"))}}
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        write_ply(tmp, moved, faces, attributes)
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CaptureError(f"cannot write {out} ({exc})") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m core.readers.nerfstudio_frame",
        description="Write a result's planes in nerfstudio's training frame.")
    parser.add_argument("result", help="result folder holding planes.json")
    parser.add_argument("dataparser", help="ns-train's dataparser_transforms.json")
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--mesh", default="",
                        help="also write the result's planar_mesh.ply, moved, to this PLY file")
    parser.add_argument("--transforms", default="",
                        help="the capture's transforms.json (for its applied_transform); default: "
                             "the one in planes.json's capture folder")
    args = parser.parse_args(argv)
    try:
        for flag, value in (("--out", args.out), ("--mesh", args.mesh)):
            if value:  # not a folder, not one of a result's own files
                check_output_file(value, flag)
        planes_path = Path(args.result) / "planes.json"
        result = read_json(planes_path)
        transforms = Path(args.transforms) if args.transforms else \
            Path(str(result.get("capture", ""))) / "transforms.json"
        applied = read_json(transforms).get("applied_transform") if transforms.is_file() else None
        M = to_nerfstudio_matrix(Path(args.dataparser), applied)
        planes = planes_in_frame(result.get("planes", []), M)
        _write_json(Path(args.out), {**result, "frame": "nerfstudio", "to_nerfstudio": M.tolist(),
                                     "planes": planes})
        if args.mesh:
            _write_mesh(Path(args.result) / "planar_mesh.ply", Path(args.mesh), M)
    except (CaptureError, OutputError) as exc:  # a failure (1); a bad command line is 2
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
