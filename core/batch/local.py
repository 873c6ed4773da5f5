"""Running a batch's jobs on this machine: worker subprocesses started as memory allows.

A job starts when fewer than ``workers`` run and the running jobs' estimates plus its own fit
the budget (a job larger than the whole budget runs alone). Threads only watch subprocesses, so
the GIL costs nothing. Ctrl-C or SIGTERM (raised as KeyboardInterrupt by the command) sets the
cancel event: every running worker's process group is stopped and jobs not yet started are
reported as not run.
"""

from __future__ import annotations

import threading
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Callable

from .job import Outcome
from .plan import Job
from .progress import BatchProgress

NOT_STARTED = "not started: the batch was interrupted"


@dataclass
class Runner:
    """How to run one job (shared by the local pool and the Ray tasks)."""

    run: Callable[..., Outcome]  # run(job, cancel=Event, on_progress=callable) -> Outcome
    cancel: threading.Event = field(default_factory=threading.Event)


def not_run(job: Job, why: str = NOT_STARTED) -> Outcome:
    return Outcome(str(job.capture), job.name, str(job.out), "failed",
                   estimated_memory=job.estimate, error=why)


def fits(job: Job, running: list[Job], workers: int, budget: int) -> bool:
    if len(running) >= workers:
        return False
    return not running or sum(j.estimate for j in running) + job.estimate <= budget


def run_local(jobs: list[Job], runner: Runner, workers: int, budget: int,
              progress: BatchProgress, on_row: Callable[[Outcome], None]) -> bool:
    """Run ``jobs`` (first fit in order); ``on_row`` gets each outcome as it comes. Returns
    whether the batch was interrupted."""
    pending, running = list(jobs), {}
    interrupted = False
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        try:
            while pending or running:
                _start_fitting(pending, running, pool, runner, workers, budget, progress)
                finished, _ = wait(list(running), timeout=0.5, return_when=FIRST_COMPLETED)
                for fut in finished:
                    running.pop(fut)
                    on_row(fut.result())
                progress.show()
        except KeyboardInterrupt:
            interrupted = True
            runner.cancel.set()
            for fut in list(running):
                on_row(_result_after_cancel(fut, running[fut]))
            for job in pending:
                on_row(not_run(job))
    return interrupted


def _start_fitting(pending: list[Job], running: dict[Future, Job], pool, runner: Runner,
                   workers: int, budget: int, progress: BatchProgress) -> None:
    for job in list(pending):
        if not fits(job, list(running.values()), workers, budget):
            continue
        pending.remove(job)
        progress.started(job.name)
        running[pool.submit(runner.run, job, cancel=runner.cancel,
                            on_progress=lambda line, n=job.name: progress.stage(n, line))] = job


def _result_after_cancel(fut: Future, job: Job) -> Outcome:
    """The outcome of a job whose worker is being stopped (waits for it; Ctrl-C again waits
    on, since leaving now would orphan the worker)."""
    while True:
        try:
            return fut.result()
        except KeyboardInterrupt:
            continue
        except Exception as exc:  # the watcher itself failed: still one row
            return not_run(job, f"internal error while stopping: {exc}")
