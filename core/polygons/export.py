"""The planes JSON document for AR and robotics users, and its reader.

Format ``airplanes-planes`` version 1 (docs/CONTRACTS.md), world coordinates in metres::

    {"format": "airplanes-planes", "version": 1, "units": "metres", "frame": "world",
     "up": [x, y, z] or null,
     "planes": [{"id": int, "name": str, "kind": str, "color": [r, g, b] (0..1),
                 "normal": [x, y, z] (unit), "offset": d (n . x + d = 0), "area": m^2,
                 "polygons": [{"outer": [[x, y, z], ...] (counter-clockwise seen from +normal),
                               "holes": [[[x, y, z], ...], ...] (clockwise)}]}]}

NUMPY ONLY (also used inside Blender). Coordinates keep full float64 precision, so edges that
core/polygons/gaps.py made shared stay shared to ~1e-12 m after a round trip.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .outline import PlanePolygon

FORMAT = "airplanes-planes"
VERSION = 1


def planes_document(polygons_per_plane: list[list[PlanePolygon]], records: list[dict],
                    up: list[float] | None = None, frame: str = "world") -> dict:
    """The document for planes ``records[k]`` (``id``, ``name``, ``kind``, ``color``; others
    are ignored) with polygons ``polygons_per_plane[k]``. A plane's normal and offset come from
    its polygons, or from the record's ``normal`` and ``offset`` when it has none; its area is
    that of its polygons."""
    if len(polygons_per_plane) != len(records):
        raise ValueError(
            f"{len(polygons_per_plane)} polygon lists for {len(records)} plane records")
    planes = []
    for k, (polys, rec) in enumerate(zip(polygons_per_plane, records)):
        missing = [key for key in ("id", "name", "kind", "color") if key not in rec]
        if missing:
            raise ValueError(f"plane record {k} lacks {', '.join(missing)}")
        if polys:
            normal, offset = np.asarray(polys[0].normal, float), float(polys[0].offset)
        elif "normal" in rec and "offset" in rec:
            normal, offset = np.asarray(rec["normal"], float), float(rec["offset"])
        else:
            raise ValueError(
                f"plane record {k} (id {rec['id']}) has no polygons and no normal/offset")
        planes.append({
            "id": int(rec["id"]), "name": str(rec["name"]), "kind": str(rec["kind"]),
            "color": [float(c) for c in rec["color"]],
            "normal": normal.tolist(), "offset": offset,
            "area": float(sum(p.area() for p in polys)),
            "polygons": [{"outer": np.asarray(p.outer, float).tolist(),
                          "holes": [np.asarray(h, float).tolist() for h in p.holes]}
                         for p in polys],
        })
    doc = {"format": FORMAT, "version": VERSION, "units": "metres", "frame": frame,
           "up": None if up is None else [float(x) for x in up], "planes": planes}
    validate_planes_document(doc, "planes document")
    return doc


def write_planes_document(path: str | os.PathLike, doc: dict) -> None:
    """Write ``doc`` (checked first) to ``path`` atomically: a temporary file in the same folder,
    then ``os.replace``, so a reader never sees half a file."""
    path = Path(path)
    validate_planes_document(doc, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(doc, fh, allow_nan=False)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_planes_document(path: str | os.PathLike) -> dict:
    """Read and check a planes document; ``ValueError`` naming the file and field at fault."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deeply to be a planes document") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read ({exc.strerror})") from None
    validate_planes_document(doc, str(path))
    return doc


def document_polygons(doc: dict) -> list[list[PlanePolygon]]:
    """The polygons of each plane of a (checked) document, as :class:`PlanePolygon`."""
    return [[PlanePolygon(normal=np.asarray(pl["normal"], float), offset=float(pl["offset"]),
                          outer=np.asarray(poly["outer"], float),
                          holes=[np.asarray(h, float) for h in poly["holes"]])
             for poly in pl["polygons"]] for pl in doc["planes"]]


def validate_planes_document(doc: object, where: str) -> None:
    """Raise ``ValueError("WHERE: FIELD: problem")`` unless ``doc`` is a version-1 document."""
    def fail(field: str, problem: str) -> None:
        raise ValueError(f"{where}: {field}: {problem}")

    if not isinstance(doc, dict):
        fail("document", "expected a JSON object")
    if doc.get("format") != FORMAT:
        fail("format", f"expected {FORMAT!r}, found {doc.get('format')!r}")
    if doc.get("version") != VERSION:
        fail("version", f"only version {VERSION} is supported, found {doc.get('version')!r}")
    if doc.get("units") != "metres":
        fail("units", f"expected 'metres', found {doc.get('units')!r}")
    if not isinstance(doc.get("frame"), str):
        fail("frame", "expected a string")
    if doc.get("up") is not None:
        _vector(doc["up"], 3, "up", fail)
    planes = doc.get("planes")
    if not isinstance(planes, list):
        fail("planes", "expected a list")
    for k, plane in enumerate(planes):
        _check_plane(plane, f"planes[{k}]", fail)


def _check_plane(plane, field: str, fail) -> None:
    if not isinstance(plane, dict):
        fail(field, "expected an object")
    for key in ("id", "name", "kind", "color", "normal", "offset", "area", "polygons"):
        if key not in plane:
            fail(f"{field}.{key}", "missing")
    if not isinstance(plane["id"], int) or isinstance(plane["id"], bool):
        fail(f"{field}.id", f"expected an integer, found {plane['id']!r}")
    for key in ("name", "kind"):
        if not isinstance(plane[key], str):
            fail(f"{field}.{key}", "expected a string")
    color = _vector(plane["color"], 3, f"{field}.color", fail)
    if color.min() < 0 or color.max() > 1:
        fail(f"{field}.color", f"components must lie in 0..1, found {color.tolist()}")
    normal = _vector(plane["normal"], 3, f"{field}.normal", fail)
    if abs(float(np.linalg.norm(normal)) - 1) > 1e-6:
        fail(f"{field}.normal", f"expected unit length, found {np.linalg.norm(normal):.6g}")
    for key in ("offset", "area"):
        if not _is_number(plane[key]):
            fail(f"{field}.{key}", f"expected a finite number, found {plane[key]!r}")
    if plane["area"] < 0:
        fail(f"{field}.area", "must not be negative")
    if not isinstance(plane["polygons"], list):
        fail(f"{field}.polygons", "expected a list")
    for i, poly in enumerate(plane["polygons"]):
        where = f"{field}.polygons[{i}]"
        if not isinstance(poly, dict) or "outer" not in poly or "holes" not in poly:
            fail(where, "expected an object with 'outer' and 'holes'")
        _loop(poly["outer"], f"{where}.outer", fail)
        if not isinstance(poly["holes"], list):
            fail(f"{where}.holes", "expected a list of loops")
        for h, hole in enumerate(poly["holes"]):
            _loop(hole, f"{where}.holes[{h}]", fail)


def _loop(points, field: str, fail) -> None:
    if not isinstance(points, list) or len(points) < 3:
        fail(field, "expected a list of at least 3 points [x, y, z]")
    try:  # one conversion for the whole loop; only a bad loop is searched point by point
        arr = np.asarray(points, dtype=np.float64)
        good = arr.ndim == 2 and arr.shape[1] == 3 and bool(np.isfinite(arr).all())
    except (TypeError, ValueError):
        good = False
    if not good:
        for i, p in enumerate(points):
            _vector(p, 3, f"{field}[{i}]", fail)
        fail(field, "expected points [x, y, z]")


def _vector(value, n: int, field: str, fail) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or not all(_is_number(v) for v in value):
        fail(field, f"expected {n} finite numbers, found {value!r}")
    return np.asarray(value, dtype=float)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
