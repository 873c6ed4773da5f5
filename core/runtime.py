"""Where the worker computes: the torch device, its CPU thread count, and the memory budget."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from .errors import MemoryBudgetError

GiB = 1 << 30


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
