"""The speed benchmark's markdown: one table per section of the result dict (cli.py)."""

from __future__ import annotations

import statistics
from pathlib import Path

from .scaling import STAGES

OPEN3D_LOOP = "Open3D segment_plane loop"


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _s(x) -> str:
    if x is None or x != x:
        return "-"
    return f"{x * 1000:.0f} ms" if x < 1 else f"{x:.2f} s"


def _ratio(a, b) -> str:
    return f"{a / b:.2f}x" if a and b else "-"


def _mesh_check(vertices: int, product: int | None) -> str:
    """A fast fusion that returns an almost empty mesh (Open3D 0.20's legacy volume) is no win."""
    if not product:
        return "-"
    return "ok" if vertices >= 0.5 * product else "almost empty: time not comparable"


def tsdf_table(rows: list[dict]) -> str:
    ref = {r["voxel"]: r["frames_per_s"] for r in rows
           if r["tool"].startswith("Open3D") and r["threads"] == "default"}
    product = {r["voxel"]: r["vertices"] for r in rows if r["tool"] == "product"}
    out = [[r["tool"], r["threads"], f"{r['voxel'] * 100:g} cm", r["frames"], _s(r["median_s"]),
            f"{r['frames_per_s']:.0f}", _ratio(r["frames_per_s"], ref.get(r["voxel"])),
            f"{r['vertices']:,}", _mesh_check(r["vertices"], product.get(r["voxel"]))]
           for r in rows]
    return table(["tool", "threads", "voxel", "frames", "median", "frames/s",
                  "vs Open3D (default threads)", "mesh vertices", "mesh check"], out)


def stages_table(rows: list[dict]) -> str:
    out = []
    for r in rows:
        note = r.get("skipped") or (f"{r['vertices']:,} vertices" if "vertices" in r else "")
        if "per_keyframe_s" in r:
            note = f"{_s(r['per_keyframe_s'])} per keyframe"
        out.append([r["stage"], r.get("keyframes", "-"), _s(r.get("median_s")), note])
    return table(["stage", "keyframes", "median", "note"], out)


def grouping_table(rows: list[dict]) -> str:
    loop = {r["scene"]: r["median_s"] for r in rows if r["tool"] == OPEN3D_LOOP}
    out = [[r["tool"], f"{r['vertices']:,}", _s(r["median_s"]), r["planes"],
            _ratio(loop.get(r["scene"]), r["median_s"])] for r in rows]
    return table(["grouping", "vertices", "median", "planes", "faster than the segment_plane loop"],
                 out)


def quality_tables(rows: list[dict]) -> str:
    per_scene = [[r["scene"], r["tool"], f"{r['vertices']:,}", _s(r["median_s"]), r["planes"],
                  f"{r['voi']:.3f}", f"{r['ri']:.3f}", f"{r['sc']:.3f}"] for r in rows]
    tools = list(dict.fromkeys(r["tool"] for r in rows))
    loop = {r["scene"]: r["median_s"] for r in rows if r["tool"] == OPEN3D_LOOP}
    summary = []
    for tool in tools:
        rs = [r for r in rows if r["tool"] == tool]
        speedups = [loop[r["scene"]] / r["median_s"] for r in rs if r["scene"] in loop]
        mean = lambda k: statistics.fmean(r[k] for r in rs)
        summary.append([tool, len(rs), _s(statistics.median(r["median_s"] for r in rs)),
                        f"{statistics.median(speedups):.1f}x" if speedups else "-",
                        f"{mean('voi'):.3f}", f"{mean('ri'):.3f}", f"{mean('sc'):.3f}"])
    return (table(["grouping", "scenes", "median s / scene", "faster than the loop (median)",
                   "VOI ↓", "RI ↑", "SC ↑"], summary) + "\n\n"
            + table(["scene", "grouping", "vertices", "median", "planes", "VOI ↓", "RI ↑",
                     "SC ↑"], per_scene))


def scaling_table(rows: list[dict]) -> str:
    out = []
    for r in rows:
        name = Path(r["capture"]).name
        if "error" in r:
            out.append([name, "-", f"{r['voxel'] * 100:g} cm", "-", r["error"]]
                       + [""] * (len(STAGES) + 1))
            continue
        sec = r["seconds"]
        out.append([name, r["frames"], f"{r['voxel'] * 100:g} cm", f"{r['vertices']:,}"]
                   + [_s(sec.get(s)) for s in STAGES]
                   + [_s(r["total_s"]), f"{r['peak_total_mib']:.0f}"])
    return table(["capture", "frames", "voxel", "vertices", *STAGES, "total", "peak MiB"], out)


def offline_table(r: dict) -> str:
    if "error" in r:
        return f"`{' '.join(r.get('command', []))}` failed: {r['error']}"
    st = r["stage_seconds"]
    return (f"`{' '.join(r['command'])}`: {r['counts']['keyframes']} keyframes, "
            f"{r['counts']['mesh_vertices']:,} vertices, {r['counts']['planes']} planes\n\n"
            + table([*st, "stages total", "wall"],
                    [[f"{v:.2f}" for v in st.values()] + [f"{r['total_stage_s']:.2f}",
                                                          f"{r['wall_s']:.2f}"]]))


def _online_table(section: dict) -> str:
    from .online import online_table

    return online_table(section)


def markdown(result: dict) -> str:
    parts = [f"# Speed: {Path(result['capture']).name}, medians of {result['repeats']} runs "
             f"after a warm-up", "",
             f"Load average (1, 5, 15 min) at the start {result['load_average_start']}, at the "
             f"end {result.get('load_average_end')}. Open3D: {result['peer']}."]
    sections = [("tsdf", "TSDF fusion, every frame", tsdf_table),
                ("stages", "Stages alone, the capture's keyframes", stages_table),
                ("grouping", "Grouping on the capture's mesh (no GT)", grouping_table),
                ("quality", "Grouping speed and quality on benchmark scenes", quality_tables),
                ("scaling", "Scaling: one fresh process per row (seconds, peak resident MiB)",
                 scaling_table),
                ("offline", "Whole offline reconstruction", offline_table),
                ("online", "Online mode per keyframe, before and now (interleaved)",
                 _online_table)]
    for key, title, fn in sections:
        if result.get(key):
            parts += ["", f"## {title}", "", fn(result[key])]
    return "\n".join(parts) + "\n"
