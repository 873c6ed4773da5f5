"""The offline pipeline: capture -> keyframes -> depth -> TSDF -> mesh -> planes -> result folder.

Each stage is a plain function in its own package; this module only wires them and records times.
"""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path

import numpy as np

from .capture import Capture
from .config import ReconstructionConfig
from .depth.keyframes import DepthFrames, depth_source, load_keyframe_depth
from .depth.sensor import load_color_for_depth
from .errors import EmptyResultError
from .imageio import load_color
from .keyframes import select_keyframes
from .progress import Progress
from .readers import read_capture
from .readers.color_intrinsics import with_color_intrinsics
from .results.write import write_result
from .results.writer import ResultWriter
from .runtime import DeferredCall, map_threads, resolve_device, torch_threads

STAGE_WEIGHTS = {"read": 1, "keyframes": 0.5, "depth": 4, "cues": 6, "fusion": 6, "mesh": 2,
                 "embeddings": 8, "grouping": 4, "planarize": 1, "texture": 4, "write": 1}


def stage_weights(config: ReconstructionConfig) -> dict[str, float]:
    """STAGE_WEIGHTS for a run of ``config``: without the texture stage unless it bakes (the
    bar would jump over its share); ``texture`` is about a 100-keyframe room's bake."""
    if config.texture:
        return dict(STAGE_WEIGHTS)
    return {k: v for k, v in STAGE_WEIGHTS.items() if k != "texture"}


def reconstruct(capture_path: str | Path, out_dir: str | Path, config: ReconstructionConfig,
                progress: Progress) -> dict:
    """Run the whole offline pipeline and write the result folder atomically; return a summary."""
    from .fusion.meshing import extract_mesh
    from .planes.grouping import group_planes
    from .planes.planarize import planarize

    device = resolve_device(config.device)
    with ResultWriter(out_dir) as writer:
        progress.stage("read", "reading the capture")
        capture = with_color_intrinsics(read_capture(capture_path), config.color_intrinsics)
        capture = capture.scaled(config.scale).recentred()  # float32-safe

        progress.stage("keyframes", "selecting keyframes")
        keep = select_keyframes(capture.poses(), config.keyframe_translation,
                                config.keyframe_rotation, config.max_keyframes)
        keyframes = capture.subset(keep)

        progress.stage("depth", f"depth ({depth_source(capture, config.depth)})")
        frames = load_keyframe_depth(capture, keep, config, progress, device)

        cues = provider = None
        split = config.color_split_params()
        images = keyframe_images(keyframes, frames) if split is not None else None
        if config.method != "geometry":
            progress.stage("cues", f"2-D plane cues ({config.cues})")
            cues, provider = keyframe_cues(keyframes, frames, config, progress, images)

        progress.stage("fusion", "fusing depth into the TSDF")
        features = fusion_channels(frames, cues, provider, config)
        embeddings = None
        if overlap_fit(config, device):
            # The MLP fit needs only the keyframes and their cues: the TSDF, the mesh and the
            # colour split's vertex colours are made in a thread meanwhile (each on one torch
            # thread, so the two cores take one each; identical results). The fusion and mesh
            # stages then take no time of their own: the thread's seconds go to report.json's
            # substage_seconds "geometry_thread", and any wait for it to the embeddings stage.
            colour = (None if split is None else
                      partial(vertex_colors, keyframes, frames, images=images))
            geometry = DeferredCall(partial(fused_mesh, frames, config, device, features,
                                            colour, progress.extra))

            def geometry_result():
                # a failure of the thread is the fusion's (or the mesh's): reported under that
                # stage, and as soon as the fit's next progress call sees it
                if geometry.failed():
                    progress.stage("fusion", "fusing depth into the TSDF")
                return geometry.result()

            try:
                with torch_threads(1, device):
                    progress.stage("embeddings", "fitting the per-scene embedding MLP")
                    trainer, timings = mlp_fit(frames, cues, config, progress,
                                               lambda: geometry.failed() and geometry_result())
                    mesh, colors = geometry_result()
            finally:
                geometry.wait()
            embeddings = mlp_embed(trainer, mesh.vertices, timings, progress)
        else:
            volume = fuse(frames, config, device, features, progress)
            progress.stage("mesh", "extracting the mesh")
            mesh = extract_mesh(volume, keep_mask=planar_keep_mask(volume, config),
                                **mesh_smoothing(config, frames))
            del volume

            # The colour split's vertex colours need only the mesh and the images: computed in
            # a thread while the MLP fit (one torch thread) keeps the other core busy.
            colors = DeferredCall(None if split is None else
                                  partial(vertex_colors, keyframes, frames, mesh.vertices, images),
                                  background=config.method == "airplanes")
            if config.method == "airplanes":
                progress.stage("embeddings", "fitting the per-scene embedding MLP")
                embeddings = mlp_embeddings(frames, cues, mesh.vertices, config, progress)
            elif config.method == "airplanes-fused":
                embeddings = mesh.features[:, 1:]  # channel 0 is the planar probability
            colors = colors.result()

        progress.stage("grouping", f"finding planes ({config.method})")
        del images
        labels = group_planes(mesh.vertices, mesh.normals, mesh.edges,
                              method="geometry" if embeddings is None else "embedding",
                              embeddings=embeddings,
                              params=config.grouping_params(stereo=frames.source is not None),
                              progress=progress.update, device=device,
                              views=frames, join=config.join_params(), colors=colors,
                              color_split=split)

        progress.stage("planarize", "planarizing")
        planar = planarize(mesh.vertices, mesh.faces, mesh.normals, labels)
        if len(planar.normals) == 0:
            raise EmptyResultError("no planes were found in the reconstructed mesh")

        if config.texture:  # photo textures (core/texture), staged with the result
            from .texture.result import bake_into

            bake_into(writer, keyframes, frames, planar, config, progress)

        progress.stage("write", "writing results")
        progress.end()
        summary = write_result(writer, capture, keep, config, mesh, planar, embeddings, device,
                               progress.stage_seconds, progress.extra,
                               report_extra=depth_report(frames))
        writer.commit()
    progress.done(str(out_dir), summary)
    return summary


def depth_report(frames: DepthFrames) -> dict:
    """report.json's "depth_sources": pixels of stereo depth per source (stereo, completed,
    none); empty for sensor depth."""
    counts = frames.source_counts()
    return {} if counts is None else {"depth_sources": counts}


def fusion_channels(frames: DepthFrames, cues, provider, config: ReconstructionConfig):
    """TSDF feature channels: for airplanes-fused the planar probability and the per-pixel
    embedding, for airplanes the planar probability when the planar mask is on, else None."""
    threshold = config.planar_mask_threshold()
    if config.method == "geometry" or (config.method == "airplanes" and threshold <= 0):
        return None
    from .embeddings.airplanes import fused_embedding_channels

    channels = "all" if config.method == "airplanes-fused" else "planar"
    return fused_embedding_channels(None, frames.depths, frames.Ks, provider, cues=cues,
                                    channels=channels, lazy=True)


def mesh_smoothing(config: ReconstructionConfig, frames: DepthFrames) -> dict:
    """extract_mesh's smoothing arguments: the stereo ones on stereo depth (docs/METHOD.md,
    Fusion), none on sensor depth."""
    if frames.source is None:
        return {}
    return {"smoothing": config.stereo_smoothing}


def planar_keep_mask(volume, config: ReconstructionConfig):
    """Voxels whose fused planar probability (feature channel 0) reaches the threshold
    (docs/METHOD.md, Fusion), for the AirPlanes methods; None keeps every voxel."""
    threshold = config.planar_mask_threshold()
    if config.method == "geometry" or threshold <= 0 or volume.n_features == 0:
        return None
    return volume.feature_channel(0) >= threshold


def fuse(frames: DepthFrames, config: ReconstructionConfig, device: str, features, progress):
    from .fusion.tsdf import fuse_tsdf

    weights = None
    if frames.source is not None:  # stereo depth (docs/METHOD.md, Fusion)
        from .fusion.weights import stereo_weights

        weights = stereo_weights(frames.depths, frames.source, config.stereo_completed_weight,
                                 config.stereo_weight_depth)
    return fuse_tsdf(frames.depths, frames.Ks, frames.poses,
                     config.tsdf_params(stereo=frames.source is not None), features=features,
                     device=device, progress=None if progress is None else progress.update,
                     weights=weights)


def keyframe_cues(keyframes: Capture, frames: DepthFrames, config: ReconstructionConfig,
                  progress: Progress, images=None):
    """The 2-D plane cues of every keyframe, and the provider that made them."""
    from .cues import config_provider
    from .embeddings.airplanes import compute_cues

    provider = config_provider(config, frames.names, keyframes.root)
    colors = keyframe_images(keyframes, frames) if images is None else images
    return compute_cues(colors, frames.depths, frames.Ks, provider,
                        progress=progress.update), provider


def keyframe_images(keyframes: Capture, frames: DepthFrames) -> list[np.ndarray]:
    """Each keyframe's colour in the pixels of its depth map (the cues' and the colour split's
    input): the sensor's colour warped into the depth camera, or the colour camera's own."""
    size = (frames.depths.shape[2], frames.depths.shape[1])
    load = load_color if frames.color_camera else load_color_for_depth
    return list(map_threads(lambda f: load(f, size), keyframes.frames))


def vertex_colors(keyframes: Capture, frames: DepthFrames, vertices: np.ndarray, images=None):
    """Per-vertex CIELAB colour and the number of keyframes that saw each vertex
    (core/planes/appearance.py), for the colour split of planes."""
    from .planes.appearance import vertex_colors as project_colors

    images = keyframe_images(keyframes, frames) if images is None else images
    return project_colors(vertices, frames, images)


def overlap_fit(config: ReconstructionConfig, device: str) -> bool:
    """Whether the offline run fits the MLP while another thread fuses and meshes: the AirPlanes
    method on the CPU with one torch thread for the fusion and one for the fit (the defaults;
    other thread counts keep the stages in turn)."""
    if config.method != "airplanes" or device != "cpu":
        return False
    return config.tsdf_params().cpu_threads == 1 and config.mlp_params().num_threads == 1


def fused_mesh(frames: DepthFrames, config: ReconstructionConfig, device: str, features,
               colour=None, extra: dict | None = None):
    """The TSDF of the keyframes, its mesh and (``colour(vertices)``, if given) the vertex
    colours, for a thread beside the MLP fit; ``extra`` (report.json's substage_seconds) gets
    their seconds as ``geometry_thread``."""
    from .fusion.meshing import extract_mesh

    t0 = time.perf_counter()
    volume = fuse(frames, config, device, features, None)
    t1 = time.perf_counter()
    mesh = extract_mesh(volume, keep_mask=planar_keep_mask(volume, config),
                        **mesh_smoothing(config, frames))
    del volume
    t2 = time.perf_counter()
    colors = None if colour is None else colour(mesh.vertices)
    if extra is not None:
        extra["geometry_thread"] = {"fusion": t1 - t0, "mesh": t2 - t1,
                                    "vertex_colors": time.perf_counter() - t2}
    return mesh, colors


def mlp_fit(frames: DepthFrames, cues, config: ReconstructionConfig, progress: Progress,
            check=None):
    """The per-scene MLP fitted to the keyframes' cues, and the timings dict report.json gets
    (``mlp_fit``, then :func:`mlp_embed` adds the rest). ``check()``, if given, runs at each of
    the fit's progress reports (it may raise to stop the fit)."""
    from .embeddings.airplanes import fit_embeddings

    def report(fraction: float, message: str = "") -> None:
        if check is not None:
            check()
        progress.update(0.95 * fraction, message)

    timings: dict = {}
    t0 = time.perf_counter()
    trainer = fit_embeddings(cues, frames.poses, config.airplanes_params(), report)
    timings["mlp_fit"] = time.perf_counter() - t0
    return trainer, timings


def mlp_embed(trainer, vertices: np.ndarray, timings: dict, progress: Progress) -> np.ndarray:
    """(V, 3) embeddings of the mesh vertices by the fitted MLP (as
    :func:`~core.embeddings.airplanes.vertex_embeddings` evaluates them)."""
    t0 = time.perf_counter()
    emb = trainer.embed(np.asarray(vertices, dtype=np.float32).reshape(-1, 3))
    timings["mlp_embed"] = time.perf_counter() - t0
    timings["mlp_iterations"] = trainer.iterations
    progress.extra["mlp"] = timings
    progress.update(1.0, "embeddings done")
    return emb


def mlp_embeddings(frames: DepthFrames, cues, vertices: np.ndarray, config: ReconstructionConfig,
                   progress: Progress) -> np.ndarray:
    """The MLP fitted to the keyframes' cues (:func:`mlp_fit`), then evaluated on ``vertices``
    (:func:`mlp_embed`): the stages in turn, where :func:`overlap_fit` does not hold."""
    trainer, timings = mlp_fit(frames, cues, config, progress)
    return mlp_embed(trainer, vertices, timings, progress)
