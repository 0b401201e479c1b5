"""The world's compute on one thread: BLAS, OpenMP and torch pools limited to one inside a block,
so a flight or a benchmark repeats bit for bit and runs beside others without oversubscribing.
"""

from __future__ import annotations

from contextlib import contextmanager


@contextmanager
def one_core():
    """Limit BLAS/OpenMP thread pools (and torch) to one thread inside the block."""
    from threadpoolctl import threadpool_limits

    torch_threads = None
    try:
        import torch

        torch_threads = torch.get_num_threads()
        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    with threadpool_limits(limits=1):
        yield
    if torch_threads is not None:
        import torch

        torch.set_num_threads(torch_threads)
