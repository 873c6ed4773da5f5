"""Writing a run's result folder so that it only ever holds a whole result: the old or the new.

A result is staged as a complete folder beside the output folder (``.NAME.staging-*`` in its
parent) and committed with one atomic directory exchange (Linux ``renameat2``, macOS
``renamex_np``; elsewhere two renames that the next run repairs). Entries of the output folder
that are not result files (a user's notes, the online mode's ``partials/``) are moved into the
staged folder first, so they stay in the folder. The staged folder lists its files in
``MANIFEST``; the previous result's manifest says which old entries were result files.

A run holds an exclusive lock on ``.NAME.lock`` in the parent for as long as it writes, so a
second run into the same folder is refused, and a killed run's leftovers are repaired by the next
run (:func:`recover`): its staged folder removed, entries it had moved put back.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

from ..errors import OutputError

MANIFEST = ".airplanes-result.json"
RESULT_FILES = ("planar_mesh.ply", "mesh.ply", "planes.json", "report.json")  # before manifests
CHECKPOINT_ENV = "AIRPLANES_TEST_STOP_AT"  # tests: stop (SIGSTOP) at a commit step, to be killed


def _checkpoint(step: str) -> None:
    """Let the fault-injection test kill the process at ``step`` of the commit (tests only)."""
    if os.environ.get(CHECKPOINT_ENV) == step and hasattr(signal, "SIGSTOP"):
        print(f"checkpoint {step}", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGSTOP)


def _hidden(out_dir: Path, kind: str) -> str:
    return f".{out_dir.name}.{kind}"


class OutputLock:
    """An exclusive lock on ``PARENT/.NAME.lock`` for one output folder; a second holder is
    refused with :class:`OutputError`. The operating system drops it when the process dies."""

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = _output_path(out_dir)
        self.path = self.out_dir.parent / _hidden(self.out_dir, "lock")
        self._fd: int | None = None

    def __enter__(self) -> "OutputLock":
        _make_parent(self.out_dir)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"{self.out_dir}: cannot create the lock file {self.path} "
                              f"({exc.strerror}); choose a folder you can write to") from None
        if not _try_lock(fd):
            holder = _read_pid(fd)
            os.close(fd)
            raise OutputError(f"{self.out_dir}: another run (pid {holder}) is writing this "
                              "result folder; wait for it to finish or choose another --out")
        try:  # who holds it, for the message a second run prints
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, str(os.getpid()).encode("ascii"))
        except OSError:
            pass
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the lock
            self._fd = None


def _read_pid(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 32).decode("ascii", "replace").strip() or "?"
    except OSError:  # Windows: the holder's locked byte cannot be read
        return "?"


def _try_lock(fd: int) -> bool:
    try:
        import fcntl
    except ImportError:  # Windows
        import msvcrt

        try:
            os.lseek(fd, 0, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False


class ResultWriter:
    """Stage a result beside ``out_dir``; :meth:`commit` puts it in place as a whole.

    Used as a context manager: on an exception nothing is committed and the staged folder is
    removed, so ``out_dir`` keeps whatever it held before. ``lock=False`` when the caller already
    holds :class:`OutputLock` for a folder that contains this one (the online partials).
    """

    def __init__(self, out_dir: str | os.PathLike, lock: bool = True):
        self.out_dir = _output_path(out_dir)
        check_output_folder(self.out_dir)
        _make_parent(self.out_dir)
        self._lock = OutputLock(self.out_dir).__enter__() if lock else None
        try:
            recover(self.out_dir)
            self.staging = Path(tempfile.mkdtemp(prefix=_hidden(self.out_dir, "staging-"),
                                                 dir=self.out_dir.parent))
            os.chmod(self.staging, 0o777 & ~_umask())  # as mkdir would, not mkdtemp's 0700
        except OSError as exc:
            self._release()
            raise OutputError(f"{self.out_dir}: cannot write the result folder ({exc.strerror}: "
                              f"{exc.filename}); choose a folder you can write to") from None
        except BaseException:
            self._release()
            raise

    def path(self, name: str) -> Path:
        """Where to write ``name`` before commit."""
        return self.staging / name

    def write_json(self, name: str, obj: object) -> None:
        with open(self.path(name), "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=2, default=_json_default)

    def commit(self) -> None:
        """Put the staged result in place: after any kill the folder holds the old result or the
        new one, never a mix."""
        names = sorted(p.name for p in self.staging.iterdir())
        _write_manifest(self.staging, names)
        _checkpoint("staged")
        if self.out_dir.is_dir():
            keep = _foreign_entries(self.out_dir, set(names))
            for i, name in enumerate(keep):
                os.rename(self.out_dir / name, self.staging / name)
                if i == 0:
                    _checkpoint("carried")
            _checkpoint("exchange")
            old = _exchange_or_replace(self.staging, self.out_dir)
            _checkpoint("exchanged")
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(self.staging, self.out_dir)
        _fsync_dir(self.out_dir.parent)
        self.staging = None
        self._release()

    def abort(self) -> None:
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        self._release()

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.__exit__(None, None, None)
            self._lock = None

    def __enter__(self) -> "ResultWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.abort()
        if isinstance(exc, OSError) and self._writing(exc):
            raise OutputError(f"{self.out_dir}: writing the result failed: "
                              f"{os_error_text(exc)}") from None

    def _writing(self, exc: OSError) -> bool:
        """Whether ``exc`` came from writing this result (not from reading the capture)."""
        if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
            return True
        name = str(exc.filename or "")
        return name.startswith(str(self.out_dir.parent / _hidden(self.out_dir, ""))) or \
            name.startswith(str(self.out_dir))


def os_error_text(exc: OSError) -> str:
    """A short reason for an OSError, with advice for the ones a user fixes (full, read-only)."""
    where = f" ({exc.filename})" if exc.filename else ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk is full{where}; free some space or choose another --out"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"permission denied or read-only{where}; choose a folder you can write to"
    return f"{exc.strerror or exc}{where}"


def check_output_folder(out_dir: Path) -> None:
    """Refuse an output path that is a file, or a folder holding things but no earlier result
    (a result replaces the folder's result files, so it must not be someone's other folder);
    ``partials`` is the online mode's."""
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputError(f"--out {out_dir} is a file, not a folder; give a folder for the result")
    if out_dir.is_dir() and not _is_result(out_dir):
        try:
            others = sorted(e for e in os.listdir(out_dir)
                            if not e.startswith(".staging-") and e != "partials")
        except OSError as exc:
            raise OutputError(f"--out {out_dir}: cannot read the folder ({exc.strerror})") from None
        if others:
            raise OutputError(
                f"--out {out_dir} holds other files ({', '.join(others[:3])}"
                f"{', ...' if len(others) > 3 else ''}) and no AirPlanes result; choose an empty "
                "or a new folder")


def check_output_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Refuse an output file that cannot be written or would damage a result: a folder, a path
    under a file, or one of a result folder's own files (``--out RESULT/planes.json``)."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise OutputError(f"{flag} {path} is a folder; give a file name in it")
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{flag} {path}: {ancestor} is a file, not a folder")
    if path.parent.is_dir() and _is_result(path.parent):
        own = (_manifest_names(path.parent) or set()) | set(RESULT_FILES) | {MANIFEST}
        if path.name in own:
            raise OutputError(f"{flag} {path} is a file of the result in {path.parent}; writing "
                              "it would damage that result: choose another name")
    return path


def _is_result(folder: Path) -> bool:
    if (folder / MANIFEST).is_file():
        return True
    try:
        with open(folder / "report.json", encoding="utf-8") as fh:
            report = json.load(fh)
        return isinstance(report, dict) and "complete" in report
    except (OSError, ValueError, RecursionError):
        return False


def recover(out_dir: str | os.PathLike) -> list[str]:
    """Repair what a killed run left around ``out_dir`` (the caller holds its lock): restore the
    old folder if the run died between two renames, put entries it had moved back, remove its
    staged folders (and the old writer's ``.staging-*`` inside). Returns what was done."""
    out_dir = _output_path(out_dir)
    parent, done = out_dir.parent, []
    if not parent.is_dir():
        return done
    olds = sorted(parent.glob(_hidden(out_dir, "old-") + "*"))
    if olds and not out_dir.exists():
        os.rename(olds.pop(0), out_dir)
        done.append(f"restored {out_dir}")
    for stale in sorted(parent.glob(_hidden(out_dir, "staging-") + "*")) + olds:
        done += _restore_foreign(stale, out_dir)
        shutil.rmtree(stale, ignore_errors=True)
        done.append(f"removed {stale.name}")
    if out_dir.is_dir():
        for stale in out_dir.glob(".staging-*"):
            shutil.rmtree(stale, ignore_errors=True)
            done.append(f"removed {stale.name}")
    return done


def clean_after_kill(out_dir: str | os.PathLike) -> list[str]:
    """For a supervisor whose worker was killed (SIGKILL): :func:`recover` ``out_dir`` now, under
    its lock, rather than at the next run; nothing when another run holds the lock."""
    try:
        with OutputLock(out_dir):
            return recover(out_dir)
    except OutputError:
        return []


def _restore_foreign(stale: Path, out_dir: Path) -> list[str]:
    """Move entries a killed commit had carried into ``stale`` back into ``out_dir``."""
    listed = _manifest_names(stale)
    if listed is None or not out_dir.is_dir():
        return []
    moved = []
    for name in _foreign_entries(stale, listed):
        if not (out_dir / name).exists():
            os.rename(stale / name, out_dir / name)
            moved.append(f"put back {name}")
    return moved


def _foreign_entries(folder: Path, new_names: set[str]) -> list[str]:
    """Entries of ``folder`` that are not result files (of its own manifest or of the new
    result), so must be kept."""
    own = _manifest_names(folder)
    ours = set(new_names) | {MANIFEST} | (set(RESULT_FILES) if own is None else own)
    return sorted(e for e in os.listdir(folder) if e not in ours and not e.startswith(".staging-"))


def _manifest_names(folder: Path) -> set[str] | None:
    try:
        with open(folder / MANIFEST, encoding="utf-8") as fh:
            files = json.load(fh)["files"]
        return {str(name) for name in files}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _write_manifest(staging: Path, names: list[str]) -> None:
    files = {}
    for name in names:
        path = staging / name
        if path.is_file():
            with open(path, "rb") as fh:
                os.fsync(fh.fileno())
            files[name] = path.stat().st_size
    with open(staging / MANIFEST, "w", encoding="utf-8") as fh:
        json.dump({"files": files}, fh, indent=1)
        fh.flush()
        os.fsync(fh.fileno())
    _fsync_dir(staging)


def _exchange_or_replace(new: Path, out_dir: Path) -> Path:
    """Swap ``new`` and ``out_dir`` atomically; return where the old folder now is."""
    if _exchange(new, out_dir):
        return new
    old = Path(tempfile.mkdtemp(prefix=_hidden(out_dir, "old-"), dir=out_dir.parent))
    old.rmdir()
    os.rename(out_dir, old)  # a kill before the next rename: recover() restores the old folder
    _checkpoint("moved-old")
    os.rename(new, out_dir)
    return old


def _exchange(a: Path, b: Path) -> bool:
    """Atomically exchange two paths where the system can (Linux, macOS); False elsewhere."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if sys.platform.startswith("linux") and hasattr(libc, "renameat2"):
            rc = libc.renameat2(-100, os.fsencode(a), -100, os.fsencode(b), 2)  # RENAME_EXCHANGE
        elif sys.platform == "darwin" and hasattr(libc, "renamex_np"):
            rc = libc.renamex_np(os.fsencode(a), os.fsencode(b), 2)  # RENAME_SWAP
        else:
            return False
    except (OSError, AttributeError):
        return False
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False  # the file system cannot exchange: fall back to two renames
    raise OSError(err, os.strerror(err), str(b))


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _output_path(out_dir: str | os.PathLike) -> Path:
    path = Path(out_dir).expanduser().absolute()
    if path.name in ("", ".", "..") or path.is_symlink():
        path = path.resolve()
    path = path.parent.resolve() / path.name
    if not path.name:
        raise OutputError(f"--out {out_dir}: give a folder below the file system's root")
    return path


def _umask() -> int:
    mask = os.umask(0o22)
    os.umask(mask)
    return mask


def _make_parent(out_dir: Path) -> None:
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"--out {out_dir}: {out_dir.parent} is a file, not a folder") from None
    except OSError as exc:
        raise OutputError(f"--out {out_dir}: cannot create {out_dir.parent} "
                          f"({os_error_text(exc)})") from None


def _json_default(obj: object) -> object:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
