"""The one capture model every reader produces.

Conventions, converted once in each reader and nowhere else:
- poses are camera-to-world 4x4 rigid transforms in metres;
- camera axes are OpenCV's: x right, y down, z forward (the viewing direction);
- intrinsics ``K`` are 3x3 pinhole matrices in pixels for the image they belong to, with the
  pixel centre convention of OpenCV (the centre of the top-left pixel is (0, 0));
- depth images store ``depth_scale`` metres per unit; values in ``depth_invalid`` mean no depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import CaptureError


@dataclass(frozen=True)
class Frame:
    """One posed image of a capture."""

    name: str
    color_path: Path
    K: np.ndarray  # 3x3 intrinsics of the colour image
    cam_to_world: np.ndarray  # 4x4, OpenCV camera axes
    color_size: tuple[int, int]  # (width, height)
    depth_path: Path | None = None
    depth_K: np.ndarray | None = None  # 3x3 intrinsics of the depth image
    depth_size: tuple[int, int] | None = None  # (width, height)
    # Per-pixel confidence of the depth image (same pixels), raw values of
    # ``Capture.confidence_levels``; None where the format has none.
    confidence_path: Path | None = None


@dataclass
class Capture:
    """A posed image sequence, in capture order."""

    root: Path
    format: str
    frames: list[Frame]
    depth_scale: float = 0.001
    depth_invalid: tuple[int, ...] = (0, 65535)
    metadata: dict = field(default_factory=dict)
    # Raw confidence values that mean ARKit's levels low, medium, high (ARKit, Record3D:
    # 0, 1, 2); a pixel's level is the highest whose value it reaches.
    confidence_levels: tuple[int, int, int] = (0, 1, 2)

    @property
    def has_depth(self) -> bool:
        return bool(self.frames) and all(f.depth_path is not None for f in self.frames)

    def poses(self) -> np.ndarray:
        """(N, 4, 4) camera-to-world matrices."""
        return (np.stack([f.cam_to_world for f in self.frames]) if self.frames
                else np.zeros((0, 4, 4)))

    def scaled(self, scale: float) -> "Capture":
        """The same capture with world units multiplied by ``scale`` (e.g. COLMAP units to
        metres): camera positions and depth values scale, rotations and intrinsics do not."""
        if scale == 1.0:
            return self
        if not (np.isfinite(scale) and scale > 0):
            raise CaptureError(f"scale must be a positive number, got {scale}")
        frames = []
        for f in self.frames:
            pose = f.cam_to_world.copy()
            pose[:3, 3] *= scale
            frames.append(replace(f, cam_to_world=pose))
        return replace(self, frames=frames, depth_scale=self.depth_scale * scale,
                       metadata={**self.metadata, "scale_applied": scale})

    def subset(self, indices: list[int]) -> "Capture":
        return replace(self, frames=[self.frames[i] for i in indices])

    @property
    def origin_offset(self) -> np.ndarray:
        """(3,) float64 metres subtracted from every camera position by :meth:`recentred`
        (zeros when the poses were not moved); the outputs add it back."""
        return np.asarray(self.metadata.get("origin_offset", (0.0, 0.0, 0.0)), np.float64)

    def recentred(self, offset: np.ndarray | None = None) -> "Capture":
        """The capture with ``offset`` (default :func:`origin_offset` of its cameras) subtracted
        from every camera position, in float64, so that the float32 stages (fusion, the MLP's
        encoding, textures) work near the origin; the offset and a warning go in ``metadata``."""
        positions = self.poses()[:, :3, 3]
        offset = origin_offset(positions) if offset is None else np.asarray(offset, np.float64)
        if not offset.any():
            return self
        frames = []
        for f in self.frames:
            pose = f.cam_to_world.astype(np.float64)  # a copy
            pose[:3, 3] -= offset
            frames.append(replace(f, cam_to_world=pose))
        far = float(np.abs(positions).max()) if len(positions) else 0.0
        warning = (f"the cameras lie up to {far:.0f} m from the origin, too far for float32 "
                   f"fusion: poses re-centred by {offset.tolist()} m (float64) before "
                   "reconstruction; every output is in the capture's own frame")
        return replace(self, frames=frames, metadata={
            **self.metadata, "origin_offset": offset.tolist(),
            "warnings": [*self.metadata.get("warnings", []), warning]})


FAR_FROM_ORIGIN = 1000.0  # metres: float32 keeps 0.06 mm here, 6 cm at a million metres
OFFSET_STEP = 1000.0  # metres: offsets are whole multiples, so they print and compare exactly


def origin_offset(positions: np.ndarray) -> np.ndarray:
    """The offset to re-centre cameras at ``positions`` (N, 3) by: zeros when every coordinate
    is within FAR_FROM_ORIGIN, else their median rounded to OFFSET_STEP per axis (float64)."""
    positions = np.asarray(positions, np.float64).reshape(-1, 3)
    if len(positions) == 0 or np.abs(positions).max() < FAR_FROM_ORIGIN:
        return np.zeros(3)
    return np.round(np.median(positions, axis=0) / OFFSET_STEP) * OFFSET_STEP + 0.0


def validate_pose(pose: np.ndarray, where: str, tol: float = 1e-3) -> np.ndarray:
    """Check that ``pose`` is a finite 4x4 rigid transform; return it as float64.

    ``where`` names the file or frame for the error message.
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise CaptureError(f"{where}: pose must be a 4x4 matrix, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise CaptureError(f"{where}: pose contains non-finite values (NaN or inf)")
    R = pose[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: refused below, quietly
        bad = np.abs(R.T @ R - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1.0) > tol
    if bad:
        raise CaptureError(
            f"{where}: pose is not a rigid transform (rotation part is not orthonormal)")
    if np.abs(pose[3] - [0, 0, 0, 1]).max() > tol:
        raise CaptureError(f"{where}: pose's last row must be [0 0 0 1], got {pose[3].tolist()}")
    return pose


def validate_intrinsics(K: np.ndarray, size: tuple[int, int], where: str) -> np.ndarray:
    """Check that ``K`` is a plausible pinhole matrix for an image of ``size`` (w, h)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CaptureError(f"{where}: intrinsics must be a finite 3x3 matrix")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = size
    if fx <= 0 or fy <= 0:
        raise CaptureError(f"{where}: focal lengths must be positive, got fx={fx}, fy={fy}")
    if not (0 < cx < w and 0 < cy < h):
        raise CaptureError(
            f"{where}: principal point ({cx:.1f}, {cy:.1f}) lies outside the {w}x{h} image; "
            "are the intrinsics for another resolution?"
        )
    return K


def inverse_intrinsics(K: np.ndarray) -> np.ndarray:
    """Inverse of pinhole matrices ``K`` (..., 3, 3) (upper triangular, skew allowed), in closed
    form: LAPACK's general inverse costs milliseconds per 3x3 on a busy machine (its thread pool
    wakes up), which showed in the TSDF's per-frame work."""
    K = np.asarray(K, dtype=np.float64)
    fx, fy, s = K[..., 0, 0], K[..., 1, 1], K[..., 0, 1]
    cx, cy = K[..., 0, 2], K[..., 1, 2]
    inv = np.zeros(K.shape)
    inv[..., 0, 0] = 1.0 / fx
    inv[..., 0, 1] = -s / (fx * fy)
    inv[..., 0, 2] = (s * cy - cx * fy) / (fx * fy)
    inv[..., 1, 1] = 1.0 / fy
    inv[..., 1, 2] = -cy / fy
    inv[..., 2, 2] = 1.0
    return inv


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]
                     ) -> np.ndarray:
    """Intrinsics of the same camera for an image resized from ``from_size`` to ``to_size``
    (w, h)."""
    sx = to_size[0] / from_size[0]
    sy = to_size[1] / from_size[1]
    S = np.diag([sx, sy, 1.0])
    K2 = S @ K
    # OpenCV pixel centres: a pixel centre at u maps to (u + 0.5) * s - 0.5.
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2
