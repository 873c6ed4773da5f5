"""The AirPlanes method's per-vertex embeddings: 2-D cues per keyframe -> per-scene MLP -> mesh
vertices.

Stages (docs/METHOD.md, Cues and Embeddings), each timed into ``timings`` (seconds, for
report.json):

- ``cues``: the provider runs on every keyframe at the cue resolution (256 wide by default, the
  aspect ratio of the input: 256x192 for 4:3, the paper's output size); colour is resized with
  area averaging, depth with nearest neighbour, K scaled to match (:func:`compute_cues`);
- ``mlp_fit``: each keyframe's valid pixels (depth in (0, 3 m], a normal) are back-projected to
  world points with the keyframe's depth, K and camera-to-world pose; the MLP is fitted with the
  offline schedule (or ``params.schedule = "online"``, the paper's literal one), see
  :mod:`core.embeddings.mlp`;
- ``mlp_embed``: the MLP evaluated on every mesh vertex.

:func:`fused_embedding_channels` gives the same cues as per-pixel TSDF feature channels at the
depth resolution -- channel 0 the planar probability (bilinear), channels 1.. the per-pixel
embedding (nearest) -- for the planar-probability channel and for the "no test-time optimisation"
ablation (per-pixel embeddings averaged in the volume instead of the MLP). Pass ``cues=`` (from
:func:`compute_cues`) to both functions to run the provider only once per keyframe.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..cues.base import CUE_SIZE, CueProvider, PlaneCues, resize_inputs
from ..cues.normals import backproject_at
from ..depth import MAX_DEPTH_M
from ..imageio import fit_width
from .mlp import EmbeddingTrainer, KeyframeSamples, MLPParams, fit_offline, fit_online

ProgressFn = Callable[[float, str], None]
SCHEDULES = ("offline", "online")


@dataclass
class AirplanesParams:
    cue_width: int = CUE_SIZE[0]  # cue resolution width; height keeps the input's aspect ratio
    max_depth: float = MAX_DEPTH_M  # pixels beyond this are not used to train the MLP
    schedule: str = "offline"     # "offline" (default) or "online" (the paper's literal schedule)
    # Keyframes whose cues are computed at once, in threads: the training-free provider spends
    # most of its time in SLIC, OpenCV and numpy, which release the GIL (the same cues: each
    # keyframe's are computed alone).
    cue_threads: int = 2
    mlp: MLPParams = field(default_factory=MLPParams)


@dataclass
class KeyframeCues:
    """The provider's output for every keyframe, with the cue-resolution depth and intrinsics."""

    cues: list[PlaneCues]
    depths: np.ndarray  # (N, h, w) float32 at the cue resolution
    Ks: np.ndarray  # (N, 3, 3) at the cue resolution
    seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.cues)


def _sub(progress: ProgressFn | None, lo: float, hi: float) -> ProgressFn | None:
    if progress is None:
        return None
    return lambda f, msg: progress(lo + (hi - lo) * float(f), msg)


def compute_cues(colors, depths, Ks, provider: CueProvider, params: AirplanesParams | None = None,
                 progress: ProgressFn | None = None) -> KeyframeCues:
    """Run ``provider`` on every keyframe at the cue resolution.

    ``colors`` (N, H, W, 3) float [0, 1] (or uint8) and ``depths`` (N, H, W) metres at one
    resolution with intrinsics ``Ks`` (N, 3, 3); sequences of per-frame arrays are fine.
    """
    p = params or AirplanesParams()
    n = len(depths)
    if len(colors) != n or len(Ks) != n:
        raise ValueError(
            f"{n} depth images but {len(colors)} colour images and {len(Ks)} intrinsics")
    t0 = time.perf_counter()

    def one(i: int):  # one keyframe per call: the provider is per image
        h, w = np.shape(depths[i])
        c, d, K = resize_inputs(colors[i], depths[i], Ks[i], fit_width((w, h), p.cue_width))
        return provider(c, d, K, index=i).check(), d, K

    out, ds, ks = [], [], []
    threads = max(1, min(int(p.cue_threads), n))
    with ThreadPoolExecutor(threads) if threads > 1 else nullcontext() as pool:
        # One keyframe (the online mode) or one thread: no pool to start.
        results = map(one, range(n)) if pool is None else pool.map(one, range(n))
        for i, (cues, d, K) in enumerate(results):  # in keyframe order
            out.append(cues)
            ds.append(d)
            ks.append(K)
            if progress is not None:
                progress((i + 1) / n, f"plane cues {i + 1}/{n}")
    return KeyframeCues(out, np.stack(ds) if ds else np.zeros((0, 1, 1), np.float32),
                        np.stack(ks) if ks else np.zeros((0, 3, 3)), time.perf_counter() - t0)


def training_samples(kc: KeyframeCues, poses,
                     max_depth: float = MAX_DEPTH_M) -> list[KeyframeSamples]:
    """Per keyframe: world points, cue embeddings and camera normals of its usable pixels."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) != len(kc):
        raise ValueError(f"{len(kc)} keyframes of cues but {len(poses)} poses")
    frames = []
    for cues, d, K, pose in zip(kc.cues, kc.depths, kc.Ks, poses):
        # Flat pixel indices and take(): the rows of boolean indexing, several times faster.
        idx = np.flatnonzero(cues.valid & (d > 0) & (d <= max_depth))
        pc = backproject_at(d, K, idx)
        pw = (pc @ pose[:3, :3].T + pose[:3, 3]).astype(np.float32)
        frames.append(KeyframeSamples(pw, _pixel_rows(cues.embedding, idx),
                                      _pixel_rows(cues.normals, idx)))
    return frames


def _pixel_rows(image: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(N, C) rows of an (H, W, C) ``image`` at flat pixel indices ``idx``."""
    return np.take(image.reshape(-1, image.shape[-1]), idx, axis=0)


def fit_embeddings(kc: KeyframeCues, poses, params: AirplanesParams | None = None,
                   progress: ProgressFn | None = None) -> EmbeddingTrainer:
    """Fit the per-scene MLP to the keyframes' cues with ``params.schedule``."""
    p = params or AirplanesParams()
    if p.schedule not in SCHEDULES:
        raise ValueError(
            f"unknown MLP schedule {p.schedule!r}; choose one of {', '.join(SCHEDULES)}")
    frames = training_samples(kc, poses, p.max_depth)
    mlp = p.mlp
    if mlp.max_depth != p.max_depth:
        mlp = MLPParams(**{**mlp.__dict__, "max_depth": p.max_depth})
    fit = fit_offline if p.schedule == "offline" else fit_online
    return fit(frames, mlp, progress)


def vertex_embeddings(colors, depths, Ks, poses, vertices, provider: CueProvider,
                      params: AirplanesParams | None = None, progress: ProgressFn | None = None, *,
                      cues: KeyframeCues | None = None, timings: dict | None = None) -> np.ndarray:
    """(V, 3) float32 AirPlanes embeddings of mesh ``vertices`` (V, 3) world points.

    Runs the cue provider on each keyframe (unless ``cues`` are given), trains the per-scene MLP on
    the back-projected pixels and evaluates it on the vertices. ``timings`` (a dict) receives
    ``cues``, ``mlp_fit`` and ``mlp_embed`` seconds; ``progress(fraction, message)`` covers all.
    """
    p = params or AirplanesParams()
    if cues is None:
        cues = compute_cues(colors, depths, Ks, provider, p, _sub(progress, 0.0, 0.4))
        if timings is not None:
            timings["cues"] = cues.seconds
    t0 = time.perf_counter()
    trainer = fit_embeddings(cues, poses, p, _sub(progress, 0.4, 0.95))
    t1 = time.perf_counter()
    verts = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    if progress is not None:
        progress(0.95, f"embedding {len(verts)} vertices")
    emb = trainer.embed(verts)
    t2 = time.perf_counter()
    if timings is not None:
        timings["mlp_fit"] = t1 - t0
        timings["mlp_embed"] = t2 - t1
        timings["mlp_iterations"] = trainer.iterations
    if progress is not None:
        progress(1.0, "embeddings done")
    return emb


def _channels(c: PlaneCues, depth: np.ndarray, channels: str) -> np.ndarray:
    h, w = depth.shape
    if c.shape == (h, w):
        prob, emb = c.planar_prob, c.embedding
    else:
        prob = cv2.resize(c.planar_prob, (w, h), interpolation=cv2.INTER_LINEAR)
        emb = cv2.resize(c.embedding, (w, h), interpolation=cv2.INTER_NEAREST).reshape(h, w, -1)
    has = depth > 0
    parts = []
    if channels in ("all", "planar"):
        parts.append(np.where(has, prob, 0)[None])
    if channels in ("all", "embedding"):
        parts.append(np.where(has[None], np.moveaxis(emb, -1, 0), 0))
    return np.concatenate(parts, 0).astype(np.float32)


class FusedChannels:
    """Lazy (N, C, H, W) sequence of per-keyframe TSDF feature channels (``fuse_tsdf`` accepts
    sequences of per-frame arrays): frame ``i`` is upsampled only when asked for, so the feature
    images of hundreds of 640x480 keyframes are never all in memory at once."""

    def __init__(self, cues: KeyframeCues, depths, channels: str = "all"):
        if channels not in ("all", "planar", "embedding"):
            raise ValueError(f"channels must be all, planar or embedding, got {channels!r}")
        if len(cues) != len(depths):
            raise ValueError(f"{len(cues)} keyframes of cues for {len(depths)} depth images")
        shapes = {np.shape(d) for d in depths}
        if len(shapes) > 1:
            raise ValueError("all depth images must have one size")
        self.cues, self.depths, self.channels = cues, depths, channels

    def __len__(self) -> int:
        return len(self.cues)

    def __getitem__(self, i: int) -> np.ndarray:
        return _channels(self.cues.cues[i], np.asarray(self.depths[i]), self.channels)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def num_channels(self) -> int:
        dim = self.cues.cues[0].dim if len(self.cues) else 0
        return {"all": 1 + dim, "planar": 1, "embedding": dim}[self.channels]


def fused_embedding_channels(colors, depths, Ks, provider: CueProvider,
                             params: AirplanesParams | None = None,
                             progress: ProgressFn | None = None, *,
                             cues: KeyframeCues | None = None, timings: dict | None = None,
                             channels: str = "all", lazy: bool = False):
    """(N, C, H, W) float32 TSDF feature channels at the resolution of ``depths``.

    ``channels="all"``: channel 0 the planar probability (bilinear upsampling), channels 1..D the
    per-pixel embedding (nearest); ``"planar"`` or ``"embedding"``: only those. Pixels without
    depth get 0 (they are not fused anyway). ``lazy=True`` returns a :class:`FusedChannels`
    sequence instead of one array (for many or large keyframes).
    """
    p = params or AirplanesParams()
    if cues is None:
        cues = compute_cues(colors, depths, Ks, provider, p, progress)
        if timings is not None:
            timings["cues"] = cues.seconds
    seq = FusedChannels(cues, depths, channels)
    if lazy:
        return seq
    if len(seq) == 0:
        return np.zeros((0, seq.num_channels, 1, 1), np.float32)
    return np.stack(list(seq))


__all__ = [
    "SCHEDULES",
    "AirplanesParams",
    "FusedChannels",
    "KeyframeCues",
    "compute_cues",
    "fit_embeddings",
    "fused_embedding_channels",
    "training_samples",
    "vertex_embeddings",
]
