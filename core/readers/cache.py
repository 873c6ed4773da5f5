"""Files a reader derives from a capture: undistorted images and depth converted to TIFF.

Derived files go to a cache folder outside the capture, so that read-only captures work and a
user's capture folder is never written to:

- ``$AIRPLANES_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/airplanes``, else
  ``~/.cache/airplanes``;
- under it ``captures/<capture folder name>-<hash of its absolute path>/<kind>/``.

Each file's name carries a hash of its source's path, size and modification time and of the
parameters used, so a changed source or new parameters give a new file and a stale one is never
reused. Files are written to a temporary name and renamed, so an interrupted read leaves no
half-written file behind. Deleting the cache folder is always safe.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import cv2
import numpy as np

from ..errors import CaptureError
from ..imageio import read_image


def cache_root() -> Path:
    if os.environ.get("AIRPLANES_CACHE_DIR"):
        return Path(os.environ["AIRPLANES_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "airplanes"


def capture_cache(root: Path) -> Path:
    """The cache folder of the capture at ``root``."""
    root = Path(root).resolve()
    digest = hashlib.sha1(str(root).encode("utf-8")).hexdigest()[:10]
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", root.name) or "capture"
    return cache_root() / "captures" / f"{name}-{digest}"


def derived_path(cache: Path, kind: str, source: Path, suffix: str, params: str = "") -> Path:
    """Where the file derived from ``source`` with ``params`` lives in ``cache / kind``."""
    st = source.stat()
    key = f"{source.resolve()}|{st.st_size}|{st.st_mtime_ns}|{params}"
    digest = hashlib.sha1(key.encode("utf-8")).hexdigest()[:12]
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", source.name)
    return cache / kind / f"{stem}-{digest}{suffix}"


def write_image(path: Path, image: np.ndarray, params: list[int] | None = None) -> None:
    """Encode ``image`` by ``path``'s extension and write it atomically."""
    ok, data = cv2.imencode(path.suffix, image, params or [])
    if not ok:
        raise CaptureError(f"cannot encode a derived image for {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data.tobytes())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise CaptureError(f"cannot write the derived file {path} ({exc}); set "
                           "AIRPLANES_CACHE_DIR to a writable folder") from None


def float_depth_tiff(cache: Path, source: Path, decode, params: str = "") -> Path:
    """A float32 TIFF of the depth ``decode(source)`` gives, made once and cached.

    ``decode`` returns a 2-D array; non-finite and negative values become 0 (no depth).
    """
    out = derived_path(cache, "depth", source, ".tiff", params)
    if out.is_file():
        return out
    depth = np.asarray(decode(source), dtype=np.float32)
    if depth.ndim != 2:
        raise CaptureError(
            f"{source}: depth must be a single-channel image, got shape {depth.shape}")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0))
    write_image(out, depth)
    return out


_EXR_CONVERTER = """
import json, os, sys
import cv2, numpy as np
for src, dst in json.load(sys.stdin):
    d = cv2.imread(src, cv2.IMREAD_UNCHANGED)
    if d is None:
        print(src); sys.exit(3)
    d = d[..., 0] if d.ndim == 3 else d
    d = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
    ok, data = cv2.imencode('.tiff', d)
    open(dst + '.tmp', 'wb').write(data.tobytes())
    os.replace(dst + '.tmp', dst)
"""


def exr_depth_tiffs(cache: Path, sources: list[Path]) -> list[Path]:
    """Float32 TIFFs of single-channel (or first-channel) OpenEXR depth images, cached.

    OpenCV decodes EXR only when ``OPENCV_IO_ENABLE_OPENEXR`` was set before it was imported, so
    when this process cannot, one child process with that variable converts all the files.
    """
    import json
    import subprocess
    import sys

    outs = [derived_path(cache, "depth", s, ".tiff", "exr") for s in sources]
    todo = [(str(s), str(o)) for s, o in zip(sources, outs) if not o.is_file()]
    if not todo:
        return outs
    (cache / "depth").mkdir(parents=True, exist_ok=True)
    try:
        cv2.imdecode(np.fromfile(todo[0][0], dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        in_process = True
    except cv2.error:
        in_process = False
    if in_process:
        for src, dst in todo:
            float_depth_tiff(cache, Path(src), _decode_exr, "exr")
        return outs
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1")
    done = subprocess.run([sys.executable, "-c", _EXR_CONVERTER], input=json.dumps(todo),
                          capture_output=True, text=True, env=env)
    if done.returncode != 0:
        bad = done.stdout.strip() or (done.stderr.strip().splitlines() or ["?"])[-1]
        raise CaptureError(f"cannot decode the OpenEXR depth image {bad}")
    return outs


def _decode_exr(path: Path) -> np.ndarray:
    d = read_image(path, cv2.IMREAD_UNCHANGED, "depth image")
    return d[..., 0] if d.ndim == 3 else d
