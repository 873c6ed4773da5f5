"""Photo textures against per-vertex colour on held-out frames.

``python -m lab.evaluate.texture RESULT_DIR [RESULT_DIR ...] [--json OUT] [--every 5]``: for each
result folder (from ``python -m core reconstruct``), every ``every``-th frame of its capture is
held out; the planes are textured from the other keyframes (core/texture), and given per-vertex
colour from the same keyframes (a colour channel fused in the TSDF, sampled at the planar mesh's
vertices, interpolated linearly over each plane: the baseline). Both are rendered from each
held-out camera (ray against every plane, nearest hit inside the plane's triangles) and compared
with the held-out photograph: PSNR and SSIM on the pixels of ground-truth planes where both
renderings have colour (a synthetic scene's ``gt/instances``), or, for a real capture, where the
rendered plane agrees with the sensor depth within 5 cm.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from core.cli.polygons import read_result
from core.config import ReconstructionConfig, config_fields
from core.depth.keyframes import load_keyframe_depth
from core.depth.sensor import load_color_for_depth
from core.readers import read_capture
from core.readers.color_intrinsics import with_color_intrinsics
from core.texture.bake import BakeParams, sample_image
from core.texture.result import bake_planes
from core.texture.views import load_views

BUDGET = 4 << 30


def evaluate_result(folder: Path, every: int = 5, params: BakeParams | None = None,
                    picture: Path | None = None) -> dict:
    """Scores of one result folder (see the module docstring); ``picture``: a JPEG of the held-out
    frame with the most plane pixels, photograph | photo texture | per-vertex colour."""
    report = json.loads((folder / "report.json").read_text())
    known = {f.name for f in config_fields()}
    config = ReconstructionConfig(**{k: v for k, v in report["config"].items() if k in known})
    capture = with_color_intrinsics(read_capture(report["capture"]), config.color_intrinsics)
    capture = capture.scaled(config.scale)
    index = {f.name: i for i, f in enumerate(capture.frames)}
    held = [i for i in range(len(capture.frames)) if i % every == 0]
    bake_keep = [index[n] for n in report["keyframes"] if index[n] % every != 0]
    frames = load_keyframe_depth(capture, bake_keep, config)
    views = load_views(capture.subset(bake_keep), frames, config.max_width, BUDGET)
    records, _, (vertices, faces, plane_id) = read_result(folder)
    planes = [(r["id"], np.asarray(r["normal"]), r["offset"]) for r in records]
    start = time.perf_counter()
    charts, images, _ = bake_planes(planes, vertices, faces, plane_id, views,
                                    params or BakeParams(texel=config.texel), BUDGET)
    bake_s = time.perf_counter() - start
    vcolor = vertex_colors(frames, views, vertices, config)
    base = [vertex_color_image(c, vertices, faces, plane_id, vcolor) for c in charts]
    held_frames = load_keyframe_depth(capture, held, config)
    rows = []
    for j, i in enumerate(held):
        frame = capture.frames[i]
        size = (held_frames.depths.shape[2], held_frames.depths.shape[1])
        photo = load_color_for_depth(frame, size).astype(np.float32) / 255
        K, pose = held_frames.Ks[j], held_frames.poses[j]
        tex, tex_ok, depth = render(charts, images, K, pose, size)
        vc, vc_ok, _ = render(charts, base, K, pose, size)
        mask = tex_ok & vc_ok & target_mask(capture.root, frame.name, size, depth,
                                            held_frames.depths[j])
        if mask.sum() < 100:
            continue
        if picture is not None and mask.sum() > max([r["pixels"] for r in rows] or [0]):
            _picture(picture, photo, tex, tex_ok, vc, vc_ok)
        rows.append({"frame": frame.name, "pixels": int(mask.sum()),
                     "coverage": float(mask.sum() / max(1, (vc_ok & target_mask(
                         capture.root, frame.name, size, depth, held_frames.depths[j])).sum())),
                     "psnr_texture": psnr(tex, photo, mask), "psnr_vertex": psnr(vc, photo, mask),
                     "ssim_texture": ssim(tex, photo, mask), "ssim_vertex": ssim(vc, photo, mask)})
    mb = sum(len(cv2.imencode(".png", cv2.cvtColor(im, cv2.COLOR_RGBA2BGRA))[1])
             for im in images) / 1e6
    summary = {k: float(np.mean([r[k] for r in rows])) for k in
               ("psnr_texture", "psnr_vertex", "ssim_texture", "ssim_vertex", "coverage")} \
        if rows else {}
    return {"result": str(folder), "bake_views": len(views), "held_out": len(rows),
            "bake_seconds": round(bake_s, 2), "megabytes": round(mb, 2),
            "texels": int(sum(c.texels for c in charts)), **summary, "frames": rows}


def _picture(path: Path, photo, tex, tex_ok, vc, vc_ok) -> None:
    """Photograph | photo texture | per-vertex colour (pixels without colour black)."""
    tiles = [photo, np.where(tex_ok[..., None], tex, 0), np.where(vc_ok[..., None], vc, 0)]
    strip = np.concatenate(tiles, axis=1)
    bgr = np.round(np.clip(strip, 0, 1)[..., ::-1] * 255).astype(np.uint8)
    cv2.imwrite(str(path), bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])


def vertex_colors(frames, views, vertices: np.ndarray, config) -> np.ndarray:
    """The baseline: colour fused as TSDF feature channels, sampled at the planar vertices."""
    from core.fusion.tsdf import fuse_tsdf

    feats = [np.moveaxis(c.astype(np.float32) / 255, 2, 0) for c in views.colors]
    if views.colors[0].shape[:2] != frames.depths.shape[1:]:
        size = (frames.depths.shape[2], frames.depths.shape[1])
        feats = [np.moveaxis(cv2.resize(c, size, interpolation=cv2.INTER_AREA).astype(
            np.float32) / 255, 2, 0) for c in views.colors]
    volume = fuse_tsdf(frames.depths, frames.Ks, frames.poses, config.tsdf_params(),
                       features=feats, device="cpu")
    index = (vertices - volume.origin) / volume.voxel_size
    return np.clip(volume.sample_features(index), 0, 1)


def vertex_color_image(chart, vertices, faces, plane_id, colors) -> np.ndarray:
    """Per-vertex colour of one plane as an RGBA image on its chart (linear over a triangulation
    of the plane's vertices, nearest outside it): the baseline rendered like the texture."""
    from scipy.interpolate import LinearNDInterpolator, NearestNDInterpolator

    mine = np.flatnonzero(plane_id == chart.plane_id)
    st = chart.uv(vertices[mine]) * [chart.width, chart.height]
    rows, cols = np.nonzero(chart.footprint)
    q = np.stack([cols + 0.5, chart.height - rows - 0.5], axis=1)
    out = np.zeros((chart.height, chart.width, 4), np.uint8)
    if len(mine) < 3:
        return out
    rgb = LinearNDInterpolator(st, colors[mine])(q)
    bad = ~np.isfinite(rgb).all(1)
    if bad.any():
        rgb[bad] = NearestNDInterpolator(st, colors[mine])(q[bad])
    out[rows, cols, :3] = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)
    out[rows, cols, 3] = 255
    return out


def render(charts, images, K, pose, size):
    """(colour (h, w, 3) 0..1, has-colour mask, depth) of the textured planes from a camera:
    per pixel the nearest plane hit inside the plane's triangles."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    R, c = pose[:3, :3], pose[:3, 3]
    world = rays.reshape(-1, 3) @ R.T
    best = np.full(h * w, np.inf)
    color = np.zeros((h * w, 3), np.float32)
    ok = np.zeros(h * w, bool)
    for chart, image in zip(charts, images):
        denom = world @ chart.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(chart.normal @ c + chart.offset) / denom
        cand = np.flatnonzero(np.isfinite(t) & (t > 0.05) & (t < best))
        if len(cand) == 0:
            continue
        p = c + t[cand, None] * world[cand]
        st = chart.uv(p) * [chart.width, chart.height]
        col, row = st[:, 0] - 0.5, chart.height - st[:, 1] - 0.5
        ri, ci = np.round(row).astype(int), np.round(col).astype(int)
        inside = (ri >= 0) & (ri < chart.height) & (ci >= 0) & (ci < chart.width)
        inside[inside] = chart.footprint[ri[inside], ci[inside]]
        cand, col, row = cand[inside], col[inside], row[inside]
        if len(cand) == 0:
            continue
        best[cand] = t[cand]
        sample = sample_image(image, col, row)
        color[cand] = sample[:, :3]
        ok[cand] = sample[:, 3] > 0
    depth = np.where(np.isfinite(best), best, 0).reshape(h, w)  # ray length along z = 1 rays
    return color.reshape(h, w, 3), ok.reshape(h, w), depth


def target_mask(root: Path, name: str, size, rendered_depth, sensor_depth) -> np.ndarray:
    """Pixels of GT planes (a synthetic scene's instance masks), else where the rendered plane
    agrees with the sensor depth within 5 cm."""
    path = Path(root) / "gt" / "instances" / f"{name}.png"
    if path.is_file():
        inst = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        inst = cv2.resize(inst, tuple(size), interpolation=cv2.INTER_NEAREST)
        return inst > 0
    return (sensor_depth > 0) & (rendered_depth > 0) & (np.abs(rendered_depth - sensor_depth)
                                                          < 0.05)


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    mse = float(((a[mask] - b[mask]) ** 2).mean())
    return float(10 * np.log10(1.0 / max(mse, 1e-10)))


def ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Mean SSIM map over ``mask`` (pixels outside it take the photograph's values)."""
    from skimage.metrics import structural_similarity

    a = np.where(mask[..., None], a, b)
    _, full = structural_similarity(a, b, channel_axis=2, data_range=1.0, full=True)
    return float(full.mean(axis=2)[mask].mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lab.evaluate.texture", description=__doc__
                                .split("\n")[0])
    p.add_argument("results", nargs="+", type=Path)
    p.add_argument("--every", type=int, default=5, help="hold out every N-th frame")
    p.add_argument("--json", type=Path, help="write the per-scene rows here")
    p.add_argument("--pictures", type=Path, help="folder for one comparison JPEG per result")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="a BakeParams field (for tuning on val)")
    args = p.parse_args(argv)
    params = BakeParams()
    for item in args.set:
        name, value = item.split("=", 1)
        setattr(params, name, type(getattr(params, name))(value))
    rows = []
    for folder in args.results:
        picture = None
        if args.pictures:
            args.pictures.mkdir(parents=True, exist_ok=True)
            picture = args.pictures / f"{folder.name}.jpg"
        row = evaluate_result(folder, args.every, params, picture)
        rows.append(row)
        print(f"{folder.name}: PSNR texture {row.get('psnr_texture', float('nan')):.2f} dB, "
              f"vertex colour {row.get('psnr_vertex', float('nan')):.2f} dB; SSIM "
              f"{row.get('ssim_texture', float('nan')):.3f} / "
              f"{row.get('ssim_vertex', float('nan')):.3f}; bake {row['bake_seconds']} s for "
              f"{row['bake_views']} views, {row['megabytes']} MB", flush=True)
    keys = ("psnr_texture", "psnr_vertex", "ssim_texture", "ssim_vertex", "bake_seconds",
            "megabytes")
    med = {k: float(np.median([r[k] for r in rows if k in r])) for k in keys}
    mean = {k: float(np.mean([r[k] for r in rows if k in r])) for k in keys}
    print("mean  " + ", ".join(f"{k} {v:.3f}" for k, v in mean.items()))
    print("median " + ", ".join(f"{k} {v:.3f}" for k, v in med.items()))
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if args.json:
        args.json.write_text(json.dumps({"mean": mean, "median": med, "scenes": rows},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
