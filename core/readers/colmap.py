"""COLMAP workspaces: a sparse model (text or binary), its images, and dense depth when present.

Found from the folder given, in this order:

1. a dense workspace (``image_undistorter`` output: ``sparse/`` + ``images/`` + ``stereo/``) at
   ``dense/0/``, ``dense/`` or the folder itself: its images are already undistorted and its
   depth maps ``stereo/depth_maps/<image name>.geometric.bin`` (``.photometric.bin`` when there
   are no geometric ones) become the capture's depth;
2. a sparse model at ``sparse/0/`` or ``sparse/`` with the images in ``images/``;
3. the folder itself being a model folder (``cameras`` + ``images`` files), with the images in
   ``images/`` beside it or one level further up.

Conventions converted: COLMAP stores world-to-camera ``qw qx qy qz tx ty tz`` (quaternion w
first); the pose here is its inverse. COLMAP's camera axes are OpenCV's already, but its pixel
coordinates put the centre of the top-left pixel at (0.5, 0.5), so ``cx_opencv = cx - 0.5``.

Cameras: PINHOLE, SIMPLE_PINHOLE as they are; SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV,
OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE (``f cx cy k`` / ``f cx cy k1 k2``: the
equidistant fisheye with one or two of OpenCV's four terms) are undistorted into the cache
(:mod:`core.readers.undistort`; fisheyes get a wider K that keeps their field of view) unless the
dense workspace's undistorted images are used; other models are refused, naming the model.

Scale: a COLMAP reconstruction has an arbitrary scale, and its depth maps share it, so
``metadata["metric"]`` is False and poses and depth are in model units (``depth_scale`` 1.0).
``points3D`` is read for a summary only (``metadata["points3d"]``: count, 1st/99th percentile
bounds, model units).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..capture import Capture, Frame, scale_intrinsics, validate_intrinsics, validate_pose
from ..errors import CaptureError
from .cache import capture_cache, float_depth_tiff
from .colmap_model import (
    Camera,
    find_model_file,
    is_model,
    read_cameras,
    read_depth_map,
    read_images,
    read_points_summary,
)
from .common import (
    HALF_PIXEL,
    check_size,
    contained,
    image_size,
    listing,
    natural_key,
    pinhole,
    quat_wxyz_to_matrix,
    rigid,
)
from .undistort import Distortion, Undistorter

LOOKS_FOR = ("a COLMAP workspace: sparse/0/ or sparse/ (cameras, images, points3D .txt|.bin) with "
             "images/, or a dense workspace (dense/0/: sparse/, images/, stereo/)")


def find_workspace(path: Path) -> tuple[Path, Path | None, Path | None] | None:
    """(model folder, images folder, stereo folder) of the workspace at ``path``, or None."""
    if not path.is_dir():
        return None
    for w in (path / "dense" / "0", path / "dense", path):
        if is_model(w / "sparse") and (w / "images").is_dir():
            return w / "sparse", w / "images", w / "stereo" if (w / "stereo").is_dir() else None
    for m in (path / "sparse" / "0", path / "sparse"):
        if is_model(m):
            return m, path / "images" if (path / "images").is_dir() else None, None
    if is_model(path):
        for images in (path.parent / "images", path.parent.parent / "images", path / "images"):
            if images.is_dir():
                stereo = path.parent / "stereo"
                return path, images, stereo if stereo.is_dir() else None
        return path, None, None
    return None


def looks_like(path: Path) -> bool:
    return find_workspace(path) is not None


def camera_intrinsics(cam: Camera, where: str) -> tuple[np.ndarray, Distortion | None]:
    """K in OpenCV's pixel convention and the lens distortion of a COLMAP camera."""
    p = cam.params
    m = cam.model
    if m in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "SIMPLE_RADIAL_FISHEYE",
             "RADIAL_FISHEYE"):
        fx = fy = p[0]
        cx, cy = p[1], p[2]
    elif m in ("PINHOLE", "OPENCV", "OPENCV_FISHEYE", "FULL_OPENCV"):
        fx, fy, cx, cy = p[:4]
    else:
        raise CaptureError(f"{where}: camera {cam.id} uses the {m} model, which is not supported "
                           "(PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV, "
                           "OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE are); undistort "
                           "with COLMAP's image_undistorter first")
    dist = {
        "SIMPLE_RADIAL": lambda: Distortion("opencv", (p[3], 0.0, 0.0, 0.0)),
        "RADIAL": lambda: Distortion("opencv", (p[3], p[4], 0.0, 0.0)),
        "OPENCV": lambda: Distortion("opencv", tuple(p[4:8])),
        "FULL_OPENCV": lambda: Distortion("opencv", tuple(p[4:12])),
        "OPENCV_FISHEYE": lambda: Distortion("fisheye", tuple(p[4:8])),
        # COLMAP's fisheye models: OpenCV's equidistant one with fewer terms.
        "SIMPLE_RADIAL_FISHEYE": lambda: Distortion("fisheye", (p[3], 0.0, 0.0, 0.0)),
        "RADIAL_FISHEYE": lambda: Distortion("fisheye", (p[3], p[4], 0.0, 0.0)),
    }.get(m, lambda: None)()
    K = pinhole(fx, fy, cx - HALF_PIXEL, cy - HALF_PIXEL)
    K = validate_intrinsics(K, (cam.width, cam.height), f"{where} (camera {cam.id})")
    return K, None if dist is None or dist.is_identity else dist


def _depth_maps(stereo: Path | None, names: list[str]) -> tuple[dict[str, Path], str | None]:
    if stereo is None or not (stereo / "depth_maps").is_dir():
        return {}, None
    for kind in ("geometric", "photometric"):
        found = {n: stereo / "depth_maps" / f"{n}.{kind}.bin" for n in names}
        found = {n: p for n, p in found.items() if p.is_file()}
        if found:
            return found, kind
    return {}, None


def _frame_name(image_name: str) -> str:
    return Path(image_name).with_suffix("").as_posix()


def read(path: Path) -> Capture:
    found = find_workspace(path)
    if found is None:
        raise CaptureError(f"{path}: no COLMAP model found; looked for {LOOKS_FOR}")
    model, images_dir, stereo = found
    if images_dir is None:
        raise CaptureError(f"{model}: found a COLMAP model but no images/ folder beside it")
    cameras_file = find_model_file(model, "cameras")
    images_file = find_model_file(model, "images")
    cameras = read_cameras(cameras_file)
    images = sorted(read_images(images_file).values(), key=lambda im: natural_key(im.name))
    if not images:
        raise CaptureError(f"{images_file}: no registered images")
    points = read_points_summary(find_model_file(model, "points3D"))

    depth_files, depth_kind = _depth_maps(stereo, [im.name for im in images])
    warnings = ["COLMAP's scale is arbitrary: poses (and depth) are in model units, not metres"]
    skipped = []
    if depth_files and len(depth_files) < len(images):
        skipped = [_frame_name(im.name) for im in images if im.name not in depth_files]
        warnings.append(f"skipped {len(skipped)} of {len(images)} images without a {depth_kind} "
                        f"depth map: {listing(skipped)}")
        images = [im for im in images if im.name in depth_files]

    cache = capture_cache(path)
    undistorter = Undistorter(cache)
    intrinsics: dict[int, tuple] = {}
    frames, distortions = [], set()
    for im in images:
        if im.camera_id not in cameras:
            raise CaptureError(f"{images_file}: image {im.name} refers to camera {im.camera_id}, "
                               f"which {cameras_file} does not have")
        cam = cameras[im.camera_id]
        if cam.id not in intrinsics:
            intrinsics[cam.id] = camera_intrinsics(cam, str(cameras_file))
        K, dist = intrinsics[cam.id]
        color_path = contained(images_dir, images_dir / im.name, str(images_file))
        if not color_path.is_file():
            raise CaptureError(f"{images_file}: image {im.name} is missing: {color_path}")
        size = (cam.width, cam.height)
        check_size(color_path, size)
        R = quat_wxyz_to_matrix(im.qvec)  # world-to-camera
        pose = validate_pose(rigid(R.T, -R.T @ np.asarray(im.tvec)), f"{images_file} ({im.name})")
        depth_path = depth_K = depth_size = None
        if depth_files:
            depth_path = float_depth_tiff(cache, depth_files[im.name], read_depth_map)
            depth_size = image_size(depth_path)
            depth_K = scale_intrinsics(K, size, depth_size)
        frame = Frame(name=_frame_name(im.name), color_path=color_path,
                      K=K, cam_to_world=pose, color_size=size, depth_path=depth_path,
                      depth_K=depth_K, depth_size=depth_size)
        if dist is not None:
            distortions.add(f"{cam.model} {dist.describe()}")
            frame = undistorter.frame(frame, dist)
        frames.append(frame)

    metadata: dict = {"metric": False, "warnings": warnings, "skipped_frames": skipped,
                      "model": str(model), "images": str(images_dir),
                      "camera_models": sorted({cameras[im.camera_id].model for im in images})}
    if depth_kind:
        metadata["depth_source"] = f"stereo/depth_maps/*.{depth_kind}.bin"
    if points is not None:
        metadata["points3d"] = {"count": points.count, "bounds": points.bounds}
    if distortions:
        metadata["undistorted"] = {"distortion": sorted(distortions), "cache": str(cache)}
    return Capture(root=path, format="colmap", frames=frames, depth_scale=1.0, depth_invalid=(0,),
                   metadata=metadata)
