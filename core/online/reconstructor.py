"""The state of one online run: the growing TSDF, the per-scene MLP and the last plane assignment.

Per keyframe (:meth:`OnlineReconstructor.add_keyframe`): depth fused into the TSDF, the
keyframe's 2-D cues computed, the MLP updated with the paper's online schedule (10 iterations,
``EmbeddingTrainer.step``). With ``overlap_mlp`` (the default) a keyframe's MLP update runs in a
worker thread while the next keyframe is fused and its cues computed (torch, SLIC, OpenCV and
numpy release the GIL, so two cores can both work); the MLP sees the same keyframes in the same
order as without it, so the weights are the same. ``wait`` is the time a keyframe waited for the
previous one's MLP, ``wall`` the keyframe path's own time (what bounds the keyframe rate).
Per update (:meth:`OnlineReconstructor.update`, every K keyframes): the mesh re-extracted (while
the last keyframe's MLP update finishes), embeddings evaluated on its vertices, planes by
mean-shift with geometry (``core.online.planes``), planarized, ids kept stable by Hungarian
matching against the last update (``core.online.tracking``). Each step's wall time goes into
:attr:`timings`.

TSDF bounds: unknown in advance, so the volume grows (``core.fusion.tsdf.grow_volume``) when a
frame's back-projected depth reaches beyond it, by ``grow_margin`` metres more than needed so that a
moving camera does not grow it on every frame. Mesh extraction is over the whole volume each
update (``core.fusion.meshing.extract_mesh`` crops to the observed surface); it is not incremental.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ..embeddings.airplanes import compute_cues, training_samples
from ..embeddings.mlp import EmbeddingTrainer, MLPParams
from ..errors import EmptyResultError
from ..fusion.meshing import Mesh, extract_mesh
from ..fusion.tsdf import TSDFParams, TSDFVolume, estimate_bounds, grow_volume
from ..planes.planarize import PlanarResult, planarize
from .planes import OnlinePlaneParams, online_planes
from .tracking import correspondence, match_tracks

TIMED = ("read", "fusion", "cues", "mlp", "wait", "mesh", "embed", "clustering")


@dataclass
class Update:
    mesh: Mesh
    embeddings: np.ndarray  # (V, 3) per mesh vertex
    labels: np.ndarray  # (V,) 0..P-1 in order of track id, -1 none
    track_ids: np.ndarray  # (P,) stable id of each plane
    planar: PlanarResult
    changed_fraction: float | None  # label stability against the previous update


@dataclass
class OnlineReconstructor:
    tsdf: TSDFParams
    mlp: MLPParams
    planes: OnlinePlaneParams = field(default_factory=OnlinePlaneParams)
    provider: object = None
    device: str = "cpu"
    max_depth: float = 3.0
    grow_margin: float = 1.0  # metres added around a frame that reaches beyond the volume
    overlap_mlp: bool = True  # a keyframe's MLP update runs while the next one is fused and cued

    def __post_init__(self):
        self.volume: TSDFVolume | None = None
        self.trainer = EmbeddingTrainer(self.mlp)
        self.keyframes = 0
        self._points = np.zeros((0, 3), np.float32)  # mesh vertices of the last update
        self._tracks = np.zeros(0, np.int64)  # their track ids
        self._next_id = 0
        self.timings: list[dict] = []  # one dict of seconds per keyframe
        self._pool = ThreadPoolExecutor(1) if self.overlap_mlp else None
        self._pending: Future | None = None

    # -- per keyframe ---------------------------------------------------------------------------

    def add_keyframe(self, color, depth, K, pose, read_seconds: float = 0.0) -> dict:
        """Fuse, compute cues and update the MLP for one keyframe; returns its timings (with
        ``overlap_mlp``, ``mlp`` arrives once the update is done: :meth:`wait_mlp`)."""
        t = {"read": read_seconds}
        t0 = time.perf_counter()
        self._fuse(depth, K, pose)
        t1 = time.perf_counter()
        kc = compute_cues([color], [depth], [K], self._cue_provider(self.keyframes))
        (samples,) = training_samples(kc, np.asarray(pose)[None], self.max_depth)
        t2 = time.perf_counter()
        self.wait_mlp()
        t3 = time.perf_counter()
        t.update(fusion=t1 - t0, cues=t2 - t1, wait=t3 - t2)
        if self._pool is None:
            self._train(samples, t)
        else:
            self._pending = self._pool.submit(self._train, samples, t)
        t["wall"] = time.perf_counter() - t0
        self.keyframes += 1
        self.timings.append(t)
        return t

    def _train(self, samples, t: dict) -> None:
        t0 = time.perf_counter()
        self.trainer.add_keyframe(samples.points, samples.embeddings, samples.normals)
        self.trainer.step(self.mlp.iterations_per_keyframe)
        t["mlp"] = time.perf_counter() - t0

    def wait_mlp(self) -> None:
        """Wait for the MLP update in flight (re-raising its error, if any)."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def close(self) -> None:
        """Finish the MLP update in flight and stop the worker thread."""
        try:
            self.wait_mlp()
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)

    def _cue_provider(self, keyframe: int):
        """The provider called as for keyframe ``keyframe`` of the run (compute_cues numbers the
        frames it is given from 0; the oracle reads the mask of the keyframe's own index)."""
        provider = self.provider
        return lambda color, depth, K, index=None: provider(color, depth, K, index=keyframe)

    def _fuse(self, depth, K, pose) -> None:
        p = self.tsdf
        try:
            lo, hi = estimate_bounds(np.asarray(depth)[None], np.asarray(K)[None],
                                     np.asarray(pose)[None], p.max_depth,
                                     pad=p.trunc + p.voxel_size)
        except EmptyResultError:
            return  # no valid depth in this frame: nothing to fuse
        if self.volume is None:
            lo, hi = lo - self.grow_margin, hi + self.grow_margin
            dims = np.floor((hi - lo) / p.voxel_size).astype(np.int64) + 2
            self.volume = TSDFVolume.allocate(lo, dims, p, device=self.device)
        else:
            end = self.volume.origin + np.asarray(self.volume.dims) * self.volume.voxel_size
            if (lo < self.volume.origin).any() or (hi > end).any():
                self.volume = grow_volume(self.volume,
                                          np.minimum(lo - self.grow_margin, self.volume.origin),
                                          np.maximum(hi + self.grow_margin, end), p)
        self.volume.integrate(depth, K, pose)

    # -- per update -----------------------------------------------------------------------------

    def update(self) -> Update | None:
        """Planes of everything fused so far, or None while there is no surface yet. Its
        timings are added to the last keyframe's."""
        t = self.timings[-1] if self.timings else {}
        if self.volume is None:
            self.wait_mlp()
            return None
        t0 = time.perf_counter()
        try:
            mesh = extract_mesh(self.volume)  # beside the last keyframe's MLP update
        except EmptyResultError:
            self.wait_mlp()
            return None
        tw = time.perf_counter()
        self.wait_mlp()
        t1 = time.perf_counter()
        t["wait"] = t.get("wait", 0.0) + t1 - tw
        emb = self.trainer.embed(mesh.vertices)
        t2 = time.perf_counter()
        labels = online_planes(mesh.vertices, mesh.normals, mesh.edges, emb, self.planes)
        tracked = match_tracks(self._tracks, correspondence(self._points, mesh.vertices,
                                                            2 * self.tsdf.voxel_size),
                               labels, self._next_id)
        # Planes numbered in order of track id, so a plane keeps its place in planes.json.
        order = np.argsort(tracked.track_ids, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        labels = np.where(labels >= 0, rank[np.maximum(labels, 0)], -1)
        track_ids = tracked.track_ids[order]
        planar = planarize(mesh.vertices, mesh.faces, mesh.normals, labels)
        t3 = time.perf_counter()
        had_planes = bool((self._tracks >= 0).any())
        self._points = mesh.vertices
        self._tracks = np.where(labels >= 0, track_ids[np.maximum(labels, 0)], -1)
        self._next_id = tracked.next_id
        t.update(mesh=tw - t0, embed=t2 - t1, clustering=t3 - t2)
        t["wall"] = t.get("wall", 0.0) + t3 - t0
        return Update(mesh, emb, labels, track_ids, planar,
                      tracked.changed_fraction if had_planes else None)
