"""Figures drawn to files in child processes while the report goes on building the next.

Drawing a figure to PNG/SVG (matplotlib's Agg and SVG renderers) is most of a report's
time, and it is independent per figure. Inside :func:`render_pool`, :func:`save` forks a
child process that draws the figure (inherited as it is in memory: nothing is pickled)
and exits; the caller gets on with the next figure at once. At most ``workers`` children
run at a time (the next :func:`save` waits for one to finish), and leaving the ``with``
block waits for all of them; a child that failed is raised there as
:class:`FigureDrawError` with its traceback. Outside a pool, where ``fork`` is missing
(Windows) or not Linux's, :func:`save` draws in this process: the files are the same
either way (a test compares them byte for byte).

Children cap their BLAS/OpenMP threads to one; their number is the free cores
(:func:`shapebench.core.parallel.busy_cores`), at most two by default, or
``SHAPEBENCH_REPORT_WORKERS`` (0: draw in this process).
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

#: Environment variable: the number of figure-drawing processes (0: draw in this process).
WORKERS_ENV = "SHAPEBENCH_REPORT_WORKERS"


class FigureDrawError(RuntimeError):
    """A figure could not be drawn in its child process (the message holds its traceback)."""


class _Pool:
    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.errors_dir = Path(tempfile.mkdtemp(prefix="shapebench-figures-"))
        self.running: dict[int, Path] = {}  # pid -> where its traceback goes
        self.failures: list[str] = []

    def wait_one(self) -> None:
        """Reap one of this pool's children (only ours: a process may have others)."""
        while True:
            for pid, error_file in list(self.running.items()):
                done, status = os.waitpid(pid, os.WNOHANG)
                if done:
                    del self.running[pid]
                    if status != 0:
                        self.failures.append(error_file.read_text() if error_file.is_file()
                                             else f"exit status {status}")
                    return
            time.sleep(0.005)

    def submit(self, draw: Callable[..., Any], fig: Any, args: tuple) -> None:
        while len(self.running) >= self.workers:
            self.wait_one()
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: draw, then leave without running the parent's clean-up
            code = 0
            try:
                from shapebench.core.parallel import limit_threads

                limit_threads(1)  # the pools a worker process caps (BLAS, OpenMP, torch)
                draw(fig, *args)
            except BaseException:  # noqa: BLE001 - reported to the parent
                code = 1
                try:
                    (self.errors_dir / str(os.getpid())).write_text(traceback.format_exc())
                except OSError:
                    pass
            finally:
                os._exit(code)
        self.running[pid] = self.errors_dir / str(pid)

    def close(self) -> None:
        while self.running:
            self.wait_one()
        for path in self.errors_dir.iterdir():
            path.unlink(missing_ok=True)
        self.errors_dir.rmdir()


_pool: _Pool | None = None


def default_workers() -> int:
    """``SHAPEBENCH_REPORT_WORKERS`` if set, else the free cores (at most 2; 0 on one)."""
    value = os.environ.get(WORKERS_ENV)
    if value is not None:
        try:
            return max(0, int(value))
        except ValueError:
            raise ValueError(f"{WORKERS_ENV}={value!r}: expected a whole number of processes "
                             "(0 draws the figures in this process)") from None
    from shapebench.core.parallel import available_cores, busy_cores

    free = int(round(available_cores() - busy_cores()))
    return min(2, free) if free >= 2 else 0


def can_fork() -> bool:
    """Children are forked only on Linux (macOS's fork is unsafe with system frameworks)."""
    return hasattr(os, "fork") and sys.platform.startswith("linux")


@contextlib.contextmanager
def render_pool(workers: int | None = None) -> Iterator[int]:
    """Draw the figures saved inside the block in up to ``workers`` child processes.

    Yields the number of processes used (0: this process draws them). Nested use keeps
    the outer pool. On leaving, waits for every child; a failed figure raises
    :class:`FigureDrawError` (the first, with the count of the others).
    """
    global _pool
    if _pool is not None:
        yield _pool.workers
        return
    n = default_workers() if workers is None else workers
    if n < 1 or not can_fork():
        yield 0
        return
    _pool = _Pool(n)
    try:
        yield n
    finally:
        pool, _pool = _pool, None
        pool.close()
    if pool.failures:
        more = f" (and {len(pool.failures) - 1} more figures)" if len(pool.failures) > 1 else ""
        raise FigureDrawError(f"a figure could not be drawn{more}:\n{pool.failures[0]}")


def save(fig: Any, draw: Callable[..., Any], *args: Any) -> None:
    """``draw(fig, *args)`` now, or in a child process of the active :func:`render_pool`."""
    if _pool is None:
        draw(fig, *args)
    else:
        _pool.submit(draw, fig, args)


__all__ = ["WORKERS_ENV", "FigureDrawError", "can_fork", "default_workers", "render_pool",
           "save"]
