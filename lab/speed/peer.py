"""Running the Open3D peer (open3d_peer.py) in its own interpreter, through files.

The peer interpreter is given with ``--peer-python`` (``tools/speed.py`` passes
``.venv-peers/bin/python``); without one, or when it cannot import open3d, the Open3D rows are
left out with the reason in the report. Argument lists only, never a shell.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np

from core.errors import AirPlanesError

from .inputs import read_labels_npz, write_depth_npz, write_points_npz

SCRIPT = Path(__file__).with_name("open3d_peer.py")


class PeerError(AirPlanesError):
    """The peer interpreter failed on a task."""


class Open3DPeer:
    def __init__(self, python: str | Path, workdir: Path, timeout: float = 1800.0):
        self.python, self.workdir, self.timeout = str(python), Path(workdir), timeout
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._count = 0

    @classmethod
    def find(cls, python: str | Path | None, workdir: Path) -> tuple[Open3DPeer | None, str]:
        """The peer for ``python``, or None and why not (no interpreter given, none there, no
        open3d in it)."""
        if not python:
            return None, "no --peer-python given"
        if not Path(python).exists():
            return None, f"peer interpreter {python} not found (python3 tools/speed.py makes it)"
        proc = subprocess.run([str(python), "-c", "import open3d; print(open3d.__version__)"],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
            return None, f"{python} cannot import open3d: {tail}"
        peer = cls(python, workdir)
        peer.version = proc.stdout.strip()
        return peer, ""

    def _run(self, args: list[str], threads: int | None = None) -> dict:
        self._count += 1
        out = self.workdir / f"peer-{self._count}.json"
        env = dict(os.environ)
        if threads is not None:
            env["OMP_NUM_THREADS"] = str(threads)
        cmd = [self.python, str(SCRIPT), *args, "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=self.timeout,
                              check=False)
        if proc.returncode != 0 or not out.is_file():
            tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-4:])
            raise PeerError(f"Open3D peer {args[0]} failed (exit {proc.returncode}): {tail}")
        return json.loads(out.read_text())

    def tsdf(self, frames, name: str, voxel: float, trunc: float, max_depth: float, repeats: int,
             threads: int | None = None) -> dict:
        """ScalableTSDFVolume over ``frames`` (a DepthFrames, written once per ``name``);
        ``threads`` sets OMP_NUM_THREADS (None: Open3D's default)."""
        npz = self.workdir / f"{name}-frames.npz"
        if not npz.is_file():
            write_depth_npz(npz, frames)
        tag = f"{name}-{voxel * 100:g}cm-{threads or 'default'}"
        return self._run(["tsdf", "--inputs", str(npz), "--voxel", str(voxel), "--trunc",
                          str(trunc), "--max-depth", str(max_depth), "--repeats", str(repeats),
                          "--mesh", str(self.workdir / f"open3d-{tag}.ply")], threads)

    def grouping(self, points: np.ndarray, normals: np.ndarray, name: str, repeats: int,
                 distance: float, iterations: int, min_inliers: int, max_planes: int,
                 seed: int = 0) -> tuple[dict, dict[str, np.ndarray]]:
        """The segment_plane loop and detect_planar_patches on one point set: report, labels."""
        npz = write_points_npz(self.workdir / f"{name}-points.npz", points, normals)
        labels = self.workdir / f"{name}-labels.npz"
        report = self._run(["grouping", "--inputs", str(npz), "--labels", str(labels),
                            "--repeats", str(repeats), "--distance", str(distance),
                            "--iterations", str(iterations), "--min-inliers", str(min_inliers),
                            "--max-planes", str(max_planes), "--seed", str(seed)])
        return report, read_labels_npz(labels)
