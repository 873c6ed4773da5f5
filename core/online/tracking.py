"""Stable plane ids between consecutive assignments by Hungarian matching (docs/METHOD.md,
Online).

The meshes of two updates differ (the TSDF grew), so vertices are put in correspondence by
nearest neighbour: each new vertex takes the track id of the nearest old vertex within
``max_distance`` (``scipy.spatial.cKDTree``). The overlap of new plane ``i`` with old track
``t`` is the number of new vertices of ``i`` whose nearest old vertex is in ``t``; the one-to-one
assignment maximising the total overlap (``scipy.optimize.linear_sum_assignment``) keeps the old
id where the overlap covers at least ``min_containment`` of the smaller of the two planes (a
plane that grew contains its old self; a plane split in two keeps its id on the larger part).
Unmatched new planes get fresh ids, never reused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree


@dataclass
class Tracked:
    track_ids: np.ndarray  # (P,) int64: the stable id of each new plane label 0..P-1
    next_id: int  # the first id not used yet
    changed: int  # vertices of planes that already existed whose id changed
    considered: int  # vertices whose nearest old vertex was on a plane

    @property
    def changed_fraction(self) -> float:
        return self.changed / self.considered if self.considered else 0.0


def correspondence(old_points: np.ndarray, new_points: np.ndarray, max_distance: float
                   ) -> np.ndarray:
    """Index of the nearest old vertex for each new vertex, -1 beyond ``max_distance``."""
    if len(old_points) == 0:
        return np.full(len(new_points), -1, np.int64)
    dist, idx = cKDTree(old_points).query(new_points, distance_upper_bound=max_distance)
    return np.where(np.isfinite(dist), idx, -1).astype(np.int64)


def match_tracks(old_tracks: np.ndarray, nearest_old: np.ndarray, new_labels: np.ndarray,
                 next_id: int, min_containment: float = 0.5) -> Tracked:
    """Track ids for the new labels.

    ``old_tracks`` (V_old,) track id per old vertex (-1 none); ``nearest_old`` (V_new,) from
    :func:`correspondence`; ``new_labels`` (V_new,) 0..P-1 or -1.
    """
    new_labels = np.asarray(new_labels, np.int64)
    n_new = int(new_labels.max()) + 1 if len(new_labels) and new_labels.max() >= 0 else 0
    hit = nearest_old >= 0
    old_of_new = np.full(len(new_labels), -1, np.int64)
    old_of_new[hit] = old_tracks[nearest_old[hit]]
    pair = (old_of_new >= 0) & (new_labels >= 0)
    track_ids = np.full(n_new, -1, np.int64)
    tracks, old_compact = np.unique(old_of_new[pair], return_inverse=True)
    if n_new and len(tracks):
        overlap = np.bincount(new_labels[pair] * len(tracks) + old_compact,
                              minlength=n_new * len(tracks)).reshape(n_new, len(tracks))
        new_size = np.bincount(new_labels[new_labels >= 0], minlength=n_new)
        old_size = np.bincount(np.searchsorted(tracks, old_tracks[np.isin(old_tracks, tracks)]),
                               minlength=len(tracks))
        rows, cols = linear_sum_assignment(overlap, maximize=True)
        smaller = np.minimum(new_size[rows], old_size[cols])
        ok = (overlap[rows, cols] > 0) & (overlap[rows, cols] >= min_containment * smaller)
        track_ids[rows[ok]] = tracks[cols[ok]]
    fresh = track_ids < 0
    track_ids[fresh] = next_id + np.arange(int(fresh.sum()))
    next_id += int(fresh.sum())
    # Stability: vertices that were on a plane; changed if they are now on another or on none.
    was = old_of_new >= 0
    now = np.where(new_labels >= 0, track_ids[np.maximum(new_labels, 0)], -1)
    changed = int((now[was] != old_of_new[was]).sum())
    return Tracked(track_ids, next_id, changed, int(was.sum()))
