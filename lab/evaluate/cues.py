"""How well a cue provider's 2-D plane segments match a synthetic scene's GT instance masks.

Per frame, over the pixels that have both a segment and a GT plane:

- **purity** of a GT plane: the share of its pixels in its largest segment (1 = never split);
- **cut apart**: whether the plane shows as two or more pieces of at least ``piece_fraction`` of
  the image (an occluder in front of it), so that purity can be read separately for planes seen
  whole and planes cut apart (a segmentation that merges only across borders splits the latter);
- **precision** of a segment: the share of its pixels on its main GT label (non-planar pixels
  count as a label of their own), so that merging everything cannot score well;
- **owned**: a GT plane's pixels whose segment has that plane as its main label, summed per plane
  kind (a poster merged into its wall owns none).

Planes under ``min_plane_fraction`` of the image are left out of purity. Everything is pooled over
frames, weighted by pixels. Vectorised with ``np.unique`` over (segment, GT) pixel keys; the only
loop is over frames.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
from skimage.measure import label as connected_label


@dataclass
class CueScores:
    """Pixel sums pooled over frames; the properties give the shares."""

    plane_pixels: float = 0.0
    plane_in_largest: float = 0.0
    cut_pixels: float = 0.0
    cut_in_largest: float = 0.0
    segment_pixels: float = 0.0
    segment_on_main: float = 0.0
    kind_pixels: dict = field(default_factory=lambda: defaultdict(float))
    kind_owned: dict = field(default_factory=lambda: defaultdict(float))

    @property
    def purity(self) -> float:
        return self.plane_in_largest / max(self.plane_pixels, 1)

    @property
    def purity_whole(self) -> float:
        whole = self.plane_pixels - self.cut_pixels
        return (self.plane_in_largest - self.cut_in_largest) / max(whole, 1)

    @property
    def purity_cut(self) -> float:
        return self.cut_in_largest / self.cut_pixels if self.cut_pixels else float("nan")

    @property
    def cut_share(self) -> float:
        return self.cut_pixels / max(self.plane_pixels, 1)

    @property
    def precision(self) -> float:
        return self.segment_on_main / max(self.segment_pixels, 1)

    def add(self, other: "CueScores") -> None:
        """Pool ``other`` (another scene) into these sums."""
        for f in ("plane_pixels", "plane_in_largest", "cut_pixels", "cut_in_largest",
                  "segment_pixels", "segment_on_main"):
            setattr(self, f, getattr(self, f) + getattr(other, f))
        for k, n in other.kind_pixels.items():
            self.kind_pixels[k] += n
            self.kind_owned[k] += other.kind_owned[k]

    def owned(self) -> dict[str, tuple[float, float]]:
        """Per kind: (share of all GT plane pixels, share of its pixels owned), largest first."""
        total = sum(self.kind_pixels.values()) or 1.0
        rows = {k: (n / total, self.kind_owned[k] / n) for k, n in self.kind_pixels.items() if n}
        return dict(sorted(rows.items(), key=lambda kv: -kv[1][0]))

    def summary(self) -> dict:
        return {"purity": self.purity, "purity_whole": self.purity_whole,
                "purity_cut": self.purity_cut, "cut_share": self.cut_share,
                "precision": self.precision,
                "owned": {k: {"share": s, "owned": o} for k, (s, o) in self.owned().items()}}


def _pair_counts(a: np.ndarray, b: np.ndarray):
    """Unique (a, b) pairs of two non-negative int arrays and their counts."""
    key = a.astype(np.int64) << 32 | b.astype(np.int64)
    uk, cnt = np.unique(key, return_counts=True)
    return uk >> 32, uk & 0xFFFFFFFF, cnt.astype(np.float64)


def _max_per(ids: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size)
    np.maximum.at(out, ids, values)
    return out


def add_frame(scores: CueScores, segments: np.ndarray, gt: np.ndarray, kinds: dict[int, str],
              min_plane_fraction: float = 0.01, piece_fraction: float = 0.002) -> None:
    """Add one frame: ``segments`` (H, W) ids (-1 = none), ``gt`` (H, W) plane ids (-1 =
    non-planar) at the same size, ``kinds`` plane id -> kind name."""
    if segments.shape != gt.shape:
        raise ValueError(f"segments {segments.shape} and GT mask {gt.shape} differ in size")
    has = segments >= 0
    image = float(segments.size)
    if not has.any():  # e.g. a frame without valid depth: nothing to score
        return
    # precision: every segment pixel, non-planar GT as label 0
    s_id, g_id, cnt = _pair_counts(segments[has], gt[has] + 1)
    n_seg = int(s_id.max()) + 1
    main_count = _max_per(s_id, cnt, n_seg)
    scores.segment_pixels += cnt.sum()
    scores.segment_on_main += main_count.sum()
    # owned: pixels of GT plane g in segments whose main label is g
    main_label = np.full(n_seg, -1)
    is_main = cnt == main_count[s_id]
    main_label[s_id[is_main]] = g_id[is_main]  # ties: any of the tied labels
    planar = g_id > 0
    owned = planar & (main_label[s_id] == g_id)
    names = sorted(set(kinds.values()) | {"plane"})
    kind_of = np.full(int(g_id.max()) + 1, names.index("plane"))
    for g, kind in kinds.items():  # per GT plane of the scene, not per pixel
        if 0 <= g + 1 < len(kind_of):
            kind_of[g + 1] = names.index(kind)
    k = kind_of[g_id[planar]]
    pix = np.bincount(k, weights=cnt[planar], minlength=len(names))
    own = np.bincount(k, weights=np.where(owned[planar], cnt[planar], 0.0), minlength=len(names))
    for i in np.flatnonzero(pix):
        scores.kind_pixels[names[i]] += pix[i]
        scores.kind_owned[names[i]] += own[i]
    # purity per GT plane over pixels with a segment
    gp, cp = g_id[planar] - 1, cnt[planar]
    if len(gp) == 0:
        return
    n_gt = int(gp.max()) + 1
    plane_n = np.bincount(gp, weights=cp, minlength=n_gt)
    largest = _max_per(gp, cp, n_gt)
    big = plane_n >= min_plane_fraction * image
    # pieces: connected regions of one GT id (8-connectivity), counted if large enough
    pieces = connected_label(np.where(gt >= 0, gt + 1, 0), connectivity=2, background=0)
    if pieces.max() > 0:
        pid, psize = np.unique(pieces[pieces > 0], return_counts=True)
        owner = np.zeros(int(pid.max()) + 1, np.int64)
        owner[pieces[pieces > 0]] = gt[pieces > 0]
        large = psize >= piece_fraction * image
        n_pieces = np.bincount(owner[pid[large]], minlength=n_gt)[:n_gt]
    else:
        n_pieces = np.zeros(n_gt, np.int64)
    cut = big & (n_pieces >= 2)
    scores.plane_pixels += plane_n[big].sum()
    scores.plane_in_largest += largest[big].sum()
    scores.cut_pixels += plane_n[cut].sum()
    scores.cut_in_largest += largest[cut].sum()
