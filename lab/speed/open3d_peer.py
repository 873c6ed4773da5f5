"""The Open3D side of ``python -m lab speed``, run as a script by the peer interpreter.

Needs only numpy and open3d (``tools/envs.py`` makes ``.venv-peers`` with ``open3d-cpu==0.19.0``);
imports nothing of the product. Inputs and outputs are files: npz (read with
``allow_pickle=False``) in, a JSON report (and npz labels, a PLY mesh) out.

- ``tsdf``: ``ScalableTSDFVolume`` (legacy, CPU) integration of every frame, the RGBD images built
  once before timing (the inputs are preloaded on both sides); a warm-up, then ``--repeats``
  fresh volumes. The mesh of the last run is extracted (timed apart) and its vertex count
  reported: Open3D 0.20.0's legacy class returns an almost empty mesh (38 vertices on 7-Scenes
  RedKitchen at 4 cm, none at 2 cm; 0.19 and 0.20's tensor ``VoxelBlockGrid`` work), so a time
  alone proves nothing.
- ``grouping``: a sequential ``segment_plane`` loop (remove the inliers, stop below
  ``--min-inliers`` or after ``--max-planes``) and ``detect_planar_patches`` with its defaults, on
  the product's mesh vertices and normals. Patches are boxes; a point takes the first patch
  whose box holds it (a loop over patches, not points).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d


def _timed(fn, repeats: int):
    fn()  # warm-up
    runs, out = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs), runs, out


def tsdf(args) -> dict:
    data = np.load(args.inputs, allow_pickle=False)
    depths, Ks, poses = data["depths"].astype(np.float32), data["Ks"], data["poses"]
    n, h, w = depths.shape
    blank = o3d.geometry.Image(np.zeros((h, w, 3), np.uint8))
    frames = []
    for i in range(n):  # building the inputs, not timed
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            blank, o3d.geometry.Image(np.ascontiguousarray(depths[i])), depth_scale=1.0,
            depth_trunc=args.max_depth, convert_rgb_to_intensity=False)
        K = Ks[i]
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        frames.append((rgbd, intr, np.linalg.inv(poses[i])))

    def fuse():
        vol = o3d.pipelines.integration.ScalableTSDFVolume(
            voxel_length=args.voxel, sdf_trunc=args.trunc,
            color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor)
        for rgbd, intr, extr in frames:
            vol.integrate(rgbd, intr, extr)
        return vol

    median, runs, vol = _timed(fuse, args.repeats)
    t0 = time.perf_counter()
    mesh = vol.extract_triangle_mesh()
    mesh_s = time.perf_counter() - t0
    if args.mesh:
        o3d.io.write_triangle_mesh(args.mesh, mesh)
    return {"frames": n, "median_s": median, "runs_s": runs, "frames_per_s": n / median,
            "mesh_s": mesh_s, "vertices": len(mesh.vertices), "triangles": len(mesh.triangles)}


def segment_plane_loop(pcd, distance: float, iterations: int, min_inliers: int,
                       max_planes: int) -> np.ndarray:
    labels = np.full(len(pcd.points), -1, np.int64)
    index = np.arange(len(pcd.points))
    rest = pcd
    for k in range(max_planes):  # one plane per step, as a user would write it
        if len(index) < max(3, min_inliers):
            break
        _model, inliers = rest.segment_plane(distance_threshold=distance, ransac_n=3,
                                             num_iterations=iterations)
        if len(inliers) < min_inliers:
            break
        labels[index[inliers]] = k
        keep = np.ones(len(index), bool)
        keep[inliers] = False
        rest = rest.select_by_index(inliers, invert=True)
        index = index[keep]
    return labels


def patch_labels(pcd) -> np.ndarray:
    boxes = pcd.detect_planar_patches()
    labels = np.full(len(pcd.points), -1, np.int64)
    for k, box in enumerate(boxes):  # a loop over patches (tens), not over points
        idx = np.asarray(box.get_point_indices_within_bounding_box(pcd.points), np.int64)
        free = idx[labels[idx] < 0]
        labels[free] = k
    return labels


def grouping(args) -> dict:
    data = np.load(args.inputs, allow_pickle=False)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(data["points"].astype(np.float64)))
    pcd.normals = o3d.utility.Vector3dVector(data["normals"].astype(np.float64))
    o3d.utility.random.seed(args.seed)
    loop = _timed(lambda: segment_plane_loop(pcd, args.distance, args.iterations,
                                             args.min_inliers, args.max_planes), args.repeats)
    patches = _timed(lambda: patch_labels(pcd), args.repeats)
    np.savez(args.labels, segment_plane=loop[2], patches=patches[2])
    count = lambda lab: int(lab.max()) + 1 if lab.size and lab.max() >= 0 else 0
    return {"vertices": len(pcd.points),
            "segment_plane": {"median_s": loop[0], "runs_s": loop[1], "planes": count(loop[2])},
            "patches": {"median_s": patches[0], "runs_s": patches[1], "planes": count(patches[2])}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="task", required=True)
    t = sub.add_parser("tsdf")
    t.add_argument("--voxel", type=float, required=True)
    t.add_argument("--trunc", type=float, required=True)
    t.add_argument("--max-depth", type=float, default=3.0)
    t.add_argument("--mesh", default=None, help="write the extracted mesh here (PLY)")
    g = sub.add_parser("grouping")
    g.add_argument("--distance", type=float, default=0.10)
    g.add_argument("--iterations", type=int, default=1000)
    g.add_argument("--min-inliers", type=int, default=100)
    g.add_argument("--max-planes", type=int, default=100)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--labels", required=True, help="npz to write the per-vertex labels to")
    for s in (t, g):
        s.add_argument("--inputs", required=True, help="npz written by lab/speed/peer.py")
        s.add_argument("--repeats", type=int, default=5)
        s.add_argument("--out", required=True, help="JSON report")
    args = p.parse_args(argv)
    report = tsdf(args) if args.task == "tsdf" else grouping(args)
    report["open3d"] = o3d.__version__
    report["numpy"] = np.__version__
    with open(args.out, "w") as fh:
        json.dump(report, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
