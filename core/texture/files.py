"""The texture files of a result folder: one PNG per plane and ``textures.json`` (the charts),
format in docs/CONTRACTS.md. Reading is numpy-only (the Blender side uses it too)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

FORMAT, VERSION = "airplanes-textures", 1
INDEX = "textures.json"


def image_name(plane_id: int) -> str:
    return f"texture_{plane_id:03d}.png"


def write_textures(writer, charts, images, stats: dict, params, extra: dict) -> dict:
    """Stage every chart's PNG and ``textures.json`` in ``writer`` (core/results/writer.py);
    return the index document."""
    import cv2

    planes, nbytes = [], 0
    for chart, image, cov in zip(charts, images, stats["charts"]):
        ok, data = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGBA2BGRA))
        if not ok:
            raise OSError(f"could not encode the texture of plane {chart.plane_id}")
        name = image_name(chart.plane_id)
        with open(writer.path(name), "wb") as fh:
            fh.write(data.tobytes())
        nbytes += data.size
        planes.append({"id": chart.plane_id, "image": name, "size": [chart.width, chart.height],
                       "texel": chart.texel, "origin": chart.origin.tolist(),
                       "u_axis": chart.u_axis.tolist(), "v_axis": chart.v_axis.tolist(),
                       "normal": chart.normal.tolist(), "offset": chart.offset,
                       "seen": round(cov["seen"], 4), "filled": round(cov["filled"], 4)})
    doc = {"format": FORMAT, "version": VERSION, "texel": params.texel,
           "fill_limit": params.fill_limit, "margin": params.margin,
           "megabytes": round(nbytes / 1e6, 3), "gains": stats.get("gains"),
           "planes": planes, **extra}
    writer.write_json(INDEX, doc)
    return doc


def read_textures(folder: str | Path) -> dict:
    """``textures.json`` of a result folder, checked: every plane's fields and its image file
    (ValueError naming the file and field). Image paths are made absolute."""
    folder = Path(folder)
    path = folder / INDEX
    if not path.is_file():
        raise ValueError(f"{path}: missing (bake textures with `python -m core texture "
                         f"{folder}` or reconstruct with --texture)")
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
        if doc.get("format") != FORMAT or int(doc.get("version", 0)) != VERSION:
            raise ValueError("not an airplanes-textures version 1 file")
        planes = [_plane(p, folder) for p in doc["planes"]]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: malformed ({exc})") from None
    for p in planes:
        if not Path(p["path"]).is_file():
            raise ValueError(f"{path}: plane {p['id']}'s image {p['path']} is missing "
                             "(moved or deleted?); bake the textures again")
    return {**doc, "planes": planes}


def plane_uv(plane: dict, points: np.ndarray) -> np.ndarray:
    """UVs (N, 2) of world points (N, 3) on a plane of ``textures.json`` (UV (0, 0) is the
    image's bottom-left corner)."""
    d = np.asarray(points, np.float64).reshape(-1, 3) - np.asarray(plane["origin"])
    w, h = plane["size"]
    return np.stack([d @ np.asarray(plane["u_axis"]) / (w * plane["texel"]),
                     d @ np.asarray(plane["v_axis"]) / (h * plane["texel"])], axis=1)


def _plane(p: dict, folder: Path) -> dict:
    out = {"id": int(p["id"]), "image": str(p["image"]), "texel": float(p["texel"]),
           "size": [int(x) for x in p["size"]]}
    if Path(out["image"]).name != out["image"]:
        raise ValueError(f"plane {out['id']}: image {out['image']!r} is not a plain file name")
    for key in ("origin", "u_axis", "v_axis"):
        vec = [float(x) for x in p[key]]
        if len(vec) != 3 or not np.isfinite(vec).all():
            raise ValueError(f"plane {out['id']}: {key} must be 3 finite numbers")
        out[key] = vec
    if min(out["size"]) < 1 or out["texel"] <= 0:
        raise ValueError(f"plane {out['id']}: size and texel must be positive")
    out["path"] = str(folder / out["image"])
    return {**p, **out}
