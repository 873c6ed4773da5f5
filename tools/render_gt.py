"""Render a synthetic scene's ground-truth planes, coloured by plane, the way results are rendered.

    .venv/bin/python tools/render_gt.py SCENE --png OUT.png [--blend OUT.blend]
    .venv/bin/python tools/render_gt.py RESULT_DIR --result --png OUT.png   (a worker's result)

The GT planar mesh (``gt/planes_mesh.ply``, plane_id >= 0) and ``gt/planes.json`` are turned into
a result folder in a temporary directory and imported with ``airplanes.import_result``; the
ceiling is left out so that the camera sees into the room.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from core.planes.colors import plane_colors  # noqa: E402
from core.results.ply import read_ply, write_ply  # noqa: E402


def gt_as_result(scene: Path, folder: Path) -> Path:
    planes = json.loads((scene / "gt" / "planes.json").read_text())["planes"]
    keep = {p["id"] for p in planes if p.get("kind") != "ceiling"}
    v, f, attrs = read_ply(scene / "gt" / "planes_mesh.ply")
    pid = attrs["plane_id"].astype(np.int64)
    pid = np.where(np.isin(pid, list(keep)), pid, -1)
    colors = plane_colors(max(keep) + 1 if keep else 0)
    rgb = (colors[np.maximum(pid, 0)] * 255).astype(np.uint8)
    write_ply(folder / "planar_mesh.ply", v, f,
              {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
               "plane_id": pid.astype(np.int32)})
    out = [{**p, "color": colors[p["id"]].tolist(), "vertex_count": int((pid == p["id"]).sum())}
           for p in planes if p["id"] in keep]
    (folder / "planes.json").write_text(json.dumps(
        {"version": 1, "capture": str(scene), "method": "ground truth", "planes": out}))
    return folder


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="tools/render_gt.py", description=__doc__.splitlines()[0])
    p.add_argument("scene", type=Path)
    p.add_argument("--png", type=Path, required=True)
    p.add_argument("--blend", type=Path)
    p.add_argument("--samples", type=int, default=16)
    p.add_argument("--result", action="store_true",
                   help="the folder is a worker result, not a scene")
    args = p.parse_args(argv)
    import bpy
    from headless import ensure_extension

    package = ensure_extension(install=True)
    render = __import__(f"{package.__name__}.airplanes_blender.render", fromlist=["render_png"])
    bpy.ops.wm.read_homefile(use_empty=True)
    with tempfile.TemporaryDirectory(prefix="airplanes-gt-") as tmp:
        folder = args.scene if args.result else gt_as_result(args.scene, Path(tmp))
        bpy.ops.airplanes.import_result(directory=str(folder))
    objects = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    render.render_png(bpy.context.scene, objects, args.png, samples=args.samples)
    if args.blend:
        bpy.ops.wm.save_as_mainfile(filepath=str(args.blend))
    print(f"{len(objects)} planes -> {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
