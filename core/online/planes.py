"""Planes from mean-shift on the embeddings together with geometry (the online grouping).

Mean-shift (``core.online.meanshift``) replaces sequential RANSAC, as in the paper; the rest is
core/planes/grouping.py's post-processing, in the paper's order (docs/METHOD.md, Online):

1. mean-shift clusters of the per-vertex embeddings (bandwidth 0.25);
2. **split by plane fit**: each cluster gets a plane (``core.planes.planarize.fit_planes``: median
   normal and offset); its vertices within ``distance_threshold`` of it whose normal agrees
   (``|n . n_v| > normal_threshold``) keep the label, the others form a new cluster that is fitted
   again, ``split_rounds`` times (all clusters at once each round); what is still left is
   unlabelled. This separates what one embedding mode holds on different planes (a wall and the
   floor it meets, or two parallel walls far apart: components below);
3. merge (embedding rule), connected components over mesh edges, label propagation, small
   planes dropped, ids compacted by size -- ``core.planes.grouping``'s functions, the offline ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..planes.grouping import (
    GroupingParams,
    drop_small_planes,
    merge_planes,
    propagate_labels,
    relabel_compact,
    split_connected_components,
)
from ..planes.planarize import fit_planes
from .meanshift import MeanShiftParams, mean_shift


@dataclass
class OnlinePlaneParams:
    meanshift: MeanShiftParams = field(default_factory=MeanShiftParams)
    grouping: GroupingParams = field(default_factory=GroupingParams)
    split_rounds: int = 3


def split_by_plane_fit(points: np.ndarray, normals: np.ndarray, labels: np.ndarray,
                       distance: float, normal_dot: float, rounds: int) -> np.ndarray:
    """Labels whose vertices lie on their label's fitted plane (see the module docstring)."""
    labels = np.asarray(labels, np.int64)
    out = np.full(len(labels), -1, np.int64)
    pending = labels.copy()
    next_label = 0
    for _ in range(int(rounds)):
        active = pending >= 0
        if not active.any():
            break
        ids, compact = np.unique(pending[active], return_inverse=True)
        lab = np.full(len(labels), -1, np.int64)
        lab[active] = compact
        plane_n, offsets = fit_planes(points, normals, lab, len(ids))
        n_v = plane_n[compact]
        dist = np.abs(np.einsum("ij,ij->i", points[active], n_v) + offsets[compact])
        agree = np.abs(np.einsum("ij,ij->i", normals[active], n_v)) > normal_dot
        inlier = (dist < distance) & agree
        idx = np.flatnonzero(active)
        out[idx[inlier]] = next_label + compact[inlier]
        next_label += len(ids)
        pending[idx[inlier]] = -1  # outliers keep their cluster and are fitted again
    return out


def online_planes(points, normals, edges, embeddings,
                  params: OnlinePlaneParams | None = None) -> np.ndarray:
    """Per-vertex plane labels (V,) int64, 0..P-1 by size (largest first), -1 none."""
    p = params or OnlinePlaneParams()
    g = p.grouping
    pts = np.asarray(points, np.float32).reshape(-1, 3)
    nrm = np.asarray(normals, np.float32).reshape(-1, 3)
    emb = np.asarray(embeddings, np.float32).reshape(len(pts), -1)
    labels, _ = mean_shift(emb, p.meanshift)
    labels = split_by_plane_fit(pts, nrm, labels, g.distance_threshold, g.normal_threshold,
                                p.split_rounds)
    labels = merge_planes(labels, pts, nrm, emb, "embedding", g)
    labels = split_connected_components(labels, edges)
    labels = propagate_labels(labels, edges, emb, g.propagation_rounds)
    labels = drop_small_planes(labels, g.min_plane_vertices)
    return relabel_compact(labels)
