"""Online mode: planes that grow while the capture streams in (docs/METHOD.md, Online).

- :mod:`core.online.stream`: keyframes in order, from a capture or a folder that grows;
- :mod:`core.online.reconstructor`: growing TSDF, the MLP's online schedule, per-update planes;
- :mod:`core.online.meanshift`: vectorised torch mean-shift (bandwidth 0.25);
- :mod:`core.online.planes`: mean-shift clusters split by plane fit, then core/planes/grouping.py's
  merge, connected components, propagation and small-plane removal;
- :mod:`core.online.tracking`: stable plane ids by Hungarian matching between updates;
- :mod:`core.online.pipeline`: ``python -m core reconstruct ... --online``, partial results;
- :mod:`core.online.partials`: the planes updates and partial folders made in the planes thread;
- :mod:`core.online.timing`: the per-keyframe timing table (``python -m core.online.timing``).
"""
