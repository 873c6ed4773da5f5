"""The offline pipeline: capture -> keyframes -> depth -> TSDF -> mesh -> planes -> result folder.

Each stage is a plain function in its own module; this file only wires them and records times.
"""

from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .capture import Capture
from .colors import plane_colors
from .config import ReconstructionConfig
from .errors import CaptureError, EmptyResultError, MemoryBudgetError
from .gravity import capture_up, plane_kinds, z_up_alignment
from .images import depth_intrinsics, load_color, load_color_for_depth, load_depth, working_size
from .keyframes import select_keyframes
from .output import ResultWriter
from .plyio import write_ply
from .progress import Progress
from .readers import read_capture

STAGE_WEIGHTS = {"read": 1, "keyframes": 0.5, "depth": 4, "cues": 6, "fusion": 6, "mesh": 2,
                 "embeddings": 8, "grouping": 4, "planarize": 1, "write": 1}


@dataclass
class DepthFrames:
    """Keyframe depth at the working resolution, with matching intrinsics and poses."""

    depths: np.ndarray  # (N, H, W) float32 metres, 0 invalid
    Ks: np.ndarray  # (N, 3, 3)
    poses: np.ndarray  # (N, 4, 4) camera-to-world
    names: list[str]
    color_camera: bool = False  # depth in the colour camera's pixels (MVS), not the depth sensor's


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise MemoryBudgetError("--device cuda was asked for but no CUDA device is available")
    return name


def depth_source(capture: Capture, requested: str) -> str:
    """"sensor" or "mvs" for ``requested`` (auto: sensor when every frame has depth)."""
    if requested == "auto":
        return "sensor" if capture.has_depth else "mvs"
    if requested == "sensor" and not capture.has_depth:
        missing = next(f.name for f in capture.frames if f.depth_path is None)
        raise CaptureError(
            f"{capture.root}: --depth sensor, but frame {missing} has no depth image; use "
            "--depth mvs (or auto) to compute depth from the colour images")
    return requested


def load_keyframe_depth(capture: Capture, keep: list[int], config: ReconstructionConfig,
                        progress=None, device: str = "cpu") -> DepthFrames:
    """Depth of the keyframes ``keep`` of ``capture`` at the working resolution: the sensor's,
    or multi-view stereo's (from all frames' colour) per ``config.depth``."""
    if depth_source(capture, config.depth) == "mvs":
        return mvs_keyframe_depth(capture, keep, config, progress, device)
    keyframes = capture.subset(keep)
    size = working_size(keyframes.frames[0], config.max_width)
    n = len(keyframes.frames)
    need = n * size[0] * size[1] * 4
    budget = (config.memory_budget_gib or 8.0) * 2**30
    if need > budget / 2:
        raise MemoryBudgetError(
            f"{n} keyframes of {size[0]}x{size[1]} depth need {need / 2**30:.1f} GiB; "
            "lower --max-keyframes or --max-width")
    depths = np.empty((n, size[1], size[0]), np.float32)
    Ks = np.empty((n, 3, 3))
    for i, frame in enumerate(keyframes.frames):  # one image file per step
        depths[i] = load_depth(keyframes, frame, size)
        Ks[i] = depth_intrinsics(frame, size)
        if progress is not None and i % 8 == 0:
            progress.update(i / n, f"depth {i + 1}/{n}")
    return DepthFrames(depths, Ks, keyframes.poses(), [f.name for f in keyframes.frames])


def mvs_keyframe_depth(capture: Capture, keep: list[int], config: ReconstructionConfig,
                       progress=None, device: str = "cpu") -> DepthFrames:
    from .mvs.capture_depth import capture_mvs

    budget = None if config.memory_budget_gib is None else int(config.memory_budget_gib * 2**30)
    result, Ks, _ = capture_mvs(capture, keep, config.mvs_width, device, budget,
                                None if progress is None else progress.update)
    if progress is not None:
        progress.extra["mvs"] = result.seconds
    return DepthFrames(result.depths, Ks, capture.poses()[keep],
                       [capture.frames[i].name for i in keep], color_camera=True)


def reconstruct(capture_path: str | Path, out_dir: str | Path, config: ReconstructionConfig,
                progress: Progress) -> dict:
    """Run the whole offline pipeline and write the result folder atomically; return a summary."""
    from .grouping import group_planes
    from .meshing import extract_mesh
    from .planarize import planarize

    device = resolve_device(config.device)
    with ResultWriter(out_dir) as writer:
        progress.stage("read", "reading the capture")
        capture = read_capture(capture_path).scaled(config.scale)

        progress.stage("keyframes", "selecting keyframes")
        keep = select_keyframes(capture.poses(), config.keyframe_translation,
                                config.keyframe_rotation_deg, config.max_keyframes)
        keyframes = capture.subset(keep)

        progress.stage("depth", f"depth ({depth_source(capture, config.depth)})")
        frames = load_keyframe_depth(capture, keep, config, progress, device)

        cues = provider = None
        if config.method != "geometry":
            progress.stage("cues", f"2-D plane cues ({config.cues})")
            cues, provider = keyframe_cues(keyframes, frames, config, progress)

        progress.stage("fusion", "fusing depth into the TSDF")
        volume = fuse(frames, config, device, fusion_channels(frames, cues, provider, config),
                      progress)

        progress.stage("mesh", "extracting the mesh")
        mesh = extract_mesh(volume, keep_mask=planar_keep_mask(volume, config))
        del volume

        embeddings = None
        if config.method == "airplanes":
            progress.stage("embeddings", "fitting the per-scene embedding MLP")
            embeddings = mlp_embeddings(frames, cues, provider, mesh.vertices, config, progress)
        elif config.method == "airplanes-fused":
            embeddings = mesh.features[:, 1:]  # channel 0 is the planar probability

        progress.stage("grouping", f"finding planes ({config.method})")
        labels = group_planes(mesh.vertices, mesh.normals, mesh.edges,
                              method="geometry" if embeddings is None else "embedding",
                              embeddings=embeddings, params=grouping_params(config),
                              progress=progress.update, device=device)

        progress.stage("planarize", "planarizing")
        planar = planarize(mesh.vertices, mesh.faces, mesh.normals, labels)
        if len(planar.normals) == 0:
            raise EmptyResultError("no planes were found in the reconstructed mesh")

        progress.stage("write", "writing results")
        summary = write_results(writer, capture, keep, config, mesh, planar, embeddings, device,
                                progress)
        writer.commit()
    progress.done(str(out_dir), summary)
    return summary


def fusion_channels(frames: DepthFrames, cues, provider, config: ReconstructionConfig):
    """TSDF feature channels: for airplanes-fused the planar probability and the per-pixel
    embedding, for airplanes the planar probability when the planar mask is on, else None."""
    threshold = config.planar_mask_threshold()
    if config.method == "geometry" or (config.method == "airplanes" and threshold <= 0):
        return None
    from .airplanes_method import fused_embedding_channels

    channels = "all" if config.method == "airplanes-fused" else "planar"
    return fused_embedding_channels(None, frames.depths, frames.Ks, provider, cues=cues,
                                    channels=channels, lazy=True)


def planar_keep_mask(volume, config: ReconstructionConfig):
    """Voxels whose fused planar probability (feature channel 0) reaches the threshold (NOTES.md
    step 2), for the AirPlanes methods; None keeps every voxel."""
    threshold = config.planar_mask_threshold()
    if config.method == "geometry" or threshold <= 0 or volume.n_features == 0:
        return None
    return volume.feature_channel(0) >= threshold


def grouping_params(config: ReconstructionConfig):
    from .grouping import GroupingParams

    return GroupingParams(seed=config.seed, embedding_threshold=config.embedding_radius,
                          embedding_normal_threshold=config.embedding_normal_threshold,
                          merge_embedding_distance=config.merge_embedding_distance)


def fuse(frames: DepthFrames, config: ReconstructionConfig, device: str, features, progress):
    from .tsdf import TSDFParams, fuse_tsdf

    params = TSDFParams(voxel_size=config.voxel_size, trunc_voxels=config.trunc_voxels,
                        max_depth=config.max_depth, weight_cap=config.weight_cap)
    if config.memory_budget_gib is not None:
        params.memory_budget_bytes = int(config.memory_budget_gib * 2**30)
    return fuse_tsdf(frames.depths, frames.Ks, frames.poses, params, features=features,
                     device=device, progress=progress.update)


def keyframe_cues(keyframes: Capture, frames: DepthFrames, config: ReconstructionConfig,
                  progress: Progress):
    """The 2-D plane cues of every keyframe, and the provider that made them."""
    from .airplanes_method import compute_cues
    from .cues import make_provider
    from .cues.oracle import OracleCues

    if config.cues == "oracle":
        root = Path(config.instances).parent.parent if config.instances else keyframes.root
        provider = OracleCues.from_scene(root, frames.names)
    else:
        provider = make_provider(config.cues, weights=config.weights)
    size = (frames.depths.shape[2], frames.depths.shape[1])
    load = load_color if frames.color_camera else load_color_for_depth
    colors = [load(f, size) for f in keyframes.frames]
    return compute_cues(colors, frames.depths, frames.Ks, provider, progress=progress.update), provider


def mlp_embeddings(frames: DepthFrames, cues, provider, vertices: np.ndarray,
                   config: ReconstructionConfig, progress: Progress) -> np.ndarray:
    from .airplanes_method import AirplanesParams, vertex_embeddings
    from .embedding_mlp import MLPParams

    mlp = MLPParams(offline_iterations=config.mlp_iterations, offline_frames=config.mlp_frames,
                    n_frequencies=config.mlp_frequencies, seed=config.seed)
    params = AirplanesParams(max_depth=config.max_depth, mlp=mlp)
    timings: dict = {}
    emb = vertex_embeddings(None, frames.depths, frames.Ks, frames.poses, vertices, provider,
                            params, progress.update, cues=cues, timings=timings)
    progress.extra["mlp"] = timings
    return emb


def write_results(writer: ResultWriter, capture: Capture, keep: list[int],
                  config: ReconstructionConfig, mesh, planar, embeddings, device: str,
                  progress: Progress) -> dict:
    up = world_up(capture, planar, config.up)
    kinds = plane_kinds(planar.normals, planar.centroids, planar.areas, up)
    colors = plane_colors(len(planar.normals))
    rgb = (colors[planar.plane_id] * 255).round().astype(np.uint8)
    mesh_attrs = {"nx": mesh.normals[:, 0], "ny": mesh.normals[:, 1], "nz": mesh.normals[:, 2]}
    planar_attrs = {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
                    "plane_id": planar.plane_id.astype(np.int32)}
    if embeddings is not None:
        emb = np.asarray(embeddings, np.float32)
        mesh_attrs.update({f"emb_{k}": emb[:, k] for k in range(emb.shape[1])})
        planar_emb = emb[planar.source_index]
        planar_attrs.update({f"emb_{k}": planar_emb[:, k] for k in range(emb.shape[1])})
    write_ply(writer.path("planar_mesh.ply"), planar.vertices, planar.faces, planar_attrs)
    write_ply(writer.path("mesh.ply"), mesh.vertices, mesh.faces, mesh_attrs)
    planes = [{
        "id": i, "normal": planar.normals[i].tolist(), "offset": float(planar.offsets[i]),
        "centroid": planar.centroids[i].tolist(), "area": float(planar.areas[i]),
        "vertex_count": int(planar.vertex_counts[i]), "color": colors[i].tolist(), "kind": str(kinds[i]),
    } for i in range(len(planar.normals))]
    writer.write_json("planes.json", {"version": 1, "capture": str(capture.root),
                                      "method": config.method, "up": up.tolist(),
                                      "z_up_alignment": z_up_alignment(up).tolist(),
                                      "planes": planes})
    summary = {"planes": len(planes), "keyframes": len(keep), "frames": len(capture.frames),
               "mesh_vertices": int(len(mesh.vertices)),
               "planar_vertices": int(len(planar.vertices))}
    progress.end()
    writer.write_json("report.json", {
        "complete": True, "version": __version__, "capture": str(capture.root),
        "capture_format": capture.format, "keyframes": [capture.frames[i].name for i in keep],
        "config": config.to_dict(), "planar_mask_threshold": config.planar_mask_threshold(),
        "stage_seconds": dict(progress.stage_seconds),
        "substage_seconds": progress.extra,
        "total_seconds": sum(progress.stage_seconds.values()), "counts": summary,
        "device": device, "libraries": library_versions()})
    return summary


def world_up(capture: Capture, planar, override: str = "auto") -> np.ndarray:
    """The capture's up vector: ``override`` (e.g. "+z", "-y") or estimated from the cameras and
    refined by the largest near-horizontal plane (the floor or ceiling)."""
    if override != "auto":
        axis = np.zeros(3)
        axis["xyz".index(override[-1])] = -1.0 if override.startswith("-") else 1.0
        return axis
    by_area = np.argsort(-planar.areas, kind="stable")
    return capture_up(capture, floor_normal_candidates=planar.normals[by_area])


def library_versions() -> dict:
    import cv2
    import scipy
    import skimage
    import torch

    return {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
            "scikit-image": skimage.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "platform": platform.platform()}
