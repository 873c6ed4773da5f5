"""2-D plane cue providers (docs/METHOD.md, Cues): planar probability, per-pixel plane embedding
and camera-frame normals per keyframe, behind one interface (:mod:`core.cues.base`).

- ``default``: :class:`core.cues.training_free.TrainingFreeCues` (colour superpixels merged by
  plane fit; no weights needed);
- ``oracle``: :class:`core.cues.oracle.OracleCues` (ground-truth instance masks; upper bound);
- ``learned``: :class:`core.cues.learned.LearnedCues` (a small network from a weights file).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..config import CUES
from .base import CUE_SIZE, CueProvider, PlaneCues, lattice_codes, resize_inputs

if TYPE_CHECKING:
    from ..config import ReconstructionConfig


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
    raise ValueError(f"unknown cue provider {name!r}; choose one of {', '.join(CUES)}")


def config_provider(config: ReconstructionConfig, frame_names: list[str],
                    capture_root: str | Path) -> CueProvider:
    """The provider ``config`` asks for; the oracle reads ``config.instances`` (default: the
    capture's ``gt/instances``), one ``NAME.png`` per keyframe name in ``frame_names``."""
    if config.cues == "oracle":
        from .oracle import OracleCues

        folder = (Path(config.instances) if config.instances
                  else Path(capture_root) / "gt" / "instances")
        return OracleCues.from_folder(folder, frame_names)
    return make_provider(config.cues, weights=config.weights or None)


__all__ = [
    "CUE_SIZE",
    "CueProvider",
    "PlaneCues",
    "config_provider",
    "lattice_codes",
    "make_provider",
    "resize_inputs",
]
