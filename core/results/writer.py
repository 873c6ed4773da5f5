"""Writing a run's results so that the output folder never holds a half-written result."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path


class ResultWriter:
    """Stage files in a hidden folder inside ``out_dir``; move them into place on :meth:`commit`.

    Used as a context manager: on an exception nothing is moved and the staging folder is removed,
    so ``out_dir`` keeps whatever it held before. ``report.json`` is moved last, so its presence
    (and its ``complete`` flag) marks a finished result.
    """

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=self.out_dir))

    def path(self, name: str) -> Path:
        """Where to write ``name`` before commit."""
        return self.staging / name

    def write_json(self, name: str, obj: object) -> None:
        with open(self.path(name), "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=2, default=_json_default)

    def commit(self) -> None:
        names = sorted(p.name for p in self.staging.iterdir())
        names.sort(key=lambda n: n == "report.json")
        for name in names:
            os.replace(self.staging / name, self.out_dir / name)
        self.staging.rmdir()

    def abort(self) -> None:
        shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> "ResultWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or self.staging.exists():
            self.abort()


def _json_default(obj: object) -> object:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
