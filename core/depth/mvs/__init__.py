"""Plane-sweep multi-view stereo: depth for posed colour images that have none (docs/METHOD.md,
Depth).

Per reference keyframe (all in torch, CPU by default, CUDA when asked for):

1. ``neighbours``: the N source frames (4-8) with the best view overlap and enough baseline,
   scored for all frames at once;
2. ``sweep``: a cost volume over 64 inverse-depth bins (0.25-5 m unless the capture says
   otherwise): each source warped onto every fronto-parallel plane by its homography, windowed
   NCC on grey images from box filters, the best half of the sources averaged per pixel (so a
   pixel occluded in some sources still matches); chunked over depth bins so memory stays under
   the budget (estimated before anything is allocated);
3. ``aggregate``: the cost volume smoothed by a guided filter with the reference image as guide
   (edge-aware: cost does not bleed across image edges);
4. ``refine``: winner-take-all, parabola fit for the sub-bin minimum, and a photometric confidence
   (matching cost, distinctiveness of the minimum, texture, not on the range's ends);
5. ``consistency``: each keyframe's depth reprojected into neighbouring keyframes' depth maps and
   back; depth that no other keyframe confirms is masked before fusion.

``stereo.stereo_depths`` runs the lot over a capture's keyframes. Plain functions over arrays.
"""

from .params import MVSParams

__all__ = ["MVSParams"]
