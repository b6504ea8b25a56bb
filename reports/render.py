"""Figures drawn to files in worker processes while the report goes on building the next.

Drawing a figure to PNG/SVG (matplotlib's Agg and SVG renderers) is most of a report's
time, and it is independent per figure. Inside :func:`render_pool`, a figure handed to
:func:`save` is pickled (matplotlib figures pickle with their data) and drawn by one of
``workers`` forked processes; the caller gets the file's path at once and the pool waits
for every file when the ``with`` block ends (the first worker error is raised there).
Outside a pool, or where ``fork`` is unavailable, :func:`save` draws in this process:
the files are the same either way (a test compares them).

Workers are forked, so they inherit the imported matplotlib and its font cache (no
start-up cost) and draw with one BLAS/OpenMP thread each; their number is the free
cores (:func:`shapebench.parallel.thread_plan`'s measurement), at most two by default.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import pickle
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

logger = logging.getLogger(__name__)

#: Environment variable: the number of figure-drawing processes (0: draw in this process).
WORKERS_ENV = "SHAPEBENCH_REPORT_WORKERS"

_pool: ProcessPoolExecutor | None = None
_futures: list[Future] = []


def default_workers() -> int:
    """``SHAPEBENCH_REPORT_WORKERS`` if set, else the free cores (at most 2; 0 on one)."""
    value = os.environ.get(WORKERS_ENV)
    if value is not None:
        try:
            return max(0, int(value))
        except ValueError:
            raise ValueError(f"{WORKERS_ENV}={value!r}: expected a whole number of processes "
                             "(0 draws the figures in this process)") from None
    from shapebench.parallel import available_cores, busy_cores

    free = int(round(available_cores() - busy_cores()))
    return min(2, free) if free >= 2 else 0


def _init_worker() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except Exception:  # pragma: no cover - threadpoolctl missing or a pool it cannot cap
        logger.debug("could not cap the figure worker's thread pools", exc_info=True)


def _draw_pickled(payload: bytes, draw: Callable[..., Any], args: tuple) -> None:
    draw(pickle.loads(payload), *args)


@contextlib.contextmanager
def render_pool(workers: int | None = None) -> Iterator[int]:
    """Draw the figures saved inside the block in ``workers`` processes (see module doc).

    Yields the number of processes used (0: this process draws them). Nested use keeps the
    outer pool. On leaving, waits for every figure; a worker's exception is raised then.
    """
    global _pool
    if _pool is not None:
        yield _pool._max_workers
        return
    n = default_workers() if workers is None else workers
    if n < 1 or "fork" not in mp.get_all_start_methods():
        yield 0
        return
    _pool = ProcessPoolExecutor(n, mp_context=mp.get_context("fork"), initializer=_init_worker)
    try:
        yield n
        errors = []
        for future in _futures:
            try:
                future.result()
            except Exception as exc:  # collect all, raise the first
                errors.append(exc)
        if errors:
            raise errors[0]
    finally:
        _futures.clear()
        pool, _pool = _pool, None
        pool.shutdown(wait=True, cancel_futures=True)


def save(fig: Any, draw: Callable[..., Any], *args: Any) -> None:
    """``draw(fig, *args)`` now, or in the active :func:`render_pool`'s workers.

    ``draw`` must be a module-level function (it is pickled by name).
    """
    if _pool is None:
        draw(fig, *args)
        return
    _futures.append(_pool.submit(_draw_pickled, pickle.dumps(fig), draw, args))


__all__ = ["WORKERS_ENV", "default_workers", "render_pool", "save"]

