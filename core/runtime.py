"""Where the worker computes: the torch device, its CPU thread count, and the memory budget."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from typing import TypeVar

from .errors import MemoryBudgetError

GiB = 1 << 30
# Threads that decode and resize a capture's image files at once: OpenCV's decoders and resizes
# release the GIL, so two threads read about twice as fast on two cores (the same arrays).
READ_THREADS = 2

T = TypeVar("T")
R = TypeVar("R")


def resolve_device(name: str) -> str:
    """"cpu" or "cuda" for ``name`` ("auto": CUDA when torch sees one)."""
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise MemoryBudgetError("--device cuda was asked for but no CUDA device is available")
    return name


@contextmanager
def torch_threads(threads: int | None, device: object = "cpu") -> Iterator[None]:
    """Run with ``threads`` torch intra-op threads when computing on the CPU, restoring the
    setting afterwards; ``None`` (or a GPU device) leaves it alone. Small ops on a shared 2-core
    machine run several times faster on one thread than on two that wait for each other."""
    import torch

    on_cpu = getattr(device, "type", str(device).split(":")[0]) == "cpu"
    before = torch.get_num_threads()
    if not on_cpu or threads is None or before == int(threads):
        yield
        return
    torch.set_num_threads(max(1, int(threads)))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def map_threads(fn: Callable[[T], R], items: Iterable[T], threads: int = READ_THREADS
                ) -> Iterator[R]:
    """``map(fn, items)`` with up to ``threads`` calls at once, yielding in ``items``' order (the
    first failing item's exception is raised where a plain map would raise it); one thread or
    one item runs in the calling thread, with no pool."""
    items = list(items)
    if threads <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(min(threads, len(items))) as pool:
        yield from pool.map(fn, items)


class DeferredCall:
    """``fn()``, run now in a thread of its own when ``background``, else on the first
    :meth:`result`; ``fn`` None gives None. The result (or the exception) is the same either way:
    the thread only moves work onto a core that would otherwise wait."""

    def __init__(self, fn: Callable[[], R] | None, background: bool = True):
        self._fn, self._pool, self._future = fn, None, None
        if fn is not None and background:
            self._pool = ThreadPoolExecutor(1)
            self._future = self._pool.submit(fn)

    def result(self) -> R | None:
        """The call's result, waiting for its thread if it runs in one."""
        if self._fn is None:
            return None
        if self._future is None:
            return self._fn()
        try:
            return self._future.result()
        finally:
            self._pool.shutdown()

    def failed(self) -> bool:
        """Whether the call ran in its thread and has raised (without waiting for it)."""
        f = self._future
        return f is not None and f.done() and f.exception() is not None

    def wait(self) -> None:
        """Wait for the call's thread, dropping its result or exception (when the caller fails
        first: nothing outlives the run that started it)."""
        if self._future is not None:
            self._future.exception()
            self._pool.shutdown()


def default_memory_budget() -> int:
    """min(4 GiB, 50% of MemAvailable from /proc/meminfo); 4 GiB when that cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(min(4 * GiB, 0.5 * int(line.split()[1]) * 1024))
    except (OSError, ValueError, IndexError):
        pass
    return 4 * GiB
