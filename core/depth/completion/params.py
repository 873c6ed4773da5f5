"""Parameters of the planar completion of stereo depth (docs/METHOD.md, Depth)."""

from __future__ import annotations

from dataclasses import dataclass

# Per-pixel depth source codes (DepthFrames.source, report.json "depth_sources").
NONE, STEREO, COMPLETED = 0, 1, 2
SOURCE_NAMES = {NONE: "none", STEREO: "stereo", COMPLETED: "completed"}


@dataclass
class CompletionParams:
    # Colour-only segments (the training-free segmentation on a flat depth) at this width.
    segment_width: int = 128
    # Its merging, stricter than the cues' (docs/METHOD.md, Depth): without depth, colour is the
    # only evidence that two regions are one surface.
    segment_superpixels: int = 200
    segment_color_tol: float = 3.0
    segment_color_texture: float = 0.3
    segment_min_area: float = 0.002
    # Planes in inverse depth, 1/z = a u + b v + c, by RANSAC over each segment's confident pixels.
    planes_per_segment: int = 3  # sequential RANSAC rounds per segment
    hypotheses: int = 64
    score_points: int = 200  # hypotheses are scored on this many random pixels per segment
    min_unconfident: int = 20  # segments with fewer pixels to fill get no plane
    inlier_rel_depth: float = 0.03  # |z_plane - z| / z of an inlier
    min_inliers: int = 40  # confident pixels a plane needs (at 256x192)
    # An unconfident pixel takes the plane of its segment's nearest plane inlier (True) or of its
    # nearest confident pixel, staying empty when that one is an outlier (False).
    fill_from_inliers: bool = True
    min_spread: float = 0.3  # inlier std / filled region std along both principal image axes
    max_grazing_deg: float = 75.0  # no fill where the ray meets the plane flatter than this
    # Multi-view checks of the filled pixels (neighbouring keyframes as for the stereo's mask).
    agree_views: int = 1  # keyframes whose completed depth must confirm a fill
    agree_rel_depth: float = 0.05
    agree_pixels: float = 1.5
    free_space_rel: float = 0.05  # a fill this much in front of another view's stereo depth
    min_kept_share: float = 0.3  # a plane's fill is dropped when fewer of its pixels pass
    # Fuse -> fill rounds: the neighbours' checked depth seen from a keyframe supports its planes.
    propagate_rounds: int = 1
    # Confident stereo pixels that are inliers of a plane of their segment take its depth.
    snap_stereo: bool = True
    # Planes in every segment, also those with under min_unconfident pixels to fill (their
    # stereo is snapped and its off-plane pixels dropped too).
    planes_in_every_segment: bool = True
    # Confident stereo pixels that are inliers of no plane of a segment whose planes hold at
    # least this share of its confident pixels are dropped and filled like unconfident ones
    # (0: off); docs/METHOD.md, Planar completion.
    drop_off_plane_share: float = 0.7
    propagate_keep_seen: bool = False  # keep the neighbours' depth off every plane too
    seed: int = 0
    # The next keyframe's colour segments computed in a second thread during this one's fills
    # (the same segments either way).
    segments_in_thread: bool = True
