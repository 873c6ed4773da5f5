"""``python -m lab speed``: the product against Open3D on the same inputs, in one run.

Sections (``--sections``, all by default):

- ``tsdf``: every frame of ``--capture`` (preloaded, depth cut at 3 m) fused at each ``--voxels``
  size, truncation 3 voxels: the product on one thread and on torch's default threads, Open3D
  0.19 ``ScalableTSDFVolume`` on its default threads and on one (OMP_NUM_THREADS=1), the four
  interleaved round by round; frames/s, the ratio to Open3D, both meshes' vertex counts;
- ``stages``: on the capture's keyframes at the first voxel size: marching cubes, the 2-D cues,
  the MLP fit, its evaluation on the vertices, geometry-only and embedding grouping, Open3D's
  ``segment_plane`` loop (10 cm, 1000 iterations, inliers removed, stop below 100) and
  ``detect_planar_patches`` on the same mesh; multi-view stereo alone when core/depth/mvs is there;
- ``quality``: the four groupings timed and scored (VOI, RI, SC; quality.py) on benchmark scenes
  (``--gt-scenes``; default the first ``--gt-count`` scenes of ``--gt-split``);
- ``offline``: the whole default reconstruction (``python -m core reconstruct``) of the capture
  with ``--offline-keyframes`` keyframes (new keyframe every 5 cm), wall time and report.json's
  stage seconds;
- ``online``: the online mode on the capture's first ``--online-keyframes`` keyframes, the
  product before issue #21 and now, interleaved block by block (online.py): per-keyframe stage
  times and the keyframe path's wall time, median and 95th percentile;
- ``scaling``: the stages on ``--sizes`` evenly spaced frames of the capture and on the benchmark
  scenes' keyframes, at every voxel size, one fresh process per row (scaling.py): time and peak
  memory, a table and a plot (``--plot``, PNG). The cues and the MLP fit do not depend on the
  voxel size: they (and the embedding grouping) run at the first voxel size only.

Every timing is a median of ``--repeats`` runs after one warm-up (scaling rows: one run each).
Writes ``speed.json`` and ``speed.md`` into ``--out`` after every section (a long run that is
stopped keeps what it measured) and prints the markdown at the end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from core.config import ReconstructionConfig

from . import report, stages
from .inputs import Frames, load_frames
from .peer import Open3DPeer
from .quality import SceneGT
from .timing import load_average, timed

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CAPTURE = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
SECTIONS = ("tsdf", "stages", "quality", "offline", "scaling", "online")
SEGMENT_PLANE = {"distance": 0.10, "iterations": 1000, "min_inliers": 100, "max_planes": 100}


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _floats(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def _ints(s: str) -> list[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m lab speed", description=__doc__.split("\n")[0])
    p.add_argument("--capture", type=Path, default=DEFAULT_CAPTURE, help="posed RGB-D capture")
    p.add_argument("--peer-python", default=None,
                   help="interpreter with open3d (tools/speed.py: .venv-peers/bin/python)")
    p.add_argument("--repeats", type=int, default=5, help="timed runs per measurement")
    p.add_argument("--voxels", type=_floats, default=[0.04, 0.02], help="metres, comma-separated")
    p.add_argument("--sizes", type=_ints, default=[25, 50, 100, 200],
                   help="frame counts of the scaling rows")
    p.add_argument("--gt-scenes", type=Path, nargs="*", default=None,
                   help="benchmark scene folders (default: from --gt-split)")
    p.add_argument("--gt-split", default="test", help="split the default GT scenes come from")
    p.add_argument("--gt-count", type=int, default=4, help="that many of its first scenes")
    p.add_argument("--offline-keyframes", type=int, default=100)
    p.add_argument("--online-keyframes", type=int, default=30,
                   help="keyframes of the online section (its variants take turns)")
    p.add_argument("--mlp-iterations", type=int, default=ReconstructionConfig.mlp_iterations,
                   help="MLP fit iterations (fewer only for a quick check of the command)")
    p.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated subset")
    p.add_argument("--out", type=Path, required=True, help="folder for speed.json and speed.md")
    p.add_argument("--plot", type=Path, default=None,
                   help="scaling plot PNG (default: OUT/speed-scaling.png)")
    return p


def default_gt_scenes(split: str, count: int) -> list[Path]:
    """The split's first scenes as the benchmark generates them (exact depth, raster colour)."""
    from ..benchmark.splits import SPLITS, default_cache, ensure_scene

    return [ensure_scene(default_cache(), split, spec, synth_args=["--renderer", "raster"], log=log)
            for spec in SPLITS[split][:count]]


def tsdf_section(frames: Frames, peer: Open3DPeer | None, voxels: list[float], repeats: int,
                 config: ReconstructionConfig) -> list[dict]:
    """Product and peer runs interleaved (one of each per round), so that a change in the shared
    machine's load during the section hits both tools alike and the ratios stay fair."""
    rows = []
    for voxel in voxels:
        log(f"tsdf: {len(frames)} frames at {voxel * 100:g} cm")
        product = {t: stages.tsdf_params(voxel, t, config) for t in (1, None)}
        runs = {("product", t): [] for t in product}
        for params in product.values():
            stages.fuse(frames, params)  # warm-up
        last: dict = {}
        for _ in range(max(1, repeats)):
            for t, params in product.items():
                timing = timed(lambda: stages.fuse(frames, params), 1, 0)
                runs["product", t].append(timing.median)
                last["product", t] = {"vertices": len(stages.mesh(timing.result).vertices)}
            for t in ((None, 1) if peer is not None else ()):  # its own warm-up per call
                r = peer.tsdf(frames.depth, "capture", voxel, voxel * config.trunc_voxels,
                              config.max_depth, 1, t)
                runs.setdefault(("peer", t), []).append(r["median_s"])
                last["peer", t] = r
        for (tool, t), rs in runs.items():
            median = statistics.median(rs)
            name = "product" if tool == "product" else f"Open3D {peer.version} ScalableTSDFVolume"
            rows.append({"tool": name, "threads": t or "default", "voxel": voxel,
                         "frames": len(frames), "median_s": median, "runs_s": rs,
                         "frames_per_s": len(frames) / median,
                         "vertices": last[tool, t]["vertices"]})
    return rows


def grouping_rows(mesh, emb, peer: Open3DPeer | None, name: str, repeats: int,
                  config: ReconstructionConfig, gt: SceneGT | None = None) -> list[dict]:
    """The four groupings of one mesh: seconds, planes, and quality against ``gt`` if given."""
    runs = [("product geometry-only", lambda: stages.group(mesh, None, config))]
    if emb is not None:
        runs.append(("product embedding RANSAC", lambda: stages.group(mesh, emb, config)))
    if emb is not None and gt is None:  # the timing rows: the step Open3D's loop compares to
        runs.append(("product embedding RANSAC, RANSAC step alone",
                     lambda: stages.ransac_alone(mesh, emb, config)))
    rows = []
    for tool, fn in runs:
        t = timed(fn, repeats)
        rows.append({"tool": tool, **t.to_dict(), "planes": stages.plane_count(t.result),
                     "labels": t.result})
    if peer is not None:
        r, labels = peer.grouping(mesh.vertices, mesh.normals, name, repeats, **SEGMENT_PLANE,
                                  seed=config.seed)
        rows.append({"tool": "Open3D segment_plane loop", **r["segment_plane"],
                     "labels": labels["segment_plane"]})
        rows.append({"tool": "Open3D detect_planar_patches", **r["patches"],
                     "labels": labels["patches"]})
    for row in rows:
        labels = row.pop("labels")
        row.update(scene=name, vertices=len(mesh.vertices))
        if gt is not None:
            row.update(gt.score(mesh.vertices, labels))
    return rows


def embeddings_for(frames: Frames, mesh, config: ReconstructionConfig):
    kc = stages.cues(frames, config)
    return stages.mlp_fit(kc, frames, config).embed(mesh.vertices)


def stages_section(frames: Frames, peer: Open3DPeer | None, voxel: float, repeats: int,
                   config: ReconstructionConfig) -> tuple[list[dict], list[dict]]:
    log(f"stages: {len(frames)} keyframes at {voxel * 100:g} cm")
    volume = stages.fuse(frames, stages.tsdf_params(voxel, 1, config))
    rows = []

    def add(stage: str, fn, **extra):
        t = timed(fn, repeats)
        rows.append({"stage": stage, **t.to_dict(), **extra})
        return t.result

    mesh = add("marching cubes (extract_mesh)", lambda: stages.mesh(volume))
    rows[-1]["vertices"] = len(mesh.vertices)
    kc = add("2-D cues (training-free)", lambda: stages.cues(frames, config))
    trainer = add("MLP fit (offline schedule)", lambda: stages.mlp_fit(kc, frames, config))
    emb = add("MLP evaluation on the vertices", lambda: trainer.embed(mesh.vertices))
    rows += mvs_rows(frames, repeats)
    for r in rows:
        r["keyframes"] = len(frames)
    return rows, grouping_rows(mesh, emb, peer, "capture", repeats, config)


def mvs_rows(frames: Frames, repeats: int, n_refs: int = 8) -> list[dict]:
    """Multi-view stereo alone (core/depth/mvs) on the first ``n_refs`` keyframes, sources among
    the keyframes, at the pipeline's MVS width; skipped (with why) if it is not there or fails."""
    try:
        from core.depth.mvs.capture_depth import capture_mvs
    except ImportError as exc:
        return [{"stage": "multi-view stereo", "skipped": f"core/depth/mvs not available ({exc})"}]
    width = getattr(ReconstructionConfig(), "mvs_width", 256)
    keep = list(range(min(n_refs, len(frames))))
    try:  # slow: one warm-up-free run unless more are asked for
        t = timed(lambda: capture_mvs(frames.capture, keep, width), max(1, min(repeats, 2)), 0)
    except Exception as exc:  # another engineer's work in progress: report it, do not fail
        return [{"stage": "multi-view stereo", "skipped": f"{type(exc).__name__}: {exc}"}]
    w, h = t.result[2]
    return [{"stage": f"multi-view stereo ({len(keep)} keyframes, {w}x{h})", **t.to_dict(),
             "per_keyframe_s": t.median / len(keep)}]


def quality_section(scenes: list[Path], peer: Open3DPeer | None, voxel: float, repeats: int,
                    config: ReconstructionConfig) -> list[dict]:
    rows = []
    for scene in scenes:
        log(f"quality: {scene.name}")
        frames = load_frames(scene, keyframes=True, config=config)
        mesh = stages.mesh(stages.fuse(frames, stages.tsdf_params(voxel, 1, config)))
        emb = embeddings_for(frames, mesh, config)
        rows += grouping_rows(mesh, emb, peer, scene.name, repeats, config, SceneGT(scene))
    return rows


def scaling_section(capture: Path, scenes: list[Path], sizes: list[int], voxels: list[float],
                    workdir: Path, config: ReconstructionConfig) -> list[dict]:
    jobs = [(str(capture), ["--frames", str(n)]) for n in sizes]
    jobs += [(str(s), ["--keyframes"]) for s in scenes]
    rows = []
    for k, voxel in enumerate(voxels):
        for path, how in jobs:
            out = workdir / f"scaling-{len(rows)}.json"
            log(f"scaling: {Path(path).name} {' '.join(how)} at {voxel * 100:g} cm")
            cmd = [sys.executable, "-m", "lab.speed.scaling", path, *how, "--voxel", str(voxel),
                   "--mlp-iterations", str(config.mlp_iterations), "--out", str(out)]
            if k > 0:  # the cues and the MLP do not depend on the voxel size
                cmd.append("--no-cues")
            proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                tail = " | ".join(proc.stderr.strip().splitlines()[-3:])
                rows.append({"capture": path, "voxel": voxel, "error": tail})
                continue
            rows.append(json.loads(out.read_text()))
    return rows


def offline_section(capture: Path, keyframes: int, workdir: Path,
                    config: ReconstructionConfig) -> dict:
    out = workdir / "offline"
    cmd = [sys.executable, "-m", "core", "reconstruct", str(capture), "--out", str(out),
           "--max-keyframes", str(keyframes), "--keyframe-translation", "0.05",
           "--mlp-iterations", str(config.mlp_iterations)]
    log(f"offline: {' '.join(cmd[3:])}")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"command": cmd[1:], "error": " | ".join(proc.stderr.strip().splitlines()[-3:])}
    rep = json.loads((out / "report.json").read_text())
    return {"command": ["python", *cmd[1:]], "wall_s": wall, "stage_seconds": rep["stage_seconds"],
            "total_stage_s": rep["total_seconds"], "counts": rep["counts"]}


def run_section(name: str, a: argparse.Namespace, result: dict, peer: Open3DPeer | None,
                scenes: list[Path], workdir: Path, config: ReconstructionConfig) -> None:
    if name == "tsdf":
        frames = load_frames(a.capture, colors=False, config=config)
        result["tsdf"] = tsdf_section(frames, peer, a.voxels, a.repeats, config)
    elif name == "stages":
        frames = load_frames(a.capture, keyframes=True, config=config)
        result["stages"], result["grouping"] = stages_section(
            frames, peer, a.voxels[0], a.repeats, config)
    elif name == "quality":
        result["quality"] = quality_section(scenes, peer, a.voxels[0], a.repeats, config)
    elif name == "offline":
        result["offline"] = offline_section(a.capture, a.offline_keyframes, workdir, config)
    elif name == "online":
        from .online import online_section

        frames = load_frames(a.capture, keyframes=True, config=config)
        result["online"] = online_section(frames, config, a.online_keyframes)
    elif name == "scaling":
        result["scaling"] = scaling_section(a.capture, scenes, a.sizes, a.voxels, workdir,
                                            config)


def save(out: Path, result: dict) -> str:
    """speed.json and speed.md as they stand; returns the markdown."""
    (out / "speed.json").write_text(json.dumps(result, indent=1, default=str))
    text = report.markdown(result)
    (out / "speed.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    sections = [s.strip() for s in a.sections.split(",") if s.strip()]
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        log(f"unknown sections: {', '.join(sorted(unknown))}; known: {', '.join(SECTIONS)}")
        return 2
    config = ReconstructionConfig(mlp_iterations=a.mlp_iterations)
    a.out.mkdir(parents=True, exist_ok=True)
    result = {"capture": str(a.capture), "repeats": a.repeats, "voxels": a.voxels,
              "mlp_iterations": config.mlp_iterations,
              "load_average_start": load_average(), "sections": sections}
    with tempfile.TemporaryDirectory(prefix="airplanes-speed-") as tmp:
        workdir = Path(tmp)
        peer, why = Open3DPeer.find(a.peer_python, workdir)
        result["peer"] = peer.version if peer else f"skipped: {why}"
        if peer is None:
            log(f"Open3D rows skipped: {why}")
        scenes = a.gt_scenes if a.gt_scenes is not None else (
            default_gt_scenes(a.gt_split, a.gt_count)
            if {"quality", "scaling"} & set(sections) else [])
        result["gt_scenes"] = [str(s) for s in scenes]
        for name in sections:
            run_section(name, a, result, peer, scenes, workdir, config)
            save(a.out, result)
    result["load_average_end"] = load_average()
    text = save(a.out, result)
    if result.get("scaling"):
        from .plot import scaling_plot

        plot = a.plot or a.out / "speed-scaling.png"
        scaling_plot(result["scaling"], plot)
        log(f"plot: {plot}")
    sys.stdout.write(text)
    return 0
