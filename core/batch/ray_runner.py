"""Running a batch's jobs as Ray tasks: one task per capture, one worker subprocess per task.

Each task declares ``num_cpus`` (the worker's threads) and ``memory`` (the job's estimate, at most
the cluster's whole memory resource so that no task waits forever), and runs the same
:func:`core.batch.job.run_job` as the local pool, so timeouts, crashes and cancels behave alike.
``--ray auto`` joins the cluster this machine belongs to (``ray start``, ``RAY_ADDRESS``) and
otherwise starts a local Ray for the batch; ``--ray ADDRESS`` joins that cluster, shipping the
``core`` package to its workers. Captures and result folders must be on storage every node sees
under the same paths. Ray is optional: :func:`ray_available` says whether it can be imported.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import time
from typing import Callable

from .job import Outcome, repo_root
from .local import NOT_STARTED, not_run
from .plan import Job
from .progress import BatchProgress

CANCEL_WAIT_SECONDS = 30.0


def ray_available() -> bool:
    return importlib.util.find_spec("ray") is not None


def connect(address: str, cpus: int | None = None) -> bool:
    """``ray.init`` on a cluster (True) or a local instance started for the batch (False)."""
    import ray

    env = {"env_vars": {"PYTHONPATH": str(repo_root())}}
    quiet = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    if address == "auto":
        try:
            ray.init(address="auto", runtime_env=_shipped(), log_to_driver=False)
            return True
        except ConnectionError:
            ray.init(num_cpus=cpus or os.cpu_count(), runtime_env=env, **quiet)
            return False
    ray.init(address=address, runtime_env=_shipped(), log_to_driver=False)
    return True


def _shipped() -> dict:
    """A runtime env that ships this checkout's ``core`` package to the cluster's workers."""
    return {"py_modules": [str(repo_root() / "core")],
            "excludes": ["__pycache__", "*.pyc"]}


def _task(job: Job, run: Callable[..., Outcome]) -> Outcome:
    return run(job, cancel=None, on_progress=None)


def run_ray(jobs: list[Job], run: Callable[..., Outcome], address: str, threads: int,
            progress: BatchProgress, on_row: Callable[[Outcome], None],
            cpus: int | None = None) -> bool:
    """Run ``jobs`` as Ray tasks; ``on_row`` gets each outcome as it comes. Returns whether the
    batch was interrupted. Leaves a cluster it joined running, and shuts down one it started."""
    import ray

    handler = signal.getsignal(signal.SIGTERM)
    joined = connect(address, cpus)
    signal.signal(signal.SIGTERM, handler)  # ray.init installs its own, which just dies
    try:
        capacity = int(ray.cluster_resources().get("memory", 0)) or None
        remote = ray.remote(_task)
        progress.running_label = "running or queued"
        refs = {}
        for job in jobs:
            memory = max(1, min(job.estimate, capacity) if capacity else job.estimate)
            ref = remote.options(num_cpus=threads, memory=memory, max_retries=0).remote(job, run)
            refs[ref] = job
            progress.started(job.name)
        return _collect(refs, progress, on_row)
    finally:
        if not joined:
            ray.shutdown()


def _collect(refs: dict, progress: BatchProgress, on_row) -> bool:
    import ray

    try:
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            for ref in ready:
                on_row(_outcome(ref, refs.pop(ref)))
            progress.show()
        return False
    except KeyboardInterrupt:
        for ref in refs:  # KeyboardInterrupt inside each task: run_job stops its worker
            ray.cancel(ref, force=False)
        deadline = time.monotonic() + CANCEL_WAIT_SECONDS
        while refs and time.monotonic() < deadline:
            ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=1.0)
            for ref in ready:
                on_row(_outcome(ref, refs.pop(ref), cancelled=True))
        for job in refs.values():
            on_row(not_run(job, NOT_STARTED))
        return True


def _outcome(ref, job: Job, cancelled: bool = False) -> Outcome:
    import ray

    try:
        return ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return not_run(job, "cancelled: the batch was interrupted")
    except ray.exceptions.RayError as exc:
        why = "cancelled: the batch was interrupted" if cancelled else f"Ray task failed: {exc}"
        return not_run(job, why.splitlines()[0])
