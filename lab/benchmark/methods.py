"""The one registry of benchmarked methods: a name, the worker's arguments, the scene variant.

A method is run as ``python -m core reconstruct SCENE --out DIR *worker_args`` on the scene variant
it names (``clean``: exact sensor depth; ``noisy``: the ``--depth-noise`` sensor model, clean depth
kept under ``gt/depth_clean`` for the evaluation). ``{scene}`` in an argument is replaced by the
scene folder, so an oracle can point the worker at the scene's ground truth (for example
``("--instances", "{scene}/gt/instances")``).

To add a row to the benchmark table, add one :class:`Method` to ``METHODS``; nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

VARIANTS = ("clean", "noisy")


@dataclass(frozen=True)
class Method:
    name: str
    worker_args: tuple[str, ...]
    variant: str = "clean"
    description: str = ""
    default: bool = True  # part of a run that names no --methods

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"method {self.name}: variant must be one of {VARIANTS}")

    def args_for(self, scene: Path) -> list[str]:
        return [a.replace("{scene}", str(scene)) for a in self.worker_args]


METHODS: dict[str, Method] = {m.name: m for m in [
    Method("geometry", ("--method", "geometry"), "clean",
           "geometry-only sequential RANSAC (distance + normal test) on exact sensor depth"),
    Method("geometry-noisy", ("--method", "geometry"), "noisy",
           "geometry-only sequential RANSAC on the Kinect-like noisy depth"),
    Method("airplanes", ("--method", "airplanes"), "clean",
           "AirPlanes: training-free 2-D cues distilled by the per-scene MLP, exact depth"),
    Method("airplanes-noisy", ("--method", "airplanes"), "noisy",
           "AirPlanes on the Kinect-like noisy depth"),
    Method("airplanes-fused", ("--method", "airplanes-fused"), "clean",
           "per-pixel embeddings fused in the TSDF, no test-time optimisation (paper's ablation)"),
    Method("airplanes-fused-noisy", ("--method", "airplanes-fused"), "noisy",
           "the same ablation on noisy depth"),
    Method("airplanes-meanshift", ("--method", "airplanes", "--online"), "clean",
           "AirPlanes online: the MLP's online schedule, mean-shift + geometry every 5 "
           "keyframes, Hungarian-stable ids (core/online)", default=False),
    Method("airplanes-oracle", ("--method", "airplanes", "--cues", "oracle"), "clean",
           "AirPlanes with ground-truth instance masks as the 2-D cues (upper bound)"),
    Method("airplanes-oracle-noisy", ("--method", "airplanes", "--cues", "oracle"), "noisy",
           "the upper bound on noisy depth"),
    Method("airplanes-planar0", ("--method", "airplanes", "--planar-threshold", "0"), "clean",
           "AirPlanes without the planar-probability channel (every voxel meshed)", default=False),
    Method("airplanes-mask", ("--method", "airplanes", "--planar-threshold", "0.25"), "clean",
           "AirPlanes with the paper's planar mask (0.25) forced on for the training-free cues",
           default=False),
    Method("airplanes-oracle-planar0",
           ("--method", "airplanes", "--cues", "oracle", "--planar-threshold", "0"), "clean",
           "the upper bound without the planar mask (oracle cues mask at 0.25 by default)",
           default=False),
    Method("geometry-mvs", ("--method", "geometry", "--depth", "mvs"), "clean",
           "geometry-only RANSAC on multi-view stereo depth from the colour images alone, with "
           "planar completion (the default)", default=False),
    Method("airplanes-mvs", ("--method", "airplanes", "--depth", "mvs"), "clean",
           "AirPlanes on multi-view stereo depth from the colour images alone, with planar "
           "completion (the default)", default=False),
    Method("geometry-mvs-stereo-only",
           ("--method", "geometry", "--depth", "mvs", "--depth-completion", "off"), "clean",
           "geometry-only RANSAC on the confident stereo depth alone (no planar completion)",
           default=False),
    Method("airplanes-mvs-stereo-only",
           ("--method", "airplanes", "--depth", "mvs", "--depth-completion", "off"), "clean",
           "AirPlanes on the confident stereo depth alone (no planar completion)", default=False),
    Method("airplanes-mvs-mask",
           ("--method", "airplanes", "--depth", "mvs", "--planar-threshold", "0.25"), "clean",
           "AirPlanes on multi-view stereo depth with the planar mask (0.25) forced on",
           default=False),
    Method("airplanes-mvs-planar0",
           ("--method", "airplanes", "--depth", "mvs", "--planar-threshold", "0"), "clean",
           "AirPlanes on multi-view stereo depth without the planar-probability channel",
           default=False),
]}


def resolve(names: str | None) -> list[Method]:
    """Methods named in a comma-separated list (all default ones for None or empty)."""
    if not names:
        return [m for m in METHODS.values() if m.default]
    out = []
    for name in (n.strip() for n in names.split(",")):
        if not name:
            continue
        if name not in METHODS:
            raise KeyError(f"unknown method {name!r}; known: {', '.join(METHODS)}")
        out.append(METHODS[name])
    return out
