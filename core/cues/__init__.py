"""2-D plane cue providers (NOTES.md step 1): planar probability, per-pixel plane embedding and
camera-frame normals per keyframe, behind one interface (:mod:`core.cues.base`).

- ``default``: :class:`core.cues.training_free.TrainingFreeCues` (colour superpixels merged by
  plane fit; no weights needed);
- ``oracle``: :class:`core.cues.oracle.OracleCues` (ground-truth instance masks; upper bound);
- ``learned``: :class:`core.cues.learned.LearnedCues` (a small network from a weights file).
"""

from __future__ import annotations

from .base import CUE_SIZE, CueProvider, PlaneCues, cue_size, lattice_codes, resize_inputs

PROVIDERS = ("default", "oracle", "learned")


def make_provider(name: str, weights=None, masks=None, **kw) -> CueProvider:
    """A provider by name: ``default``; ``oracle`` (``masks``: sequence or callable index -> ids);
    ``learned`` (``weights``: path of a weights file)."""
    if name == "default":
        from .training_free import TrainingFreeCues, TrainingFreeParams

        return TrainingFreeCues(TrainingFreeParams(**kw))
    if name == "oracle":
        from .oracle import OracleCues

        if masks is None:
            raise ValueError("the oracle cues need ground-truth instance masks")
        return OracleCues(masks, **kw)
    if name == "learned":
        from .learned import LearnedCues, WeightsError

        if weights is None:
            raise WeightsError("--cues learned needs --weights PATH (a cue-network weights file)")
        return LearnedCues.from_file(weights, **kw)
    raise ValueError(f"unknown cue provider {name!r}; choose one of {', '.join(PROVIDERS)}")


__all__ = [
    "CUE_SIZE",
    "PROVIDERS",
    "CueProvider",
    "PlaneCues",
    "cue_size",
    "lattice_codes",
    "make_provider",
    "resize_inputs",
]
