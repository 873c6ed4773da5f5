"""``python -m core reconstruct CAPTURE --out DIR``: the worker the Blender add-on starts.

Progress and the final ``done``/``error`` line follow core/progress.py. Exit codes: 0 done,
1 failed (the last stdout line says why), 2 bad command line, 130 interrupted or cancelled.
"""

from __future__ import annotations

import argparse
import signal
import sys
import traceback

from .config import CUES, DEPTH_SOURCES, METHODS, UP_AXES, ReconstructionConfig
from .errors import AirPlanesError
from .progress import Progress


class Cancelled(Exception):
    pass


def _on_sigterm(signum, frame):  # turn SIGTERM into an exception so staging folders are removed
    raise Cancelled("cancelled")


def build_parser() -> argparse.ArgumentParser:
    d = ReconstructionConfig()
    p = argparse.ArgumentParser(prog="python -m core reconstruct",
                                description="Reconstruct planes from a posed capture.")
    p.add_argument("capture", help="capture folder (7-Scenes / 3DMatch frame layout)")
    p.add_argument("--out", required=True, help="result folder (created; results replace old ones)")
    p.add_argument("--method", choices=METHODS, default=d.method,
                   help="airplanes: 2-D plane cues distilled into 3-D embeddings (default); "
                        "geometry: geometry-only RANSAC; airplanes-fused: per-pixel embeddings "
                        "fused in the TSDF, no test-time optimisation")
    p.add_argument("--cues", choices=CUES, default=d.cues,
                   help="2-D plane cues: default (training-free), oracle (ground-truth masks of "
                        "a synthetic scene), learned (a cue network from --weights)")
    p.add_argument("--weights", help="cue-network weights file for --cues learned")
    p.add_argument("--instances", help="ground-truth instance masks folder (gt/instances) for "
                                       "--cues oracle; default: the capture's own")
    p.add_argument("--voxel-size", type=float, default=d.voxel_size, help="TSDF voxel, metres")
    p.add_argument("--max-depth", type=float, default=d.max_depth, help="depth cut-off, metres")
    p.add_argument("--max-width", type=int, default=d.max_width, help="working image width, pixels")
    p.add_argument("--max-keyframes", type=int, default=None, help="thin keyframes evenly to this")
    p.add_argument("--keyframe-translation", type=float, default=d.keyframe_translation,
                   help="metres of camera motion that make a new keyframe")
    p.add_argument("--keyframe-rotation", type=float, default=d.keyframe_rotation_deg,
                   help="degrees of camera rotation that make a new keyframe")
    p.add_argument("--memory-budget-gib", type=float, default=None,
                   help="refuse volumes larger than this (default: from free memory)")
    p.add_argument("--up", choices=UP_AXES, default=d.up,
                   help="world up axis of the capture (default: from the cameras and the floor)")
    p.add_argument("--mlp-iterations", type=int, default=d.mlp_iterations,
                   help="per-scene embedding MLP: optimisation steps (offline schedule)")
    p.add_argument("--mlp-frames", type=int, default=d.mlp_frames,
                   help="per-scene embedding MLP: keyframes drawn per step")
    p.add_argument("--mlp-frequencies", type=int, default=d.mlp_frequencies,
                   help="per-scene embedding MLP: harmonic encoding frequencies")
    p.add_argument("--embedding-radius", type=float, default=d.embedding_radius,
                   help="RANSAC inlier radius in embedding space (AirPlanes methods)")
    p.add_argument("--embedding-normal-threshold", type=float,
                   default=d.embedding_normal_threshold,
                   help="AirPlanes RANSAC: inliers also need |n_seed . n| above this "
                        "(0: the paper's test, no normal check)")
    p.add_argument("--merge-embedding-distance", type=float, default=d.merge_embedding_distance,
                   help="planes whose median embeddings are closer than this are merged")
    p.add_argument("--scale", type=float, default=d.scale,
                   help="metres per capture unit (for captures whose poses are not metric)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default=d.device)
    p.add_argument("--depth", choices=DEPTH_SOURCES, default=d.depth,
                   help="sensor: the capture's depth images; mvs: multi-view stereo from the "
                        "colour images; auto: sensor when the capture has depth, else mvs")
    p.add_argument("--mvs-width", type=int, default=d.mvs_width,
                   help="multi-view stereo working width, pixels (height keeps the aspect ratio)")
    p.add_argument("--planar-threshold", type=float, default=d.planar_threshold,
                   help="AirPlanes methods: leave voxels with fused planar probability below "
                        "this out of the mesh (0 keeps everything; default: 0.25 with oracle or "
                        "learned cues, 0 with the training-free ones)")
    online = p.add_argument_group("online mode (core/online)")
    online.add_argument("--online", action="store_true",
                        help="incremental: keyframes in order, planes by mean-shift, a partial "
                             "result every --online-every keyframes (method airplanes only)")
    online.add_argument("--online-every", type=int, default=d.online_every, metavar="K",
                        help="update the planes and write a partial result every K keyframes")
    online.add_argument("--follow", action="store_true",
                        help="with --online: wait for new frames in the capture folder")
    online.add_argument("--idle-timeout", type=float, default=d.idle_timeout,
                        help="with --follow: stop after this many seconds without a new frame")
    online.add_argument("--meanshift-bandwidth", type=float, default=d.meanshift_bandwidth)
    online.add_argument("--online-mlp-frames", type=int, default=d.online_mlp_frames,
                        help="frames per MLP iteration (0: the paper's schedule, up to 50)")
    online.add_argument("--meanshift-merge-distance", type=float,
                        default=d.meanshift_merge_distance,
                        help="merge mean-shift planes whose median embeddings are this close")
    return p


def config_from_args(args: argparse.Namespace) -> ReconstructionConfig:
    return ReconstructionConfig(
        method=args.method, cues=args.cues, weights=args.weights, instances=args.instances,
        voxel_size=args.voxel_size, max_depth=args.max_depth,
        max_width=args.max_width, max_keyframes=args.max_keyframes,
        keyframe_translation=args.keyframe_translation, keyframe_rotation_deg=args.keyframe_rotation,
        memory_budget_gib=args.memory_budget_gib, seed=args.seed, up=args.up, scale=args.scale,
        mlp_iterations=args.mlp_iterations, mlp_frames=args.mlp_frames,
        mlp_frequencies=args.mlp_frequencies, embedding_radius=args.embedding_radius,
        embedding_normal_threshold=args.embedding_normal_threshold,
        merge_embedding_distance=args.merge_embedding_distance, device=args.device,
        depth=args.depth, mvs_width=args.mvs_width, planar_threshold=args.planar_threshold,
        online=args.online, online_every=args.online_every, follow=args.follow,
        idle_timeout=args.idle_timeout, meanshift_bandwidth=args.meanshift_bandwidth,
        online_mlp_frames=args.online_mlp_frames or None,
        meanshift_merge_distance=args.meanshift_merge_distance)


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (args.online and args.method != "airplanes") or (args.follow and not args.online):
        parser.error("--online needs --method airplanes, and --follow needs --online")
    config = config_from_args(args)
    progress = Progress(weights=_weights(config.online))
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        if config.online:
            from .online.pipeline import reconstruct_online as reconstruct
        else:
            from .pipeline import reconstruct

        reconstruct(args.capture, args.out, config, progress)
        return 0
    except (Cancelled, KeyboardInterrupt):
        progress.error("cancelled")
        return 130
    except AirPlanesError as exc:
        progress.error(str(exc))
        return 1
    except MemoryError:
        progress.error("out of memory: try a larger --voxel-size, a smaller --max-depth or "
                       "fewer --max-keyframes")
        return 1
    except Exception as exc:  # an unexpected bug: still one error line, details on stderr
        traceback.print_exc(file=sys.stderr)
        progress.error(f"internal error: {type(exc).__name__}: {exc}")
        return 1


def _weights(online: bool = False) -> dict[str, float]:
    if online:
        from .online.pipeline import STAGE_WEIGHTS
    else:
        from .pipeline import STAGE_WEIGHTS

    return STAGE_WEIGHTS
