"""The online mode's per-keyframe cost, variants side by side on the same keyframes in one run.

Each variant is an :class:`core.online.reconstructor.OnlineReconstructor` with the pipeline's
parameters (core/config.py) and one change: ``before`` the exact all-pairs MLP loss with the MLP
update and the planes update on the keyframe path (the product before issue #21), ``overlap``
sampled pairs and the MLP update overlapping the next keyframe but the planes update still in line,
``product`` today's defaults (the planes update also in a background thread). The variants take
turns one block of ``every`` keyframes at a time, the order rotating, so that a change in the
shared machine's load hits all of them alike. A block starts with the planes update of the
keyframes before it (the state is the same as right after them), so a background update runs
beside its own variant's next keyframes, as in a real run; the block ends when that update is
done. Per variant: median and 95th percentile of every stage (core.online.timing) and of the
keyframe path's wall time. The MLP update of a block's last keyframe finishes before the next
variant's turn, so the first keyframe of each block waits for none (in a real run it may wait a
little): tools/speed.py's whole runs of the pipeline have no such boundary.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from core.config import ReconstructionConfig
from core.cues import make_provider
from core.online.reconstructor import OnlineReconstructor
from core.online.timing import summarise
from core.runtime import torch_threads

from .inputs import Frames

VARIANTS = {"before": {"pairs_per_pixel": 0, "overlap_mlp": False, "background_planes": False},
            "overlap": {"background_planes": False},
            "product": {}}
# OnlineReconstructor fields a variant may set (the rest of a change is the MLP's).
THREAD_FIELDS = ("overlap_mlp", "background_planes", "planes_nice", "max_queued_updates")


def _reconstructor(config: ReconstructionConfig, change: dict) -> OnlineReconstructor:
    mlp = config.online_mlp_params("cpu")
    if "pairs_per_pixel" in change:
        mlp = replace(mlp, pairs_per_pixel=change["pairs_per_pixel"])
    threads = {k: v for k, v in change.items() if k in THREAD_FIELDS}
    return OnlineReconstructor(config.tsdf_params(), mlp, config.online_plane_params(),
                               make_provider(config.cues), "cpu", config.max_depth, **threads)


def online_section(frames: Frames, config: ReconstructionConfig, keyframes: int = 30,
                   variants: dict | None = None) -> dict:
    """``{"keyframes", "every", "variants": {name: summary}, "planes": {name: count}}``."""
    variants = variants or VARIANTS
    every = max(1, config.online_every)
    n = min(len(frames), keyframes)
    d = frames.depth
    with torch_threads(1):  # as the online pipeline runs
        recs = {name: _reconstructor(config, change) for name, change in variants.items()}
        planes = dict.fromkeys(recs, 0)
        names = list(recs)
        for b, start in enumerate([*range(0, n, every), n]):  # the last block: its update
            for name in names[b % len(names):] + names[:b % len(names)]:
                rec = recs[name]
                update = rec.request_update() if start else None  # after the previous block
                for i in range(start, min(start + every, n)):
                    rec.add_keyframe(frames.colors[i], d.depths[i], d.Ks[i], d.poses[i])
                if update is not None:
                    update = update.result()
                    planes[name] = 0 if update is None else len(update.track_ids)
                rec.wait_mlp()
        for rec in recs.values():
            rec.close()
    out = {"keyframes": n, "every": every, "threads": torch.get_num_threads(),
           "variants": {k: summarise(r.timings) for k, r in recs.items()}, "planes": planes}
    out["ratios"] = {k: {c: _ratio(out["variants"]["before"], s, c) for c in ("wall", "mlp")}
                     for k, s in out["variants"].items()} if "before" in recs else {}
    return out


def _ratio(before: dict, after: dict, column: str) -> float:
    a, b = after[column]["median_ms"], before[column]["median_ms"]
    return float(b / a) if a > 0 else float("nan")


def online_table(section: dict) -> str:
    cols = ("fusion", "cues", "mlp", "wait", "mesh", "embed", "clustering", "total", "wall",
            "latency")
    lines = [f"{section['keyframes']} keyframes, planes every {section['every']}; ms per keyframe, "
             "median / 95th percentile", "",
             "| variant | " + " | ".join(cols) + " | planes |",
             "|---|" + "---|" * (len(cols) + 1)]
    for name, s in section["variants"].items():
        cells = [f"{s[c]['median_ms']:.0f} / {s[c]['p95_ms']:.0f}" for c in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {section['planes'][name]} |")
    return "\n".join(lines)
