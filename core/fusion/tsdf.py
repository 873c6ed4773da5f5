"""TSDF fusion of posed depth images (and per-pixel feature channels) into a voxel volume.

Standard projective TSDF (Curless & Levoy; KinectFusion): for a voxel centre at camera-frame
depth ``z`` that projects to pixel ``(u, v)`` (nearest pixel) of depth ``D``,
``sdf = D(u, v) - z``; the observation counts when ``D > 0``, ``D <= max_depth`` and
``sdf > -trunc``, and is ``clamp(sdf / trunc, -1, 1)``. Each observation has weight 1 (or its
pixel's weight, when per-pixel weights are given) and is folded into a running average; the
weight saturates at ``weight_cap`` (the average then keeps moving with weight ``1 / (cap + 1)``
per new observation). Feature channels (planar
probability, embeddings) are averaged with the same weights. Voxels closer than ``trunc`` to
the camera plane are not updated by that frame (no sensor sees that close).

Speed: a frame costs the surface it sees, not the room's volume as a dense update of every voxel
per frame would. Each frame updates only the voxel blocks (``block_voxels``^3
voxels) that its depth's truncation band overlaps. They are found without a sort or a hash
table: for a grid of sampled pixels, the band along each pixel's ray (depth ``D -+ trunc``)
has a bounding box, widened by one voxel; the boxes are deduplicated as (low block, extent)
keys in a flag grid and the blocks they overlap are marked in a per-block flag grid. Only this
search looks at a subset of the pixels (a stride that keeps neighbouring samples at most one
voxel apart at ``max_depth``); every voxel of the marked blocks is then updated from the
full-resolution depth image (no depth downsampling). Checked against a naive dense update (all
voxels projected every frame): on 7-Scenes RedKitchen the block update makes all but 0-9 of
216k-863k truncation-band observations (thin structures between samples), none that the dense
update would not make. As in Open3D's hashed volumes, free-space observations far in front of
the surface (``sdf >= trunc``, value +1) are only made inside the marked blocks.

Implementation notes (torch on the CPU):
- storage is a dense grid of blocks, each block's voxels contiguous (``(n_blocks, 2 + C,
  bv^3)``: TSDF, weight, features), so a frame reads and writes whole blocks with one
  ``index_select`` / ``index_copy_``: much faster than the same voxels of an ``(X, Y, Z)``
  array. The ``tsdf``, ``weight`` and ``features`` properties return ``(X, Y, Z)`` copies;
- elementwise work avoids ``torch.where`` and comparisons on the per-voxel arrays (several times
  slower than arithmetic): validity is a 0/1 float weight from ``sign``; the outer sums of the
  affine voxel -> pixel map are small matrix products (faster than broadcast adds);
- fusion runs on one CPU thread by default (``TSDFParams.cpu_threads``): its ops are small
  (~10^5 elements), and two threads wait on each other when other work shares the cores
  (docs/METHOD.md, Tuning history).

Voxel ``(i, j, k)`` has its centre at ``origin + (i, j, k) * voxel_size`` (world metres).
Unobserved voxels have ``weight == 0`` and ``tsdf == 1``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ..capture import inverse_intrinsics
from ..depth import MAX_DEPTH_M
from ..errors import EmptyResultError, MemoryBudgetError
from ..runtime import GiB, default_memory_budget, torch_threads


@dataclass
class TSDFParams:
    voxel_size: float = 0.04  # metres
    trunc_voxels: float = 3.0  # truncation distance in voxels (3 x 4 cm = 12 cm)
    max_depth: float = MAX_DEPTH_M  # metres; deeper pixels are ignored
    weight_cap: float = 100.0
    memory_budget_bytes: int = field(default_factory=default_memory_budget)
    # Edge of the voxel blocks a frame updates. Changes speed, and which free-space voxels far
    # from the frame's surface get a +1 observation, not the band near the surface.
    block_voxels: int = 8
    alloc_stride: int | None = None  # pixel stride of the block search; None: 1 voxel at max depth
    cpu_threads: int | None = 1  # torch threads while fuse_tsdf runs on the CPU; None: unchanged

    @property
    def trunc(self) -> float:
        """Truncation distance in metres."""
        return self.voxel_size * self.trunc_voxels

    @property
    def block(self) -> int:
        """The block edge in voxels actually used."""
        return max(2, int(self.block_voxels))


def _resolve_device(device) -> torch.device:
    if device is None or device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def estimate_volume_bytes(dims, n_features: int = 0) -> int:
    """Peak bytes for a volume of ``dims`` (X, Y, Z) voxels with ``n_features`` channels, from
    fusion through mesh extraction.

    Per voxel: float32 TSDF, weight and features (8 + 4 C bytes) in the block storage; at mesh
    extraction the dense TSDF and weight copies (8), one dense feature channel or keep mask (4)
    and boolean masks (8); plus 64 MiB of per-frame working memory.
    """
    n = math.prod(int(d) for d in dims)  # Python ints: no int64 wrap on absurd volumes
    return n * (28 + 4 * int(n_features)) + 64 * 2**20


def estimate_bounds(depths, Ks, poses, max_depth: float, pad: float = 0.0,
                    max_pixels_per_frame: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned world bounds ``(lo, hi)`` of the back-projected valid depth, padded by ``pad``.

    Valid means ``0 < depth <= max_depth``. Computed from the cameras and the depth alone (never
    from ground truth), vectorised over frames in chunks, on a regular pixel grid of about
    ``max_pixels_per_frame`` pixels per frame that includes the last row and column: the bounds
    are within one grid step (4.6 cm at 3 m for 640x480) of those of every pixel, well inside
    the padding fuse_tsdf adds (truncation + one voxel). ``depths`` is (N, H, W): an array, a
    tensor or a sequence of (H, W) images. Raises EmptyResultError when no pixel is valid.
    """
    n = len(depths)
    if n == 0:
        raise EmptyResultError("no depth frames to fuse")
    Ks = np.asarray(Ks, dtype=np.float64).reshape(n, 3, 3)
    poses = np.asarray(poses, dtype=np.float64).reshape(n, 4, 4)
    h, w = np.shape(depths[0])
    st = max(1, math.ceil(math.sqrt(h * w / max_pixels_per_frame)))
    rows, cols = torch.arange(0, h, st), torch.arange(0, w, st)
    # Pixel grid: every st-th row and column, plus the last row and the last column.
    vv, uu = torch.meshgrid(rows, cols, indexing="ij")
    u = torch.cat([uu.reshape(-1), cols, torch.full_like(rows, w - 1)]).float()
    v = torch.cat([vv.reshape(-1), torch.full_like(cols, h - 1), rows]).float()
    homog = torch.stack([u, v, torch.ones_like(u)], 0)  # (3, P)

    def sample(x: torch.Tensor) -> torch.Tensor:  # (c, H, W) -> (c, P)
        return torch.cat([x[:, ::st, ::st].reshape(len(x), -1), x[:, h - 1, ::st],
                          x[:, ::st, w - 1]], 1)

    # World ray per unit camera depth of each grid pixel: R K^-1 [u, v, 1].
    G = torch.from_numpy(poses[:, :3, :3] @ inverse_intrinsics(Ks)).float()  # (N, 3, 3)
    t = torch.from_numpy(poses[:, :3, 3]).float().unsqueeze(2)  # (N, 3, 1)
    lo = torch.full((3,), math.inf)
    hi = torch.full((3,), -math.inf)
    chunk = max(1, 1_000_000 // homog.shape[1])
    with torch.inference_mode():
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            if isinstance(depths, (np.ndarray, torch.Tensor)):
                d = sample(torch.as_tensor(depths[s:e]))
            else:
                d = torch.cat([sample(torch.as_tensor(depths[i])[None]) for i in range(s, e)])
            d = d.float().cpu().unsqueeze(1)  # (c, 1, P)
            d = d.nan_to_num_(0.0, 0.0, 0.0)
            # Invalid pixels are pushed far out of the min (and the max) by a penalty.
            pen = ((d <= 0) | (d > max_depth)).float().mul_(1e30)
            pts = torch.baddbmm(t[s:e], G[s:e], homog * d)  # (c, 3, P)
            lo = torch.minimum(lo, (pts + pen).amin(2).amin(0))
            hi = torch.maximum(hi, (pts - pen).amax(2).amax(0))
    lo, hi = lo.double().numpy(), hi.double().numpy()
    lo[lo > 1e29] = np.inf
    if not np.all(np.isfinite(lo)):
        raise EmptyResultError(
            f"no valid depth within {max_depth} m in any of the {n} frames: check the depth scale "
            "and the maximum depth")
    return lo - pad, hi + pad


@dataclass
class TSDFVolume:
    """A TSDF volume over a box of ``dims`` voxels; ``integrate`` fuses one frame (online use).

    ``tsdf`` (X, Y, Z) float32 in [-1, 1] (1 where unobserved), ``weight`` (X, Y, Z) float32
    (0 where unobserved) and ``features`` (C, X, Y, Z) float32 weighted averages (or None) are
    read-only dense copies of the block storage.
    """

    origin: np.ndarray  # (3,) float64, world position of voxel (0, 0, 0)
    voxel_size: float
    dims: tuple[int, int, int]  # whole blocks
    trunc: float
    max_depth: float
    weight_cap: float = 100.0
    block_voxels: int = 8
    alloc_stride: int | None = None
    frames_integrated: int = 0
    # Block storage (n_blocks, 2 + C, bv^3): channel 0 TSDF, 1 weight, 2.. features; block
    # (bi, bj, bk) at bi * nby * nbz + bj * nbz + bk, voxel (oi, oj, ok) of a block at
    # oi * bv^2 + oj * bv + ok. One gather and one write-back per frame move all channels.
    store: torch.Tensor = field(default=None, repr=False)

    @classmethod
    def allocate(cls, origin, dims, params: TSDFParams, n_features: int = 0,
                 device=None) -> TSDFVolume:
        """An empty volume of ``dims`` voxels (rounded up to whole blocks) at ``origin``.

        Raises MemoryBudgetError, before allocating anything, when it would exceed
        ``params.memory_budget_bytes``.
        """
        bv = params.block
        dims = tuple(int(math.ceil(max(1, int(d)) / bv) * bv) for d in dims)
        _check_budget(dims, n_features, params)
        dev = _resolve_device(device)
        nblocks = (dims[0] // bv) * (dims[1] // bv) * (dims[2] // bv)
        return cls(
            origin=np.asarray(origin, dtype=np.float64).reshape(3),
            voxel_size=float(params.voxel_size), dims=dims, trunc=float(params.trunc),
            max_depth=float(params.max_depth), weight_cap=float(params.weight_cap),
            block_voxels=bv, alloc_stride=params.alloc_stride,
            store=_new_store(nblocks, n_features, bv, dev))

    @classmethod
    def from_dense(cls, origin, voxel_size: float, tsdf, weight, features=None, trunc=None,
                   max_depth: float = MAX_DEPTH_M, weight_cap: float = 100.0, block_voxels: int = 8,
                   device=None) -> TSDFVolume:
        """A volume holding the given dense (X, Y, Z) arrays (padded with unobserved voxels to
        whole blocks); for tests and for volumes made elsewhere."""
        dev = _resolve_device(device)
        t = torch.as_tensor(tsdf, dtype=torch.float32, device=dev)
        bv = int(block_voxels)
        dims = tuple(int(math.ceil(s / bv) * bv) for s in t.shape)
        vol = cls(origin=np.asarray(origin, dtype=np.float64).reshape(3),
                  voxel_size=float(voxel_size), dims=dims,
                  trunc=float(trunc if trunc is not None else 3 * voxel_size),
                  max_depth=float(max_depth), weight_cap=float(weight_cap), block_voxels=bv)

        def blocked(a, fill):
            a = torch.as_tensor(a, dtype=torch.float32, device=dev)
            full = torch.full(a.shape[:-3] + dims, fill, dtype=torch.float32, device=dev)
            full[..., : a.shape[-3], : a.shape[-2], : a.shape[-1]] = a
            return vol._to_blocks(full)

        channels = [blocked(t, 1.0).unsqueeze(0), blocked(weight, 0.0).unsqueeze(0)]
        if features is not None:
            channels.append(blocked(features, 0.0))
        vol.store = torch.cat(channels, 0).permute(1, 0, 2).contiguous()
        return vol

    # -- dense views ------------------------------------------------------------------------

    def _to_blocks(self, dense: torch.Tensor) -> torch.Tensor:
        bv = self.block_voxels
        nbx, nby, nbz = (d // bv for d in self.dims)
        lead = dense.shape[:-3]
        x = dense.reshape(*lead, nbx, bv, nby, bv, nbz, bv)
        k = len(lead)
        x = x.permute(*range(k), k, k + 2, k + 4, k + 1, k + 3, k + 5)
        return x.reshape(*lead, nbx * nby * nbz, bv**3).contiguous()

    def _to_dense(self, blocks: torch.Tensor) -> torch.Tensor:
        bv = self.block_voxels
        nbx, nby, nbz = (d // bv for d in self.dims)
        lead = blocks.shape[:-2]
        x = blocks.reshape(*lead, nbx, nby, nbz, bv, bv, bv)
        k = len(lead)
        x = x.permute(*range(k), k, k + 3, k + 1, k + 4, k + 2, k + 5)
        return x.reshape(*lead, *self.dims)

    @property
    def tsdf(self) -> torch.Tensor:
        """(X, Y, Z) float32 copy, in [-1, 1], 1 where unobserved."""
        return self._to_dense(self.store[:, 0])

    @property
    def weight(self) -> torch.Tensor:
        """(X, Y, Z) float32 copy, 0 where unobserved, at most ``weight_cap``."""
        return self._to_dense(self.store[:, 1])

    @property
    def features(self) -> torch.Tensor | None:
        """(C, X, Y, Z) float32 copy of the fused feature channels, or None."""
        if self.n_features == 0:
            return None
        return self._to_dense(self.store[:, 2:].permute(1, 0, 2))

    def feature_channel(self, c: int) -> torch.Tensor:
        """(X, Y, Z) float32 copy of feature channel ``c`` alone (cheaper than ``features``)."""
        if not 0 <= c < self.n_features:
            raise IndexError(f"feature channel {c} of {self.n_features}")
        return self._to_dense(self.store[:, 2 + c])

    @property
    def device(self) -> torch.device:
        return self.store.device

    @property
    def n_features(self) -> int:
        return int(self.store.shape[1]) - 2

    def sample_features(self, index) -> np.ndarray:
        """Feature channels trilinearly interpolated at fractional voxel indices ``index``
        (V, 3), read from the block storage (no dense copy): (V, C) float32."""
        C = self.n_features
        dev = self.device
        p = torch.as_tensor(np.asarray(index, dtype=np.float64).reshape(-1, 3), device=dev)
        dims = torch.tensor(self.dims, dtype=torch.float64, device=dev)
        p = torch.minimum(p.clamp(min=0), dims - 1)
        i0 = torch.minimum(p.floor(), (dims - 2).clamp(min=0)).to(torch.int64)
        frac = (p - i0).to(torch.float32)
        bv = self.block_voxels
        _, nby, nbz = (d // bv for d in self.dims)
        top = torch.tensor(self.dims, device=dev) - 1
        out = torch.zeros((len(p), C), dtype=torch.float32, device=dev)
        with torch.inference_mode():
            for corner in itertools.product((0, 1), repeat=3):
                c = torch.tensor(corner, device=dev)
                i = torch.minimum(i0 + c, top)
                b = (i[:, 0] // bv) * (nby * nbz) + (i[:, 1] // bv) * nbz + i[:, 2] // bv
                o = (i[:, 0] % bv) * (bv * bv) + (i[:, 1] % bv) * bv + i[:, 2] % bv
                wgt = torch.where(c.bool(), frac, 1 - frac).prod(1)
                out += self.store[b, 2:, o] * wgt.unsqueeze(1)  # (V, C)
        return out.cpu().numpy()

    def voxel_centers(self, index) -> np.ndarray:
        """World coordinates of (fractional) voxel indices (..., 3)."""
        return self.origin + np.asarray(index, dtype=np.float64) * self.voxel_size

    # -- per-frame fusion -------------------------------------------------------------------

    def _setup(self) -> None:
        dev = self.device
        bv = self.block_voxels
        nbx, nby, nbz = self._nb = tuple(d // bv for d in self.dims)
        nblocks = nbx * nby * nbz
        self._flag_words = _flags(nblocks, dev)  # cleared after use
        self._flag = self._flag_words[:nblocks]
        o = torch.arange(bv, device=dev)
        oi, oj, ok = torch.meshgrid(o, o, o, indexing="ij")
        off = torch.stack([oi.reshape(-1), oj.reshape(-1), ok.reshape(-1)], 1).to(torch.float32)
        self._off_t = off.T.contiguous()  # (3, bv^3)
        self._rhs = torch.zeros((3, 4, bv**3), dtype=torch.float32, device=dev)
        for a in range(3):
            self._rhs[a, a] = 1.0
        self._pix_cache = {}
        self._scalars = {}
        # Block indices up to 2^24 are exact in float32; larger grids use float64.
        self._ftype = torch.float32 if nblocks < 2**24 else torch.float64
        self._combine = {}
        self._combiner(2)
        self._bmax = torch.tensor([[nbx - 1], [nby - 1], [nbz - 1]], dtype=torch.float32,
                                  device=dev)

    def _scalar(self, x: float) -> torch.Tensor:
        if x not in self._scalars:
            self._scalars[x] = torch.tensor(float(x), dtype=torch.float32, device=self.device)
        return self._scalars[x]

    def _pixels(self, h: int, w: int, stride: int):
        key = (h, w, stride)
        if key not in self._pix_cache:
            dev = self.device
            vv, uu = torch.meshgrid(torch.arange(0, h, stride, device=dev),
                                    torch.arange(0, w, stride, device=dev), indexing="ij")
            lin = (vv * w + uu).reshape(-1)
            homog = torch.stack([uu.reshape(-1).float(), vv.reshape(-1).float(),
                                 torch.ones(lin.numel(), device=dev)], 0)  # (3, P)
            self._pix_cache = {key: (lin, homog)}
        return self._pix_cache[key]

    def _stride(self, K: np.ndarray) -> int:
        if self.alloc_stride is not None:
            return max(1, int(self.alloc_stride))
        f = max(K[0, 0], K[1, 1])
        # Neighbouring samples at most one voxel apart at max depth.
        return max(1, math.floor(self.voxel_size * f / self.max_depth))

    def _padded(self, d: torch.Tensor) -> torch.Tensor:
        """``d`` with a one-pixel border of zeros, in a buffer reused across frames (a fresh 1 MB
        allocation per frame costs more than the copy)."""
        h, w = d.shape
        buf = getattr(self, "_pad_buf", None)
        if buf is None or buf.shape != (h + 2, w + 2):
            buf = self._pad_buf = torch.zeros((h + 2, w + 2), dtype=torch.float32,
                                              device=self.device)
        buf[1:-1, 1:-1] = d
        return buf.view(-1)

    def integrate(self, depth, K, pose, features=None, weights=None) -> None:
        """Fuse one depth image (H, W) metres (0 invalid; NaN and inf count as invalid) with
        intrinsics ``K`` (3x3, for this image) and camera-to-world ``pose`` (4x4); ``features``
        (C, H, W) are averaged into the volume's feature channels (required when the volume has
        them). ``weights`` (H, W), optional: each pixel's observation weight (default 1; 0 makes
        no observation), e.g. by depth source (docs/METHOD.md, Fusion). Points outside the
        volume's box are ignored. On the CPU this is fastest with ``torch.set_num_threads(1)``
        (fuse_tsdf does that for its loop; see the module notes)."""
        if not hasattr(self, "_flag"):
            self._setup()
        K = np.asarray(K, dtype=np.float64)
        pose = np.asarray(pose, dtype=np.float64)
        if self.n_features and features is None:
            raise ValueError("this volume has feature channels: pass features for every frame")
        with torch.inference_mode():
            self._integrate(depth, K, pose, features, weights)
        self.frames_integrated += 1

    def _blocks(self, dflat, h, w, K, R, t) -> torch.Tensor:
        """Linear indices of the blocks that the truncation band of the frame's depth overlaps.

        For each sampled pixel, the band is the segment of its ray between depths
        ``D - trunc`` and ``D + trunc``; its bounding box, widened by one voxel for the rays
        between samples (at most ~0.7 voxel away at max depth) and nearest-pixel rounding,
        marks the blocks it overlaps. Neighbouring samples mostly give the same block box, so
        the boxes are deduplicated first (a flag per (low block, extent) pair), then expanded.
        """
        dev = self.device
        v = self.voxel_size
        bv = self.block_voxels
        lin, homog = self._pixels(h, w, self._stride(K))
        ds = dflat.index_select(0, lin).nan_to_num_(0.0, 0.0, 0.0)
        valid = ((ds > 0) & (ds <= self.max_depth)).to(torch.float32)
        ft = self._ftype
        # Axis-major (3, P) layout throughout: per-axis rows are contiguous and the per-axis
        # constants broadcast along them (much faster in torch than (P, 3) rows of three).
        G = torch.as_tensor((R @ inverse_intrinsics(K)) / v, dtype=torch.float32, device=dev)
        c = torch.as_tensor((t - self.origin) / v, dtype=torch.float32, device=dev).unsqueeze(1)
        ray = G @ homog  # (3, P) world ray per metre of camera z, in voxels
        center = torch.addcmul(c, ray, ds)
        half = ray.abs_().mul_(self.trunc).add_(1.0)  # the segment's half extent + 1 voxel
        inv_bv = 1.0 / bv
        lo = (center - half).mul_(inv_bv).floor_().clamp_(min=0)
        hi = center.add_(half).mul_(inv_bv).floor_().clamp_(min=0)
        lo = torch.minimum(lo, self._bmax).to(ft)
        hi = torch.minimum(hi, self._bmax).to(ft)
        ext = hi.sub_(lo).mul_(valid)  # invalid samples: extent 0 (and no key, below)
        S = int(ext.max()) + 1  # the most blocks a box spans on one axis
        nblocks = self._flag.numel()
        if nblocks * S**3 <= min(2**24, 2**26 // max(1, S)):
            # Unique (low block, extent) pairs through a flag grid, then expand only those.
            # Invalid samples write a dump slot past the keys.
            kflag = self._key_flags(S)
            dump = float(nblocks * S**3)
            kw = self._key_weights(S)  # (1, 6): block strides * S^3, then S^2, S, 1
            keys = (kw @ torch.cat([lo, ext], 0)).view(-1)
            keys = keys.sub_(dump).mul_(valid.to(ft)).add_(dump).to(torch.int64)
            kflag.index_fill_(0, keys, 1)
            kflag[int(dump)] = 0
            keys = _nonzero_u8(kflag)
            kflag.index_fill_(0, keys, 0)
            S3 = S**3
            lo_lin, code = keys // S3, keys % S3
            _, nby, nbz = self._nb
            lo = torch.stack([lo_lin // (nby * nbz), (lo_lin // nbz) % nby, lo_lin % nbz], 0)
            ext = torch.stack([code // (S * S), (code // S) % S, code % S], 0)
            lo, ext = lo.to(ft), ext.to(ft)
        else:
            ok = valid.nonzero().squeeze(1)
            lo, ext = lo.index_select(1, ok), ext.index_select(1, ok)
        # Candidates lo + min(ext, k), k < S, per axis: (3 S, Q) rows k * 3 + a.
        cand = torch.cat([lo] + [lo + torch.clamp(ext, max=k) for k in range(1, S)], 0)
        flag = self._flag
        flag.index_fill_(0, (self._combiner(S) @ cand).reshape(-1).to(torch.int64), 1)
        blocks = _nonzero_u8(self._flag_words)
        flag.index_fill_(0, blocks, 0)
        return blocks

    def _key_flags(self, S: int) -> torch.Tensor:
        cache = self.__dict__.setdefault("_kflags", {})
        if S not in cache:
            cache[S] = _flags(self._flag.numel() * S**3 + 1, self.device)
        return cache[S]

    def _key_weights(self, S: int) -> torch.Tensor:
        cache = self.__dict__.setdefault("_kweights", {})
        if S not in cache:
            _, nby, nbz = self._nb
            S3 = S**3
            cache[S] = torch.tensor([[nby * nbz * S3, nbz * S3, S3, S * S, S, 1]],
                                    dtype=self._ftype, device=self.device)
        return cache[S]

    def _combiner(self, span: int) -> torch.Tensor:
        """(span^3, 3 span): candidate k of axis a (column k * 3 + a) times that axis' stride."""
        if span not in self._combine:
            _, nby, nbz = self._nb
            strides = (nby * nbz, nbz, 1)
            m = torch.zeros(span**3, 3 * span, dtype=self._ftype)
            for n, (i, j, k) in enumerate(itertools.product(range(span), repeat=3)):
                for a, sel in enumerate((i, j, k)):
                    m[n, sel * 3 + a] = strides[a]
            self._combine[span] = m.to(self.device)
        return self._combine[span]

    def _integrate(self, depth, K, pose, features, weights=None) -> None:
        dev = self.device
        d = torch.as_tensor(depth, dtype=torch.float32, device=dev)
        if d.ndim != 2:
            raise ValueError(f"depth must be (H, W), got {tuple(d.shape)}")
        h, w = d.shape
        f = None
        C = self.n_features
        if C:
            f = torch.as_tensor(features, dtype=torch.float32, device=dev)
            if f.shape != (C, h, w):
                raise ValueError(f"features must be ({C}, {h}, {w}), got {tuple(f.shape)}")
        v = self.voxel_size
        bv = self.block_voxels
        _, nby, nbz = self._nb
        R, t = pose[:3, :3], pose[:3, 3]

        blocks = self._blocks(d.reshape(-1), h, w, K, R, t)
        if blocks.numel() == 0:
            return

        # Depth with a one-pixel border of zeros: voxels projecting outside the image read an
        # invalid pixel. An invalid pixel (0) fails the sdf > -trunc test for every voxel deeper
        # than trunc; voxels closer than trunc to the camera plane are never updated.
        dpad = self._padded(d)

        # Project every voxel of those blocks. The voxel -> (u z, v z, z) map is affine, so each
        # coordinate is (block part) + (offset-in-block part): an outer sum, done as a small
        # matrix product (B, 4) @ (4, bv^3), several times faster than a broadcast add.
        bi = blocks // (nby * nbz)
        bj = (blocks // nbz) % nby
        bk = blocks % nbz
        ones = torch.ones_like(blocks)
        bijk = torch.stack([bi * bv, bj * bv, bk * bv, ones], 1).to(torch.float32)  # (B, 4)
        A = R.T * v
        b = R.T @ (self.origin - t)
        M = K @ np.concatenate([A, b[:, None]], 1)  # voxel index -> (u z, v z, z)
        M[:2] += 1.5 * M[2]  # padded image, and +0.5 so that floor rounds to nearest
        M4 = np.concatenate([M, [[0.0, 0.0, 0.0, 1.0]]], 0)
        Mt = torch.as_tensor(M4.T, dtype=torch.float32, device=dev)  # (4, 4)
        # Left factor (B, 4): [qb_x, qb_y, qb_z, 1], the block parts (with the translation);
        # right factor per axis a (4, bv^3): row a ones, row 3 the offset parts qo_a.
        lhs = bijk @ Mt
        rhs = self._rhs
        rhs[:, 3] = Mt[:3, :3].T @ self._off_t  # (3, bv^3)

        def outer(a: int) -> torch.Tensor:  # (B, bv^3): qb_a + qo_a
            return lhs @ rhs[a]

        z = outer(2)
        # Blocks reaching within trunc of the camera plane (rare: a surface closer than about a
        # block to the camera) need an explicit z test, since z <= 0 can project into the image.
        near = bool((lhs[:, 2] + rhs[2, 3].min() <= self.trunc).any())
        if near:  # 1/z where z > trunc, else 0, which reads the (invalid) border pixel
            inv_z = z.clamp(min=0.5 * self.trunc).reciprocal_()
            inv_z.mul_(torch.sign(z - self.trunc).clamp_(min=0))
        else:
            inv_z = z.reciprocal()
        up = outer(0).mul_(inv_z).clamp_(0, w + 1)
        vp = outer(1).mul_(inv_z).clamp_(0, h + 1).floor_()
        # Row floor(vp), column floor(up): truncating up + row * (w + 2) (non-negative) floors
        # up. (float32 holds the sum to ~0.02 px: a tie at a pixel border may go either way.)
        pix = torch.addcmul(up, vp, self._scalar(w + 2)).to(torch.int32)
        # Non-finite depth counts as invalid (cheaper here than over the whole image).
        dd = dpad.index_select(0, pix.view(-1)).view_as(z).nan_to_num_(0.0, 0.0, 0.0)
        sdf = dd - z
        # Observation weight 1 where sdf > -trunc and dd <= max_depth, else 0, by arithmetic.
        m = torch.minimum(sdf + self.trunc, (self.max_depth * (1 + 1e-7)) - dd)
        if near:
            m = torch.minimum(m, z - self.trunc)
        wgt = torch.sign(m).clamp_(min=0)
        if weights is not None:
            pw = torch.as_tensor(weights, dtype=torch.float32, device=dev)
            if pw.shape != (h, w):
                raise ValueError(f"weights must be ({h}, {w}), got {tuple(pw.shape)}")
            # Border pixels (outside the image) read 0, as the depth's border does.
            wpad = torch.zeros((h + 2, w + 2), dtype=torch.float32, device=dev)
            wpad[1:-1, 1:-1] = pw.clamp(min=0).nan_to_num(0.0, 0.0, 0.0)
            wgt.mul_(wpad.view(-1).index_select(0, pix.view(-1)).view_as(z))
        obs = sdf.mul_(1.0 / self.trunc).clamp_(-1.0, 1.0)

        # Running weighted average over whole blocks (unobserved voxels get weight 0 and keep
        # their values): cheaper than compacting the observed voxels. In place on the gathered
        # copy of the blocks, then one write-back.
        old = self.store.index_select(0, blocks)  # (B, 2 + C, bv^3)
        t_old, w_old = old[:, 0], old[:, 1]
        w_old.add_(wgt)
        # (with weight-1 observations, w_old is 0 or >= 1 here; fractional weights need the
        # smaller floor so that a first observation replaces the unobserved value)
        inv = wgt.div_(w_old.clamp(min=1e-6))
        t_old.addcmul_(obs.sub_(t_old), inv)
        w_old.clamp_(max=self.weight_cap)
        if f is not None:
            # Feature pixel of each voxel (clamped; only observed voxels use it).
            fpix = (vp - 1).clamp_(0, h - 1).mul_(w).add_((up - 1).floor_().clamp_(0, w - 1))
            fpix = fpix.to(torch.int64)
            fobs = f.reshape(C, -1).index_select(1, fpix.view(-1)).view(C, *z.shape)
            f_old = old[:, 2:]
            f_old.addcmul_(fobs.permute(1, 0, 2) - f_old, inv.unsqueeze(1))
        self.store.index_copy_(0, blocks, old)


def _flags(n: int, device) -> torch.Tensor:
    """n zero uint8 flags, padded to whole 8-byte words for :func:`_nonzero_u8`."""
    return torch.zeros((n + 7) // 8 * 8, dtype=torch.uint8, device=device)


def _nonzero_u8(flags: torch.Tensor) -> torch.Tensor:
    """Indices of the non-zero entries of a sparse uint8 flag array (length a multiple of 8).

    Scans it as int64 words first: much faster than ``nonzero`` on the bytes when few are set.
    """
    words = flags.view(torch.int64).nonzero().squeeze(1)
    if words.numel() == 0:
        return words
    sub = flags.view(-1, 8).index_select(0, words).view(-1).nonzero().squeeze(1)
    return words.index_select(0, sub >> 3) * 8 + (sub & 7)


def _new_store(nblocks: int, n_features: int, bv: int, device) -> torch.Tensor:
    store = torch.zeros((nblocks, 2 + n_features, bv**3), dtype=torch.float32, device=device)
    store[:, 0] = 1.0
    return store


def _check_budget(dims, n_features: int, params: TSDFParams) -> None:
    need = estimate_volume_bytes(dims, n_features)
    budget = int(params.memory_budget_bytes)
    if need <= budget:
        return
    n = math.prod(int(d) for d in dims)
    extent = np.asarray(dims, dtype=np.float64) * params.voxel_size
    bv = params.block
    # The smallest voxel size, in whole cm, at which the same box fits the budget.
    fit = None
    if estimate_volume_bytes((1, 1, 1), n_features) < budget:
        cm = max(1, math.floor(params.voxel_size * 100 * (need / budget) ** (1 / 3)))
        while fit is None:
            vs = cm / 100
            d = [int(math.ceil((e / vs) / bv) * bv) for e in extent]
            if estimate_volume_bytes(d, n_features) <= budget:
                fit = vs
            cm += 1
    advice = (f"use a voxel size of {fit:g} m or larger (--voxel-size; --stereo-voxel-size on "
              f"stereo depth), or a smaller --max-depth (now "
              f"{params.max_depth:g} m) to shrink the volume" if fit is not None else
              "raise the memory budget")
    raise MemoryBudgetError(
        f"the TSDF volume needs {dims[0]}x{dims[1]}x{dims[2]} = {n:,} voxels at "
        f"{params.voxel_size * 100:g} cm, {need / GiB:.2f} GiB with {n_features} feature "
        f"channel(s), but the memory budget is {budget / GiB:.2f} GiB: {advice}")


def fuse_tsdf(depths, Ks, poses, params: TSDFParams | None = None, features=None, device=None,
              progress: Callable[[float, str], None] | None = None,
              weights=None) -> TSDFVolume:
    """Fuse ``depths`` (N, H, W) float32 metres (0 invalid) seen with intrinsics ``Ks`` (N, 3, 3)
    from camera-to-world ``poses`` (N, 4, 4) into a new volume bounding the observed depth.

    ``depths`` and ``features`` may be arrays, tensors or sequences of per-frame images.
    ``features`` (N, C, H, W) float32 are averaged per voxel with the TSDF weights. ``weights``
    (N, H, W), optional: per-pixel observation weights (:meth:`TSDFVolume.integrate`). ``device``:
    None or "auto" picks CUDA when available, else CPU. The bounds come from
    :func:`estimate_bounds` (padded by the truncation and one voxel); the memory is checked
    against ``params.memory_budget_bytes`` before anything is allocated (MemoryBudgetError, with
    the voxel size that would fit).

    A frame costs the truncation band of the surface it sees (~100k voxels at 4 cm, ~340k at
    2 cm, about a third of them observed), not the volume of the room (speed against Open3D:
    docs/METHOD.md, Tuning history).
    """
    params = params or TSDFParams()
    n = len(depths)
    if n == 0:
        raise EmptyResultError("no depth frames to fuse")
    if len(Ks) != n or len(poses) != n:
        raise ValueError(f"{n} depth images but {len(Ks)} intrinsics and {len(poses)} poses")
    if weights is not None and len(weights) != n:
        raise ValueError(f"{n} depth images but {len(weights)} weight images")
    n_features = 0
    if features is not None:
        if len(features) != n or len(np.shape(features[0])) != 3:
            raise ValueError("features must be (N, C, H, W) for the N depth images")
        n_features = int(np.shape(features[0])[0])
    lo, hi = estimate_bounds(depths, Ks, poses, params.max_depth,
                             pad=params.trunc + params.voxel_size)
    dims = tuple(int(x) for x in np.floor((hi - lo) / params.voxel_size).astype(np.int64) + 2)
    volume = TSDFVolume.allocate(lo, dims, params, n_features=n_features, device=device)
    with torch_threads(params.cpu_threads, volume.device):
        every = max(1, n // 50)
        for i in range(n):
            volume.integrate(depths[i], Ks[i], poses[i], None if features is None else features[i],
                             None if weights is None else weights[i])
            if progress is not None and ((i + 1) % every == 0 or i + 1 == n):
                progress((i + 1) / n, f"fused {i + 1}/{n} frames")
    return volume


def grow_volume(volume: TSDFVolume, lo, hi, params: TSDFParams) -> TSDFVolume:
    """A volume covering ``volume``'s box and the world box ``lo``..``hi``, holding its voxels.

    For online fusion, where the bounds are not known in advance. The origin moves by whole
    blocks, so every old block is copied unchanged into its place in the new block storage (one
    ``index_copy_``); the memory budget is checked first (MemoryBudgetError). Returns ``volume``
    itself when it already covers the box.
    """
    bv, v = volume.block_voxels, volume.voxel_size
    old_nb = np.asarray(volume.dims) // bv
    # Whole blocks to add below the old origin, and the new extent in blocks.
    below = np.maximum(0, np.ceil((volume.origin - np.asarray(lo, np.float64))
                                  / (v * bv))).astype(np.int64)
    top = np.ceil((np.asarray(hi, np.float64) - volume.origin) / (v * bv) + 1e-9).astype(np.int64)
    new_nb = below + np.maximum(old_nb, top)
    if not below.any() and (new_nb == old_nb).all():
        return volume
    grown = TSDFVolume.allocate(volume.origin - below * v * bv, tuple(int(n) * bv for n in new_nb),
                                params, n_features=volume.n_features, device=volume.device)
    b = torch.arange(int(np.prod(old_nb)), device=volume.device)
    nby, nbz = int(old_nb[1]), int(old_nb[2])
    ijk = torch.stack([b // (nby * nbz), (b // nbz) % nby, b % nbz], 1) + torch.as_tensor(
        below, device=volume.device)
    dest = (ijk[:, 0] * int(new_nb[1]) + ijk[:, 1]) * int(new_nb[2]) + ijk[:, 2]
    grown.store.index_copy_(0, dest, volume.store)
    grown.frames_integrated = volume.frames_integrated
    return grown
