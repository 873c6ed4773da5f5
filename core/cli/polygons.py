"""``python -m core polygons RESULT_DIR --out FILE.json``: clean plane polygons without Blender.

Reads a worker result folder (``planes.json`` and ``planar_mesh.ply``, docs/CONTRACTS.md), traces
each plane's simplified polygons (core/polygons/outline.py), optionally closes the gaps between
neighbouring planes (core/polygons/gaps.py) and writes the planes document
(core/polygons/export.py).
Prints one line per plane and a summary; exit 0 done, 1 failed (the message names the file),
2 bad command line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..errors import AirPlanesError
from ..planes.kinds import kind_name
from ..polygons.export import planes_document, write_planes_document
from ..polygons.gaps import close_gaps
from ..polygons.outline import PlanePolygon, mesh_polygons
from ..results.ply import read_ply
from ..results.writer import check_output_file, os_error_text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core polygons",
                                description="Clean plane polygons of a result folder, as JSON.")
    p.add_argument("result", help="result folder written by `python -m core reconstruct`")
    p.add_argument("--out", required=True, help="planes document to write (JSON)")
    p.add_argument("--tolerance", type=_number(0.0005, 1.0), default=0.02,
                   help="metres a simplified boundary may stray from the traced one "
                        "(0.0005 to 1)")
    p.add_argument("--close-gaps", action="store_true",
                   help="extend neighbouring planes to their intersection lines")
    p.add_argument("--max-gap", type=_number(0.0, 10.0), default=0.15,
                   help="widest gap (metres) --close-gaps closes (0 to 10)")
    p.add_argument("--min-angle", type=_number(0.0, 90.0), default=30.0,
                   help="planes meeting at a smaller angle (degrees) are left apart (0 to 90)")
    return p


def _number(low: float, high: float):
    """An argparse type: a finite number from ``low`` to ``high``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"a number expected, got {text!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"must be from {low:g} to {high:g}, not {text}")
        return value

    parse.__name__ = "number"
    return parse


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        start = time.perf_counter()
        check_output_file(args.out)  # before the tracing: not RESULT/planes.json, not a folder
        records, up, (vertices, faces, plane_id) = read_result(Path(args.result))
        per_plane = [plane_polygons(vertices, faces, plane_id, rec, args.tolerance)
                     for rec in records]
        traced = time.perf_counter()
        if args.close_gaps:
            per_plane = _regroup(close_gaps([p for ps in per_plane for p in ps], args.max_gap,
                                            args.min_angle), [len(ps) for ps in per_plane])
        doc = planes_document(per_plane, records, up=up)
        write_planes_document(args.out, doc)
    except (ValueError, AirPlanesError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {os_error_text(exc)}", file=sys.stderr)
        return 1
    except MemoryError:
        print(f"error: {args.result}: out of memory tracing the polygons; try a larger "
              "--tolerance", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("error: cancelled", file=sys.stderr)
        return 130
    _print_summary(records, doc, vertices, plane_id, traced - start,
                   time.perf_counter() - traced, args.out)
    return 0


def read_result(folder: Path) -> tuple[list[dict], list[float] | None,
                                        tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Plane records (with names), the up vector and the planar mesh of a result folder."""
    planes_path, mesh_path = folder / "planes.json", folder / "planar_mesh.ply"
    for path in (planes_path, mesh_path):
        if not path.is_file():
            raise ValueError(f"{path}: missing (is {folder} a result folder?)")
    try:
        with open(planes_path, encoding="utf-8") as fh:
            meta = json.load(fh)
        records = [dict(r) for r in meta["planes"]]
        up = meta.get("up")
        if up is not None:
            up = [float(x) for x in up]
            if len(up) != 3 or not np.all(np.isfinite(up)):
                raise ValueError("'up' must be 3 finite numbers")
        for r in records:
            r["id"], r["offset"] = int(r["id"]), float(r["offset"])
            if not 0 <= r["id"] < 2**31:
                raise ValueError(f"plane id {r['id']} is not an id (0 to 2^31 - 1)")
            r["normal"] = [float(x) for x in r["normal"]]
            if len(r["normal"]) != 3 or not np.all(np.isfinite(r["normal"] + [r["offset"]])) \
                    or np.linalg.norm(r["normal"]) < 1e-6:
                raise ValueError(f"plane {r['id']}: normal and offset must be finite, the normal "
                                 "3 numbers, not zero")
            r["color"], r["kind"] = r.get("color", [0.8, 0.8, 0.8]), str(r.get("kind", ""))
            r["color"] = [float(c) for c in r["color"]]
            r["area"] = float(r["area"]) if "area" in r else float("nan")
            if len(r["color"]) != 3 or not np.all(np.isfinite(r["color"])):
                raise ValueError(f"plane {r['id']}: color must be 3 finite numbers")
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{planes_path}: malformed planes file ({exc!r})") from None
    except RecursionError:
        raise ValueError(f"{planes_path}: malformed planes file (nested too deeply)") from None
    for r, name in zip(records, plane_names(records)):
        r["name"] = name
    vertices, faces, attrs = read_ply(mesh_path)
    if "plane_id" not in attrs:
        raise ValueError(f"{mesh_path}: no per-vertex plane_id")
    if not np.all(np.isfinite(vertices)):
        raise ValueError(f"{mesh_path}: vertex positions are not all finite")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"{mesh_path}: faces index vertices outside 0..{len(vertices) - 1}")
    return records, up, (vertices, faces, attrs["plane_id"].astype(np.int64))


def plane_names(records: list[dict]) -> list[str]:
    """"Floor", "Wall", "Wall.001"... from the kinds (Blender's numbering of repeats), else
    "Plane.007" from the id."""
    names, seen = [], {}
    for r in records:
        base = kind_name(r.get("kind", ""), r["id"])
        if base.startswith("Plane."):
            names.append(base)
            continue
        n = seen.get(base, 0)
        seen[base] = n + 1
        names.append(base if n == 0 else f"{base}.{n:03d}")
    return names


def plane_polygons(vertices, faces, plane_id, record: dict, tolerance: float
                   ) -> list[PlanePolygon]:
    """The polygons of one plane: its faces are those whose three vertices carry its id."""
    ids = plane_id[faces] if len(faces) else np.zeros((0, 3), np.int64)
    mine = faces[np.all(ids == record["id"], axis=1)]
    return mesh_polygons(vertices, mine, record["normal"], record["offset"], tolerance)


def _regroup(flat: list[PlanePolygon], counts: list[int]) -> list[list[PlanePolygon]]:
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    return [flat[a:b] for a, b in zip(bounds[:-1], bounds[1:])]


def _print_summary(records, doc, vertices, plane_id, trace_s, gaps_s, out) -> None:
    mesh_v = np.bincount(plane_id[plane_id >= 0], minlength=len(records) and
                         max(r["id"] for r in records) + 1)
    total_poly, total_mesh = 0, 0
    for rec, plane in zip(records, doc["planes"]):
        n_poly = sum(len(p["outer"]) + sum(len(h) for h in p["holes"]) for p in plane["polygons"])
        n_mesh = int(mesh_v[rec["id"]]) if rec["id"] < len(mesh_v) else 0
        ratio = plane["area"] / rec["area"] if rec.get("area") else float("nan")
        total_poly, total_mesh = total_poly + n_poly, total_mesh + n_mesh
        print(f"plane {rec['id']:3d} {plane['name']:<14} {len(plane['polygons'])} polygon(s) "
              f"{n_poly:4d} vertices (mesh {n_mesh:6d})  area {plane['area']:.3f} m^2 "
              f"(mesh {rec.get('area', float('nan')):.3f}, ratio {ratio:.4f})")
    print(f"{len(records)} planes: {total_poly} polygon vertices for {total_mesh} mesh vertices; "
          f"traced in {trace_s:.2f} s, gaps and writing {gaps_s:.2f} s; wrote {out}")
