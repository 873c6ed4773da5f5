"""Fixed benchmark splits and the on-disk cache of their generated scenes.

``val`` is for tuning, ``test`` for reporting; never tune on ``test``. ``val2`` / ``test2`` are
the same roles on rooms of the ``varied`` preset. Each scene is a seed and a
preset of ``python -m lab synth`` (lab/synth/presets.py), presets mixed so that any first N
scenes of a split already span several kinds of room. Scenes are generated on first use into
``<cache>/<split>/<seed>-<preset>[-noisy][-f<frames>][-x<hash of extra generator args>]`` where
``<cache>`` is ``--cache DIR``, else ``$AIRPLANES_CACHE``, else ``synth/`` in the product's cache
folder (core/readers/cache.py: ``$AIRPLANES_CACHE_DIR``, ``$XDG_CACHE_HOME/airplanes`` or
``~/.cache/airplanes``). The cache lives outside git and is never committed; deleting it is safe.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class SceneSpec:
    seed: int
    preset: str

    @property
    def name(self) -> str:
        return f"{self.seed}-{self.preset}"


_CYCLE = ("simple", "living", "office", "bedroom", "lshape")


def _split(first_seed: int, n: int) -> list[SceneSpec]:
    return [SceneSpec(first_seed + i, _CYCLE[i % len(_CYCLE)]) for i in range(n)]


SPLITS: dict[str, list[SceneSpec]] = {
    "val": _split(1000, 12),
    "test": _split(2000, 12),
    # rooms from the wider ``varied`` generator (lab/synth/varied.py): does a choice made on
    # ``val`` carry over to rooms it was not made on? ``val2`` to check, ``test2`` to report
    "val2": [SceneSpec(3000 + i, "varied") for i in range(6)],
    "test2": [SceneSpec(4000 + i, "varied") for i in range(6)],
}


def default_cache() -> Path:
    if os.environ.get("AIRPLANES_CACHE"):
        return Path(os.environ["AIRPLANES_CACHE"]).expanduser()
    from core.readers.cache import cache_root

    return cache_root() / "synth"


def scene_dir(cache: Path, split: str, spec: SceneSpec, noisy: bool, frames: int | None,
              synth_args: list[str]) -> Path:
    name = spec.name + ("-noisy" if noisy else "") + (f"-f{frames}" if frames else "")
    if synth_args:
        name += "-x" + hashlib.sha1("\0".join(synth_args).encode()).hexdigest()[:8]
    return Path(cache) / split / name


def synth_command(out: Path, spec: SceneSpec, noisy: bool, frames: int | None,
                  synth_args: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "lab", "synth", str(out), "--seed", str(spec.seed),
           "--preset", spec.preset]
    if noisy:
        cmd.append("--depth-noise")
    if frames:
        cmd += ["--frames", str(frames)]
    return cmd + list(synth_args)


def is_scene(path: Path) -> bool:
    return ((path / "camera-intrinsics.txt").is_file()
            and (path / "gt" / "planes_mesh.ply").is_file())


class SceneGenerationError(RuntimeError):
    pass


def ensure_scene(cache: Path, split: str, spec: SceneSpec, noisy: bool = False,
                 frames: int | None = None, synth_args: list[str] = (), log=None) -> Path:
    """The scene's folder, generated first if the cache does not hold it yet.

    The generator writes into a temporary sibling that is renamed into place only when it succeeded,
    so an interrupted run never leaves a half scene that a later run would take for a cached one.
    """
    synth_args = list(synth_args)
    final = scene_dir(cache, split, spec, noisy, frames, synth_args)
    if is_scene(final):
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    partial = final.with_name(f".{final.name}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    cmd = synth_command(partial, spec, noisy, frames, synth_args)
    if log:
        log(f"generating {split}/{final.name}")
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or not is_scene(partial):
        shutil.rmtree(partial, ignore_errors=True)
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-5:]
        raise SceneGenerationError(f"generating {final.name} failed (exit {proc.returncode}): "
                                   + " | ".join(tail))
    if is_scene(final):  # another run generated it meanwhile and may be reading it: keep that one
        shutil.rmtree(partial, ignore_errors=True)
        return final
    if final.exists():  # a stale, incomplete folder from elsewhere
        shutil.rmtree(final)
    os.replace(partial, final)
    return final
