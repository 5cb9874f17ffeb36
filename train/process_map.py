"""Independent jobs on this machine's cores: the default mapper of ``python -m train.tune``.

:func:`train.tune.tune` hands its independent jobs (one search per space, then one validation
per space) to a mapper. :class:`ProcessMap` runs them in a pool of worker processes, one job
per worker, each on one integrator thread: a single search on two threads kept 1.35 of two
cores busy (its screening batches are small and Python runs between batches), two searches side
by side 1.8-1.9 (``docs/baselines.md``, "Parallel jobs"). Every job is seeded and a point's
numbers do not depend on its batch or thread count, so the result is the serial run's bit for
bit (``tests/test_tune.py``).

Jobs are started longest first (``cost``), the classic rule for a few workers and jobs of
unequal length; results come back in the order of ``jobs``. Workers use the ``spawn`` start
method (a forked numba or torch runtime is not safe) and import the driver's plug-ins first,
as Ray trials do (``train.ray_map``).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from navenv.errors import InvalidArgumentError

__all__ = ["ProcessMap", "default_workers"]


def default_workers() -> int:
    """Worker processes by default: the CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _init(plugins: list[str]) -> None:
    from navenv.plugins import load_plugins

    load_plugins(plugins)


class ProcessMap:
    """``[fn(job) for job in jobs]`` over ``workers`` processes (module docstring).

    ``cost(job) -> float`` orders the starts (largest first); the pool is kept between calls
    and shut down by :meth:`close` (or the ``with`` block's end). One worker runs the jobs in
    this process."""

    def __init__(self, workers: int | None = None, *, cost: Callable | None = None,
                 plugins=None) -> None:  # fmt: skip
        workers = default_workers() if workers is None else int(workers)
        if workers < 1:
            raise InvalidArgumentError(f"workers: {workers} must be >= 1 (1 runs the jobs in "
                                       "this process)")  # fmt: skip
        from navenv.plugins import loaded_plugins

        self.workers = workers
        self.cost = cost
        self.plugins = list(loaded_plugins() if plugins is None else plugins)
        self.calls = 0
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> ProcessMap:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Shut the worker processes down."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __call__(self, fn, jobs: list) -> list:
        """``[fn(job) for job in jobs]``, in the order of ``jobs``."""
        self.calls += 1
        if self.workers == 1 or len(jobs) <= 1:
            return [fn(job) for job in jobs]
        if self._pool is None:
            from navenv._warmup import join_pending

            # The command's cold compile, if one is running, first: workers started now would
            # each compile the kernels again instead of loading them.
            join_pending()
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_init, initargs=(self.plugins,))  # fmt: skip
        order = range(len(jobs))
        if self.cost is not None:
            order = sorted(order, key=lambda k: -self.cost(jobs[k]))
        futures = {k: self._pool.submit(fn, jobs[k]) for k in order}
        return [futures[k].result() for k in range(len(jobs))]
