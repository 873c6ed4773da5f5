"""Binary PLY reading and writing with numpy only (also used inside Blender's interpreter).

Vertex attributes are named columns: ``x y z`` positions, plus any of ``nx ny nz``, ``red green
blue`` (uint8), ``plane_id`` (int32), ``emb_0..emb_k`` (float32) and others. Faces are triangles
stored as ``vertex_indices`` lists with a uint8 count.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

_PLY_TYPES = {
    "char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
    "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2",
    "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8",
}
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}


def write_ply(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray | None = None,
              attributes: dict[str, np.ndarray] | None = None, *, double: bool = False) -> None:
    """Write a binary little-endian PLY with ``vertices`` (N, 3), ``faces`` (M, 3) and per-vertex
    ``attributes`` (name -> (N,) array; its dtype is kept). Positions are float32, or double
    with ``double`` (a result far from the origin, core/results/write.py)."""
    vertices = np.asarray(vertices, dtype=np.float64 if double else np.float32).reshape(-1, 3)
    n = len(vertices)
    columns = {"x": vertices[:, 0], "y": vertices[:, 1], "z": vertices[:, 2]}
    for name, values in (attributes or {}).items():
        values = np.asarray(values)
        if values.shape != (n,):
            raise ValueError(f"attribute {name!r} has shape {values.shape}, expected ({n},)")
        columns[name] = values
    vdtype = np.dtype([(k, v.dtype.newbyteorder("<")) for k, v in columns.items()])
    vrec = np.empty(n, dtype=vdtype)
    for k, v in columns.items():
        vrec[k] = v
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    header += [f"property {_NP_TO_PLY[vdtype[k].str[1:]]} {k}" for k in columns]
    frec = None
    if faces is not None:
        faces = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
        frec = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
        frec["n"] = 3
        frec["idx"] = faces
        header += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    header.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vrec.tobytes())
        if frec is not None:
            fh.write(frec.tobytes())


def read_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Read a PLY written by :func:`write_ply` (binary little-endian, triangle faces).

    Returns ``(vertices (N, 3) float32, or float64 when the file stores x as double, faces
    (M, 3) int32, attributes)``. Anything else (another
    format, unknown types, a header that does not match the data, a truncated file) is a
    ValueError naming the file and what is wrong.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in lines:
        raise ValueError(f"{path}: only binary little-endian PLY is supported")
    elements = _header_elements(path, lines)
    offset = end + len(b"end_header\n")
    vertices = np.zeros((0, 3), np.float32)
    faces = np.zeros((0, 3), np.int32)
    attributes: dict[str, np.ndarray] = {}
    for name, count, props in elements:
        dt = _element_dtype(path, name, props)
        if offset + dt.itemsize * count > len(data):
            raise ValueError(f"{path}: truncated: the header promises {count} {name} records "
                             f"({dt.itemsize * count} bytes) but the file ends before")
        rec = np.frombuffer(data, dtype=dt, count=count, offset=offset)
        if props and props[0][0] == "list":
            if count and np.any(rec["n"] != 3):
                raise ValueError(f"{path}: only triangle faces are supported")
            faces = rec["idx"].astype(np.int32)
        elif name == "vertex":
            missing = [c for c in "xyz" if c not in dt.names]
            if missing:
                raise ValueError(f"{path}: vertex element lacks {', '.join(missing)}")
            wide = rec.dtype["x"].itemsize == 8
            vertices = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(
                np.float64 if wide else np.float32)
            attributes = {k: rec[k].copy() for k in dt.names if k not in ("x", "y", "z")}
        offset += dt.itemsize * count
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"{path}: faces index vertices outside 0..{len(vertices) - 1}")
    return vertices, faces, attributes


def _header_elements(path: Path, lines: list[str]) -> list[tuple[str, int, list]]:
    elements: list[tuple[str, int, list]] = []
    for line in lines:
        parts = line.split()
        if parts[:1] == ["element"]:
            if len(parts) != 3 or not parts[2].isdigit():
                raise ValueError(f"{path}: malformed header line {line!r}")
            elements.append((parts[1], int(parts[2]), []))
        elif parts[:1] == ["property"]:
            if not elements or len(parts) < 3:
                raise ValueError(f"{path}: malformed header line {line!r}")
            elements[-1][2].append(parts[1:])
    return elements


def _ply_type(path: Path, name: str) -> str:
    if name not in _PLY_TYPES:
        raise ValueError(f"{path}: unknown PLY property type {name!r} (known: "
                         f"{', '.join(sorted(set(_PLY_TYPES)))})")
    return "<" + _PLY_TYPES[name]


def _element_dtype(path: Path, name: str, props: list) -> np.dtype:
    """The record dtype of one element: plain properties, or one triangle list."""
    if props and props[0][0] == "list":
        if len(props) != 1 or len(props[0]) != 4:
            raise ValueError(f"{path}: element {name!r}: only one list property is supported")
        count_t, index_t = _ply_type(path, props[0][1]), _ply_type(path, props[0][2])
        return np.dtype([("n", count_t), ("idx", index_t, (3,))])
    if any(p[0] == "list" or len(p) != 2 for p in props):
        raise ValueError(f"{path}: element {name!r}: malformed property list")
    names = [p[1] for p in props]
    if len(set(names)) != len(names):
        raise ValueError(f"{path}: element {name!r}: a property is named twice")
    return np.dtype([(p[1], _ply_type(path, p[0])) for p in props])
