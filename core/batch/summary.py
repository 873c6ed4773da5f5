"""``DIR/batch.json`` and ``DIR/batch.md``: one row per capture, written atomically.

Both are rewritten after every finished capture (a temporary file renamed into place), so an
interrupted batch still leaves a true summary of what it finished.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from .job import Outcome
from .plan import BatchError


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_summary(out_dir: Path, rows: list[Outcome], info: dict) -> None:
    """batch.json (``{"captures": [...], **info}``) and batch.md (the same as a table)."""
    data = {"captures": [r.to_dict() for r in rows], **info}
    write_atomic(out_dir / "batch.json", json.dumps(data, indent=2) + "\n")
    write_atomic(out_dir / "batch.md", markdown(rows, info))


def markdown(rows: list[Outcome], info: dict) -> str:
    counts = {s: sum(r.status == s for r in rows) for s in ("done", "failed", "skipped")}
    lines = [f"# Batch: {len(rows)} captures", "",
             f"{counts['done']} done, {counts['failed']} failed, {counts['skipped']} skipped; "
             f"runner {info.get('runner', '?')}, wall time {info.get('seconds', 0):.1f} s.", "",
             "| capture | status | planes | area (m2) | seconds | peak memory (MiB) | error |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append("| " + " | ".join([
            f"`{r.capture}`", r.status, _num(r.planes), _num(r.area, ".1f"),
            _num(r.seconds, ".1f"),
            _num(None if r.peak_memory is None else r.peak_memory / 2**20, ".0f"),
            _cell(r.error or "")]) + " |")
    return "\n".join(lines) + "\n"


def _num(value, fmt: str = "d") -> str:
    return "" if value is None else format(value, fmt)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def finished_results(batch_dir: Path) -> list[Path]:
    """The result folders of the captures a batch folder's batch.json lists as done or skipped,
    in its order."""
    path = Path(batch_dir) / "batch.json"
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))["captures"]
        return [Path(r["out"]) for r in rows if r.get("status") in ("done", "skipped")]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BatchError(f"{path}: not a batch summary ({exc})") from None
