"""``python -m lab.evaluate.overlay RESULT OUT.jpg [--frames a,b | --count 4] [--width 320]``:
each plane's colour on the pixels it covers, over a few of the capture's photographs.

A picture of what the planes are, for a capture without ground truth (RedKitchen): the result's
planar mesh is rasterised from each chosen camera with a z-buffer (per-face plane ids,
perspective-correct depth), and each covered pixel is blended with its plane's colour from
``planes.json`` (the colour Blender shows), plane borders drawn dark. The planar mesh holds no
non-planar surface, so where the frame's own depth image sees something nearer than the plane
(a kettle in front of the wall) the photograph is left as it is. The frames (default: ``--count``
evenly spaced keyframes of the result) are written side by side as one JPEG strip. ``--match
BEFORE`` colours each plane as the plane of another result it overlaps most, so that before and
after pictures of one capture can be compared plane by plane.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

NEAR_M = 0.05
OCCLUSION_M = 0.08  # plus OCCLUSION_REL of the depth: the sensor's noise and misregistration
OCCLUSION_REL = 0.05
ALPHA = 0.55
MAX_CANDIDATES = 4_000_000  # pixel candidates per batch of faces (about 100 MB of work arrays)


def rasterize(vertices: np.ndarray, faces: np.ndarray, face_label: np.ndarray, K: np.ndarray,
              cam_to_world: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) label of the nearest face at each pixel centre (-1: none) and its depth (inf).

    Faces with a vertex nearer than ``NEAR_M`` to the camera plane are skipped (no clipping)."""
    w, h = size
    R, t = cam_to_world[:3, :3], cam_to_world[:3, 3]
    cam = (np.asarray(vertices, np.float64) - t) @ R
    z = cam[:, 2]
    uv = np.full((len(cam), 2), np.nan)
    front = z > NEAR_M
    uv[front] = (cam[front, :2] / z[front, None]) @ K[:2, :2].T + K[:2, 2]
    faces = np.asarray(faces, np.int64)
    keep = front[faces].all(1)
    tri = uv[faces[keep]]  # (F, 3, 2)
    lo = np.maximum(np.ceil(tri.min(1)), 0).astype(np.int64)
    hi = np.minimum(np.floor(tri.max(1)), [w - 1, h - 1]).astype(np.int64)
    ok = (hi >= lo).all(1)
    idx = np.flatnonzero(keep)[ok]
    lo, hi, tri = lo[ok], hi[ok], tri[ok]
    labels = np.full(h * w, -1, np.int64)
    depth = np.full(h * w, np.inf)
    area = np.prod(hi - lo + 1, axis=1)
    start = 0
    while start < len(idx):
        stop = start + max(1, int(np.searchsorted(np.cumsum(area[start:]), MAX_CANDIDATES)))
        _splat(tri[start:stop], lo[start:stop], hi[start:stop], z[faces[idx[start:stop]]],
               np.asarray(face_label)[idx[start:stop]], w, labels, depth)
        start = stop
    return labels.reshape(h, w), depth.reshape(h, w)


def _splat(tri, lo, hi, zv, lab, w, labels, depth) -> None:
    """Z-buffer the pixel centres inside the triangles ``tri`` (F, 3, 2) into labels / depth."""
    ext = hi - lo + 1
    n = ext[:, 0] * ext[:, 1]
    face = np.repeat(np.arange(len(tri)), n)
    k = np.arange(len(face)) - np.repeat(np.cumsum(n) - n, n)
    px = lo[face, 0] + k % ext[face, 0]
    py = lo[face, 1] + k // ext[face, 0]
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        l0 = ((b[:, 1] - c[:, 1]) * (px - c[:, 0]) + (c[:, 0] - b[:, 0]) * (py - c[:, 1])) / den
        l1 = ((c[:, 1] - a[:, 1]) * (px - c[:, 0]) + (a[:, 0] - c[:, 0]) * (py - c[:, 1])) / den
    l2 = 1 - l0 - l1
    eps = -1e-9
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & (np.abs(den) > 1e-12)
    zf = zv[face]
    inv = l0 / zf[:, 0] + l1 / zf[:, 1] + l2 / zf[:, 2]
    pix = (py * w + px)[inside]
    d = 1.0 / inv[inside]
    f = face[inside]
    order = np.lexsort((d, pix))
    pix, d, f = pix[order], d[order], f[order]
    first = np.ones(len(pix), bool)
    first[1:] = pix[1:] != pix[:-1]
    pix, d, f = pix[first], d[first], f[first]
    nearer = d < depth[pix]
    depth[pix[nearer]] = d[nearer]
    labels[pix[nearer]] = lab[f[nearer]]


def occlude(labels: np.ndarray, depth: np.ndarray, sensor: np.ndarray | None) -> np.ndarray:
    """``labels`` with -1 where the sensor's depth (0: none) is clearly nearer than the plane."""
    if sensor is None:
        return labels
    hidden = (sensor > 0) & (sensor < depth - OCCLUSION_M - OCCLUSION_REL * sensor)
    return np.where(hidden, -1, labels)


def paint(image: np.ndarray, labels: np.ndarray, colors: dict[int, np.ndarray],
          alpha: float = ALPHA) -> np.ndarray:
    """RGB float image with each labelled pixel blended with its plane's colour, borders dark."""
    out = image.astype(np.float64).copy()
    for pid in np.unique(labels[labels >= 0]):
        m = labels == pid
        out[m] = (1 - alpha) * out[m] + alpha * np.asarray(colors.get(int(pid), (1, 0, 1)))
    edge = np.zeros(labels.shape, bool)
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[1:, :] |= labels[1:, :] != labels[:-1, :]
    out[edge & (labels >= 0)] *= 0.25
    return np.clip(out, 0, 1)


def plane_colors(result: Path) -> dict[int, np.ndarray]:
    """Plane id -> RGB in [0, 1] from the result's planes.json."""
    doc = json.loads((result / "planes.json").read_text(encoding="utf-8"))
    return {int(p["id"]): np.asarray(p.get("color", (0.8, 0.8, 0.8)), np.float64)
            for p in doc["planes"]}


def matched_colors(result: Path, reference: Path) -> dict[int, np.ndarray]:
    """Colours of ``result``'s planes taken from ``reference``'s: each plane gets the colour of
    the reference plane it shares most planar-mesh vertices with (nearest vertex, one-to-one,
    largest overlaps first), so a before / after pair shows a kept plane in one colour. Planes
    left without a partner get palette colours the reference does not use."""
    from scipy.spatial import cKDTree

    from core.planes.colors import plane_colors as palette
    from core.results.ply import read_ply

    v, _, a = read_ply(result / "planar_mesh.ply")
    rv, _, ra = read_ply(reference / "planar_mesh.ply")
    ids, ref_ids = a["plane_id"].astype(np.int64), ra["plane_id"].astype(np.int64)
    ok = ids >= 0
    near = ref_ids[cKDTree(rv).query(v[ok], k=1)[1]]
    pairs, counts = np.unique(np.stack([ids[ok], near], 1)[near >= 0], axis=0,
                              return_counts=True)
    ref_colors, own = plane_colors(reference), plane_colors(result)
    out, used = {}, set()
    for i in np.argsort(-counts, kind="stable"):
        mine, theirs = (int(x) for x in pairs[i])
        if mine not in out and theirs not in used and theirs in ref_colors:
            out[mine], used = ref_colors[theirs], used | {theirs}
    spare = iter(palette(len(ref_colors) + len(own))[len(ref_colors):])
    for pid in sorted(own):
        if pid not in out:
            out[pid] = next(spare)
    return out


def choose_frames(capture, report: dict, names: list[str], count: int) -> list:
    """The named frames, else ``count`` evenly spaced keyframes of the result (else frames)."""
    by_name = {f.name: f for f in capture.frames}
    if names:
        missing = [n for n in names if n not in by_name]
        if missing:
            raise ValueError(f"frame {missing[0]!r} is not in the capture {capture.root}")
        return [by_name[n] for n in names]
    pool = [by_name[n] for n in report.get("keyframes", []) if n in by_name] or capture.frames
    pick = np.linspace(0, len(pool) - 1, min(count, len(pool))).round().astype(int)
    return [pool[i] for i in pick]


def render_strip(result: Path, capture_path: Path | None, names: list[str], count: int,
                 width: int, reference: Path | None = None) -> tuple[np.ndarray, dict]:
    """(H, N*W, 3) uint8 RGB strip and a summary {frame: share of pixels on a plane}."""
    from core.capture import scale_intrinsics
    from core.depth.sensor import load_depth
    from core.imageio import load_color
    from core.readers import read_capture
    from core.results.ply import read_ply

    report = json.loads((result / "report.json").read_text(encoding="utf-8"))
    capture_path = capture_path or Path(report.get("capture", ""))
    capture = read_capture(capture_path).scaled(float(report.get("config", {}).get("scale", 1.0)))
    v, f, a = read_ply(result / "planar_mesh.ply")
    pid = a["plane_id"].astype(np.int64)
    face_label = np.where((pid[f] == pid[f][:, :1]).all(1), pid[f][:, 0], -1)
    colors = plane_colors(result) if reference is None else matched_colors(result, reference)
    panels, summary = [], {}
    for frame in choose_frames(capture, report, names, count):
        w0, h0 = frame.color_size
        size = (width, round(h0 * width / w0))
        K = scale_intrinsics(frame.K, (w0, h0), size)
        labels, depth = rasterize(v, f, face_label, K, frame.cam_to_world, size)
        sensor = load_depth(capture, frame, size) if frame.depth_path is not None else None
        labels = occlude(labels, depth, sensor)
        panels.append(paint(load_color(frame, size), labels, colors))
        summary[frame.name] = float((labels >= 0).mean())
    height = min(p.shape[0] for p in panels)
    strip = np.concatenate([p[:height] for p in panels], axis=1)
    return (strip * 255 + 0.5).astype(np.uint8), summary


def write_jpeg(path: Path, rgb: np.ndarray, quality: int = 85) -> None:
    """Write atomically (a temporary sibling renamed into place)."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                            [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"could not encode {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_bytes(data.tobytes())
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.evaluate.overlay", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("result", type=Path, help="result folder (planar_mesh.ply, planes.json)")
    p.add_argument("out", type=Path, help="JPEG to write")
    p.add_argument("--capture", type=Path, default=None,
                   help="the capture (default: the one report.json names)")
    p.add_argument("--frames", default="", help="comma-separated frame names")
    p.add_argument("--count", type=int, default=4, help="frames when --frames is not given")
    p.add_argument("--width", type=int, default=320, help="width of each panel in pixels")
    p.add_argument("--match", type=Path, default=None, metavar="RESULT",
                   help="colour each plane as the plane of this other result of the same capture "
                        "it overlaps most (for before / after pictures)")
    args = p.parse_args(argv)
    if args.count < 1 or args.width < 16:
        p.error("--count must be at least 1 and --width at least 16")
    for name in ("planar_mesh.ply", "planes.json", "report.json"):
        if not (args.result / name).is_file():
            print(f"error: {args.result / name} not found (is it a result folder?)",
                  file=sys.stderr)
            return 1
    try:
        strip, summary = render_strip(args.result, args.capture,
                                      [n for n in args.frames.split(",") if n], args.count,
                                      args.width, args.match)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    write_jpeg(args.out, strip)
    for name, share in summary.items():
        print(f"{name}: {100 * share:.1f}% of pixels on a plane")
    print(f"wrote {args.out} ({strip.shape[1]}x{strip.shape[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
