"""The product's stages as the speed benchmark calls them: each a plain call on preloaded inputs,
with the pipeline's defaults (core/config.py), so a timing measures the stage and nothing else."""

from __future__ import annotations

import numpy as np

from core.config import ReconstructionConfig
from core.cues import make_provider
from core.embeddings.airplanes import KeyframeCues, compute_cues, training_samples
from core.embeddings.mlp import EmbeddingTrainer, fit_offline
from core.fusion.meshing import Mesh, extract_mesh
from core.fusion.tsdf import TSDFParams, TSDFVolume, fuse_tsdf
from core.planes.grouping import group_planes, sequential_ransac

from .inputs import Frames


def tsdf_params(voxel: float, threads: int | None = 1,
                config: ReconstructionConfig | None = None) -> TSDFParams:
    """The pipeline's TSDF parameters at ``voxel`` metres; ``threads`` None = torch's default."""
    params = (config or ReconstructionConfig()).tsdf_params()
    params.voxel_size, params.cpu_threads = voxel, threads
    return params


def fuse(frames: Frames, params: TSDFParams) -> TSDFVolume:
    d = frames.depth
    return fuse_tsdf(d.depths, d.Ks, d.poses, params, device="cpu")


def mesh(volume: TSDFVolume) -> Mesh:
    return extract_mesh(volume)


def cues(frames: Frames, config: ReconstructionConfig | None = None) -> KeyframeCues:
    """The default (training-free) 2-D cues of every frame."""
    if frames.colors is None:
        raise ValueError(f"{frames.capture.root}: the frames were loaded without colour")
    provider = make_provider((config or ReconstructionConfig()).cues)
    return compute_cues(frames.colors, frames.depth.depths, frames.depth.Ks, provider)


def mlp_fit(kc: KeyframeCues, frames: Frames, config: ReconstructionConfig | None = None
            ) -> EmbeddingTrainer:
    """The per-scene MLP fitted with the offline schedule, as the pipeline does."""
    c = config or ReconstructionConfig()
    return fit_offline(training_samples(kc, frames.depth.poses, c.max_depth), c.mlp_params())


def group(m: Mesh, embeddings: np.ndarray | None = None,
          config: ReconstructionConfig | None = None) -> np.ndarray:
    """Geometry-only grouping (``embeddings`` None) or the embedding RANSAC, CPU."""
    params = (config or ReconstructionConfig()).grouping_params()
    return group_planes(m.vertices, m.normals, m.edges,
                        method="geometry" if embeddings is None else "embedding",
                        embeddings=embeddings, params=params, device="cpu")


def ransac_alone(m: Mesh, embeddings: np.ndarray | None = None,
                 config: ReconstructionConfig | None = None) -> np.ndarray:
    """The sequential RANSAC step of :func:`group` alone (no merge, split, refit): the part that
    Open3D's ``segment_plane`` loop does, CPU."""
    params = (config or ReconstructionConfig()).grouping_params()
    return sequential_ransac(m.vertices, m.normals,
                             "geometry" if embeddings is None else "embedding", params,
                             embeddings=embeddings, device="cpu")


def plane_count(labels: np.ndarray) -> int:
    return int(labels.max()) + 1 if len(labels) and labels.max() >= 0 else 0
