"""The state of one online run: the growing TSDF, the per-scene MLP and the last plane assignment.

Per keyframe (:meth:`OnlineReconstructor.add_keyframe`): depth fused into the TSDF, the
keyframe's 2-D cues computed, the MLP updated with the online schedule
(``MLPParams.iterations_per_keyframe`` iterations of ``EmbeddingTrainer.step``: the paper's 10,
the worker's ``--online-mlp-iterations``). With ``overlap_mlp`` (the default) a keyframe's MLP
update runs in a worker thread while the next keyframe is fused and its cues computed (torch,
SLIC, OpenCV and numpy release the GIL, so two cores can both work); the MLP sees the same
keyframes in the same order as without it, so the weights are the same. ``wait`` is the time a
keyframe waited for the previous one's MLP, ``wall`` the keyframe path's own time (what bounds
the keyframe rate).
Per update (:meth:`OnlineReconstructor.request_update`, every K keyframes): the mesh
re-extracted, embeddings evaluated on its vertices, planes by mean-shift with geometry
(``core.online.planes``), planarized, ids kept stable by Hungarian matching against the last
update (``core.online.tracking``). With ``background_planes`` (the default) all of that runs in a
planes thread (niceness +``planes_nice``) on a copy of the TSDF and a copy of the MLP as trained up
to the keyframe that asked (queued behind its MLP update), updates one after another in order, so
each equals the in-line one while the next keyframes go on; the keyframe path only copies the TSDF
(it waits only while ``max_queued_updates`` are unfinished). ``latency`` is an update's time from
request to result. Each step's wall time goes into :attr:`timings` (the asking keyframe's).

TSDF bounds: unknown in advance, so the volume grows (``core.fusion.tsdf.grow_volume``) when a
frame's back-projected depth reaches beyond it, by ``grow_margin`` metres more than needed so that a
moving camera does not grow it on every frame. Mesh extraction is over the whole volume each
update (``core.fusion.meshing.extract_mesh`` crops to the observed surface); it is not incremental.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from ..depth import MAX_DEPTH_M
from ..embeddings.airplanes import compute_cues, training_samples
from ..embeddings.mlp import EmbeddingTrainer, MLPParams
from ..errors import EmptyResultError
from ..fusion.meshing import Mesh, extract_mesh
from ..fusion.tsdf import TSDFParams, TSDFVolume, estimate_bounds, grow_volume
from ..planes.planarize import PlanarResult, planarize
from .planes import OnlinePlaneParams, online_planes
from .tracking import correspondence, match_tracks

TIMED = ("read", "fusion", "cues", "mlp", "wait", "mesh", "embed", "clustering", "latency")


def _copy(volume: TSDFVolume | None) -> TSDFVolume | None:
    """A copy of ``volume`` that later fusion into it leaves alone (its block storage cloned)."""
    if volume is None:
        return None
    return replace(volume, origin=volume.origin.copy(), store=volume.store.clone())


def _lower_priority(increment: int) -> None:
    """Raise the calling thread's niceness by ``increment`` (Linux: per thread); elsewhere, or
    when not allowed, nothing."""
    if increment > 0 and hasattr(os, "setpriority") and hasattr(os, "getpriority"):
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + increment)
        except OSError:
            pass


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
    max_depth: float = MAX_DEPTH_M
    grow_margin: float = 1.0  # metres added around a frame that reaches beyond the volume
    overlap_mlp: bool = True  # a keyframe's MLP update runs while the next one is fused and cued
    background_planes: bool = True  # planes updates in a worker thread, off the keyframe path
    max_queued_updates: int = 2  # a keyframe waits only while this many updates are unfinished
    planes_nice: int = 5  # niceness added to the planes thread (Linux): keyframes come first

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
        self._planes_pool = ThreadPoolExecutor(1, initializer=_lower_priority,
                                               initargs=(self.planes_nice,)
                                               ) if self.background_planes else None
        self._updates: list[Future] = []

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
        """Finish the MLP update and the planes updates in flight and stop the worker threads
        (re-raising the first error)."""
        try:
            self.wait_mlp()
            self.wait_updates()
        finally:
            for pool in (self._pool, self._planes_pool):
                if pool is not None:
                    pool.shutdown(wait=True)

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

    def request_update(self, then: Callable[[Update | None], object] | None = None) -> Future:
        """Start a planes update of everything fused so far; a Future of the Update (None while
        there is no surface yet), or of ``then(update)`` when given (it runs in the same thread).

        With ``background_planes`` the keyframe path only copies the TSDF and queues the work
        (waiting only while ``max_queued_updates`` are unfinished); the update runs in the planes
        thread on that copy with the MLP as trained up to this keyframe, updates in order, so
        each equals the in-line one. Its seconds go into the last keyframe's timings."""
        t = self.timings[-1] if self.timings else {}
        t0 = time.perf_counter()
        model = self._model_after_mlp()
        if self._planes_pool is None:
            done: Future = Future()
            done.set_result(self._planes(self.volume, model, t, t0, then, inline=True))
            return done
        # Finished updates leave the queue; a failed one stays, to raise here or in close().
        self._updates = [f for f in self._updates if not f.done() or f.exception() is not None]
        while len(self._updates) >= max(1, self.max_queued_updates):
            self._updates.pop(0).result()
        t1 = time.perf_counter()
        future = self._planes_pool.submit(self._planes, _copy(self.volume), model, t, t0, then,
                                          False)
        self._updates.append(future)
        t["wait"] = t.get("wait", 0.0) + t1 - t0  # only while too many updates are unfinished
        t["wall"] = t.get("wall", 0.0) + time.perf_counter() - t0
        return future

    def update(self) -> Update | None:
        """Planes of everything fused so far, or None while there is no surface yet; waits for
        them (:meth:`request_update`)."""
        return self.request_update().result()

    def wait_updates(self) -> None:
        """Wait for every planes update in flight (re-raising the first error)."""
        pending, self._updates = self._updates, []
        for future in pending:
            future.result()

    def _model_after_mlp(self) -> Future:
        """A Future of a copy of the MLP as trained up to the last keyframe: queued behind its
        MLP update in the MLP thread, so training on later keyframes does not change it."""
        if self._pool is not None:
            return self._pool.submit(self.trainer.snapshot)
        done: Future = Future()
        done.set_result(self.trainer.snapshot())
        return done

    def _planes(self, volume: TSDFVolume | None, model: Future, t: dict, t0: float, then,
                inline: bool):
        update = self._planes_of(volume, model, t, inline)
        t["latency"] = time.perf_counter() - t0
        return update if then is None else then(update)

    def _planes_of(self, volume: TSDFVolume | None, model: Future, t: dict,
                   inline: bool) -> Update | None:
        t0 = time.perf_counter()
        try:
            if volume is None:
                raise EmptyResultError("no surface yet")
            mesh = extract_mesh(volume)  # beside the last keyframe's MLP update
        except EmptyResultError:
            model.result()
            return None
        tw = time.perf_counter()
        mlp = model.result()
        t1 = time.perf_counter()
        emb = self.trainer.embed(mesh.vertices, mlp)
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
        if inline:  # on the keyframe path: its wait for the MLP and its whole time count there
            t["wait"] = t.get("wait", 0.0) + t1 - tw
            t["wall"] = t.get("wall", 0.0) + t3 - t0
        return Update(mesh, emb, labels, track_ids, planar,
                      tracked.changed_fraction if had_planes else None)
