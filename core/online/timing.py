"""The per-keyframe timing table of an online run, beside the paper's figures.

``python -m core.online.timing RESULT_DIR [RESULT_DIR ...]`` prints it from the runs'
``report.json`` (key ``online``). Per keyframe: ``fusion``, ``cues`` (the 2-D plane cues: the
paper's 65 ms network makes them, with depth), ``mlp`` (10 iterations), and on update keyframes
(every K) ``mesh``, ``embed`` (MLP on the mesh vertices) and ``clustering`` (mean-shift,
geometry, Hungarian matching, planarization); 0 on the others. ``total`` is their sum, with and
without the cues; ``read`` (image loading) is shown apart and counted in neither. When the MLP
update overlaps the next keyframe (``OnlineReconstructor.overlap_mlp``), ``total`` is the work
done per keyframe and ``wall`` the keyframe path's own time (fusion, cues, ``wait`` for the
previous MLP update, the planes update when it runs in line): the time that has to fit in a
keyframe interval. With the planes update in a background thread (the default) it is not part of
``wall``; ``latency`` is its time from the keyframe that asked for it to its result (0 on the
keyframes that asked for none).
Median and 95th percentile over all keyframes of all the given runs, and the mean (the cost
amortised over K).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

COLUMNS = ("fusion", "cues", "mlp", "mesh", "embed", "clustering")
EXTRA = (*COLUMNS, "total", "total_no_cues", "wait", "wall", "latency", "read")
# The paper's (its section 5.5; docs/METHOD.md, Online), RTX A6000, ms per keyframe; None where
# it gives no figure.
PAPER_MS = {"fusion": 1, "cues": 65, "mlp": 61, "mesh": None, "embed": None, "clustering": 25,
            "total": 152, "total_no_cues": 87}
KEYFRAME_INTERVAL_MS = 272  # ScanNet's mean keyframe interval


def with_totals(rows: list[dict]) -> list[dict]:
    """Rows with every column (0 where absent) plus ``total`` and ``total_no_cues``."""
    out = []
    for r in rows:
        row = {c: float(r.get(c, 0.0)) for c in COLUMNS}
        row["total"] = sum(row.values())
        row["total_no_cues"] = row["total"] - row["cues"]
        row["read"] = float(r.get("read", 0.0))
        row["wait"] = float(r.get("wait", 0.0))
        row["wall"] = float(r.get("wall", row["total"]))
        row["latency"] = float(r.get("latency", 0.0))
        out.append(row)
    return out


def summarise(rows: list[dict]) -> dict:
    """``{column: {"median_ms", "p95_ms", "mean_ms"}}`` over the keyframes ``rows``."""
    rows = with_totals(rows)
    out = {}
    for c in EXTRA:
        v = np.array([r[c] for r in rows], np.float64) * 1000.0
        out[c] = {"median_ms": float(np.median(v)) if len(v) else 0.0,
                  "p95_ms": float(np.percentile(v, 95)) if len(v) else 0.0,
                  "mean_ms": float(v.mean()) if len(v) else 0.0}
    return out


def format_table(summary: dict, keyframes: int, every: int | None = None) -> str:
    head = (f"per keyframe, ms ({keyframes} keyframes"
            + (f", planes updated every {every}" if every else "") + ")")
    lines = [head, "| stage | median | p95 | mean | paper (A6000) |", "|---|---|---|---|---|"]
    for c in EXTRA:
        s = summary[c]
        paper = PAPER_MS.get(c)
        lines.append(f"| {c} | {s['median_ms']:.1f} | {s['p95_ms']:.1f} | {s['mean_ms']:.1f} | "
                     f"{'' if paper is None else paper} |")
    lines.append(f"keyframe interval (ScanNet): {KEYFRAME_INTERVAL_MS} ms")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2 if not argv else 0
    rows, every = [], None
    for d in argv:
        report = json.loads((Path(d) / "report.json").read_text())
        online = report.get("online")
        if not online:
            print(f"{d}: report.json has no online timings (not an --online run)", file=sys.stderr)
            return 1
        rows += online["keyframe_seconds"]
        every = online.get("every", every)
        stab = online.get("label_stability", {})
        print(f"{d}: {len(online['keyframe_seconds'])} keyframes, changed fraction "
              f"median {stab.get('median_changed_fraction')}, "
              f"mean {stab.get('mean_changed_fraction')}")
    print(format_table(summarise(rows), len(rows), every))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
