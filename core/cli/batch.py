"""``python -m core batch CAPTURE... | --list FILE | --glob PATTERN --out DIR [options]``.

Reconstructs every capture into ``DIR/<name>/``, each in its own worker subprocess (``python -m
core reconstruct``, with every reconstruct option this command takes), as many at once as the
workers and the memory budget allow, on this machine or as Ray tasks (``--ray``). A capture whose
result is complete with the same parameters is skipped (``--force`` redoes it). Writes
``DIR/batch.json`` and ``DIR/batch.md``; with ``--blend`` (and ``--png``) also ``DIR/<name>.blend``
through tools/headless.py. Exit codes: 0 all done or skipped, 1 some failed, 2 bad command line,
130 interrupted (the running workers are stopped; their results are not half-written).
"""

from __future__ import annotations

import argparse
import functools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..batch.job import Outcome, repo_root, result_summary, run_job
from ..batch.local import Runner, run_local
from ..batch.plan import Job, gather_captures, plan_jobs
from ..batch.progress import BatchProgress
from ..batch.ray_runner import ray_available, run_ray
from ..batch.summary import write_summary
from ..config import ReconstructionConfig
from ..errors import AirPlanesError
from ..runtime import GiB
from .reconstruct import add_config_arguments, config_from_args


class Interrupted(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C: stop the running workers, then exit 130."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m core batch",
                                description="Reconstruct planes from many captures.")
    p.add_argument("captures", nargs="*", help="capture folders or files")
    p.add_argument("--list", dest="list_file", metavar="FILE",
                   help="a text file of captures, one a line (# comments)")
    p.add_argument("--glob", metavar="PATTERN", help="captures matching this pattern (** ok)")
    p.add_argument("--out", required=True, help="batch folder: DIR/<name>/ per capture")
    b = p.add_argument_group("batch")
    b.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="at most this many workers at once (default: the CPU count)")
    b.add_argument("--threads", type=int, metavar="N",
                   help="CPU threads per worker (default: CPU count / workers, at least 1)")
    b.add_argument("--batch-memory", type=float, metavar="GIB",
                   help="memory the running workers' estimates may add up to (default: 80%% "
                        "of the available memory)")
    b.add_argument("--timeout", type=float, metavar="S",
                   help="a capture still running after this many seconds fails")
    b.add_argument("--force", action="store_true", help="redo captures already complete")
    b.add_argument("--ray", metavar="auto|ADDRESS",
                   help="run each capture as a Ray task: auto joins this machine's cluster or "
                        "starts a local Ray; ADDRESS joins that cluster (without Ray installed: "
                        "the local pool)")
    b.add_argument("--blend", action="store_true",
                   help="also write DIR/<name>.blend per capture (tools/headless.py)")
    b.add_argument("--png", action="store_true", help="with --blend: also DIR/<name>.png")
    b.add_argument("--worker-python", metavar="PATH",
                   help="interpreter of the workers (default: this one)")
    add_config_arguments(p)
    return p


def parse(argv: list[str]) -> tuple[argparse.Namespace, ReconstructionConfig]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.follow:
        parser.error("--follow waits for frames of one capture: not in a batch")
    if args.online and args.method != "airplanes":
        parser.error("--online needs --method airplanes")
    if args.workers < 1 or (args.threads is not None and args.threads < 1):
        parser.error("--workers and --threads must be at least 1")
    if (args.timeout is not None and args.timeout <= 0) or (
            args.batch_memory is not None and args.batch_memory <= 0):
        parser.error("--timeout and --batch-memory must be above 0")
    if args.png and not args.blend:
        parser.error("--png renders the .blend of --blend: give both")
    try:
        return args, config_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))


def available_memory() -> int:
    """MemAvailable from /proc/meminfo (8 GiB when it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 8 * GiB


def run_capture(job: Job, *, config_argv: list[str], timeout: float | None, threads: int,
                python: str | None, cancel=None, on_progress=None) -> Outcome:
    """One job as the pool and the Ray tasks run it (module level, so Ray can ship it)."""
    return run_job(job.capture, job.name, job.out, config_argv, timeout=timeout,
                   threads=threads, python=python, cancel=cancel, on_progress=on_progress,
                   estimate=job.estimate)


def main(argv: list[str]) -> int:
    args, config = parse(argv)
    out_dir = Path(args.out).expanduser().resolve()
    try:
        jobs = plan_jobs(gather_captures(args.captures, args.list_file, args.glob), out_dir,
                         config, force=args.force)
    except AirPlanesError as exc:
        print(f"python -m core batch: error: {exc}", file=sys.stderr)
        return 2
    workers = min(args.workers, max(1, sum(not j.skip for j in jobs)))
    threads = args.threads or max(1, (os.cpu_count() or 1) // workers)
    budget = int(args.batch_memory * GiB) if args.batch_memory else int(
        0.8 * available_memory())
    use_ray = bool(args.ray) and ray_available()
    if args.ray and not use_ray:
        print("python -m core batch: Ray is not installed: running on the local pool",
              file=sys.stderr)
    info = {"out": str(out_dir), "runner": "ray" if use_ray else "local",
            "workers": workers, "threads": threads, "memory_budget": budget,
            "worker_argv": config.to_argv()}
    return _run(jobs, args, config, info, use_ray, budget)


def _run(jobs: list[Job], args, config: ReconstructionConfig, info: dict, use_ray: bool,
         budget: int) -> int:
    out_dir = Path(info["out"])
    rows: dict[str, Outcome] = {}
    progress = BatchProgress(len(jobs), info["workers"])
    t0 = time.monotonic()

    def on_row(row: Outcome) -> None:
        rows[row.name] = row
        progress.finished(row)
        info["seconds"] = round(time.monotonic() - t0, 3)
        write_summary(out_dir, [rows[j.name] for j in jobs if j.name in rows], info)

    for job in jobs:
        if job.skip:
            on_row(Outcome(str(job.capture), job.name, str(job.out), "skipped",
                           *result_summary(job.out)))
    todo = [j for j in jobs if not j.skip]
    run = functools.partial(run_capture, config_argv=config.to_argv(), timeout=args.timeout,
                            threads=info["threads"], python=args.worker_python)
    previous = signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        if use_ray:
            interrupted = run_ray(todo, run, args.ray, info["threads"], progress, on_row)
        else:
            interrupted = run_local(todo, Runner(run), info["workers"], budget, progress,
                                    on_row)
    finally:
        signal.signal(signal.SIGTERM, previous)
        progress.close()
    if args.blend and not interrupted:
        _blend(out_dir, [rows[j.name] for j in jobs], args.png)
    info["seconds"] = round(time.monotonic() - t0, 3)
    write_summary(out_dir, [rows[j.name] for j in jobs if j.name in rows], info)
    if interrupted:
        return 130
    return 1 if any(r.status == "failed" for r in rows.values()) else 0


def _raise_interrupted(signum, frame):
    raise Interrupted()


def _blend(out_dir: Path, rows: list[Outcome], png: bool) -> None:
    """One .blend (and PNG) per finished capture, through tools/headless.py on the batch
    folder; a capture whose .blend fails is marked failed with the message."""
    script = repo_root() / "tools" / "headless.py"
    have = [r for r in rows if r.status in ("done", "skipped")]
    if not have:
        return
    if not script.is_file():
        for r in have:
            r.status, r.error = "failed", f"--blend needs {script} (run from a checkout)"
        return
    cmd = [sys.executable, str(script), str(out_dir), "--blend-dir", str(out_dir)]
    proc = subprocess.run(cmd + (["--png-dir", str(out_dir)] if png else []), cwd=repo_root(),
                          capture_output=True, text=True, check=False)
    for r in have:
        if not (out_dir / f"{r.name}.blend").is_file():
            r.status = "failed"
            r.error = _blend_error(proc, r.name)


def _blend_error(proc: subprocess.CompletedProcess, name: str) -> str:
    prefix = f"AirPlanes: failed: {name}: "
    for line in proc.stderr.splitlines():
        if line.startswith(prefix):
            return ".blend: " + line[len(prefix):]
    tail = (proc.stderr.strip().splitlines() or [f"exit status {proc.returncode}"])[-1]
    return f".blend not written: {tail}"
