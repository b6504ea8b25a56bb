"""Where cells run: in this process, in local worker processes, or on a Dask cluster.

Local workers are long-lived spawned processes, each running one task at a time, so
the runner always knows which task a worker holds: a worker that dies (``os._exit``, a
signal, the kernel's out-of-memory killer) or runs past ``timeout`` costs only that
task, which is reported as :class:`WorkerDied` or :class:`TaskTimeout`; the worker is
replaced and the other tasks go on.

The first performance bug on a small machine is thread oversubscription: ``jobs``
processes each running a BLAS/OpenMP/torch pool as wide as the machine. Every worker
therefore caps its thread pools (threadpoolctl, ``torch.set_num_threads`` and the
usual environment variables) to ``threads_per_job(jobs)`` so that
``jobs x threads <= cores``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from multiprocessing.connection import wait
from typing import Any

from threadpoolctl import threadpool_limits

logger = logging.getLogger(__name__)

THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                   "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def threads_per_job(jobs: int, cores: int | None = None) -> int:
    """Threads each of ``jobs`` workers may use so that the total fits the cores."""
    cores = cores or available_cores()
    return max(1, cores // max(1, jobs))


def limit_threads(n_threads: int) -> None:
    """Cap BLAS/OpenMP (threadpoolctl), torch (if imported) and env vars to ``n_threads``."""
    for var in THREAD_ENV_VARS:
        os.environ[var] = str(n_threads)
    # Keep a reference so the limit outlives this call (threadpool_limits is a context).
    global _LIMITER
    _LIMITER = threadpool_limits(limits=n_threads)
    if "torch" in sys.modules:
        import torch  # already imported by the work itself: only its thread pool is capped

        torch.set_num_threads(n_threads)
    os.environ["SHAPEBENCH_WORKER_THREADS"] = str(n_threads)


_LIMITER: Any = None


class WorkerDied(RuntimeError):
    """The worker process running a task died (the message gives the exit status)."""


class TaskTimeout(TimeoutError):
    """A task ran longer than the allowed time; its worker was killed."""


def describe_exit(exitcode: int | None) -> str:
    """A readable cause for a worker's exit status."""
    if exitcode is None:
        return "the worker vanished"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (out of memory? the kernel's OOM killer sends SIGKILL)" if name == "SIGKILL" else ""
        return f"the worker process was killed by {name}{hint}"
    return f"the worker process exited with status {exitcode} (os._exit or sys.exit in a plugin?)"


#: Seconds between a worker's checks that the runner that started it is still alive.
ORPHAN_POLL_S = 1.0


def _exit_when_orphaned(parent_pid: int, poll_s: float = ORPHAN_POLL_S) -> None:
    """Stop this worker process once the runner that started it is gone.

    A runner killed outright (SIGKILL, or SIGTERM before its handlers run) cannot stop
    its workers, and an orphaned worker would go on fitting or scoring a task nobody
    will read, on cores a new run needs. Each worker therefore watches its parent: when
    it is re-parented (its parent id changes), it exits. What it had finished is already
    on disk (cells and fits are written atomically); a killed fit resumes from its last
    training checkpoint.
    """
    import threading

    def watch() -> None:
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(3)

    threading.Thread(target=watch, name="orphan-watch", daemon=True).start()


def _worker_main(conn, n_threads: int, parent_pid: int | None = None) -> None:
    """A worker: receive ``(fn, task)``, send back ``(ok, result or exception)``; ``None`` stops."""
    if parent_pid is not None:
        _exit_when_orphaned(parent_pid)
    limit_threads(n_threads)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        if message is None:
            return
        fn, task = message
        try:
            reply = (True, fn(*task))
        except BaseException as exc:  # noqa: BLE001 - reported to the parent as the task's error
            reply = (False, exc)
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            conn.send((False, RuntimeError(f"{type(reply[1]).__name__} could not be sent back "
                                           f"from the worker: {exc}; it was: {reply[1]!r}"[:2000])))


@dataclass
class _Worker:
    process: Any
    conn: Any
    task: tuple | None = None
    started: float = 0.0


def run_tasks(fn: Callable[..., Any], tasks: Iterable[tuple], *, jobs: int = 1,
              scheduler: str | None = None, timeout: float | None = None
              ) -> Iterator[tuple[tuple, Any, BaseException | None]]:
    """Run ``fn(*task)`` for each task; yield ``(task, result, exception)`` as they finish.

    Parameters
    ----------
    jobs : int
        1 runs in this process, in order (unless ``timeout`` is given); more uses that
        many worker processes.
    scheduler : str, optional
        A Dask distributed scheduler address (``tcp://host:8786``), or ``"local"`` for a
        local in-process Dask cluster. Overrides ``jobs``; a Dask worker that dies is
        reported by Dask (``KilledWorker``) as the task's exception.
    timeout : float, optional
        Seconds a task may run in a local worker; past it the worker is killed and the
        task yields :class:`TaskTimeout`. With ``jobs=1`` a timeout runs the tasks in
        one worker process (a task in this process cannot be stopped).
    """
    tasks = list(tasks)
    if scheduler:
        yield from _run_dask(fn, tasks, scheduler, jobs)
        return
    if jobs <= 1 and timeout is None:
        for task in tasks:
            try:
                yield task, fn(*task), None
            except Exception as exc:  # the caller records it; the run goes on
                yield task, None, exc
        return
    yield from _run_workers(fn, tasks, max(1, jobs), timeout)


def _run_workers(fn: Callable[..., Any], tasks: list[tuple], jobs: int, timeout: float | None
                 ) -> Iterator[tuple[tuple, Any, BaseException | None]]:
    context = mp.get_context("spawn")
    n_threads = threads_per_job(jobs)
    logger.info("running %d tasks on %d processes x %d threads", len(tasks), jobs, n_threads)

    def start() -> _Worker:
        parent, child = context.Pipe()
        process = context.Process(target=_worker_main, args=(child, n_threads, os.getpid()),
                                  daemon=True)
        process.start()
        child.close()
        return _Worker(process, parent)

    def retire(worker: _Worker, kill: bool) -> None:
        if kill and worker.process.is_alive():
            worker.process.kill()
        worker.process.join(timeout=10)
        worker.conn.close()

    pending = deque(tasks)
    idle = [start() for _ in range(min(jobs, len(tasks)))]
    busy: list[_Worker] = []
    try:
        while pending or busy:
            while pending and idle:
                worker = idle.pop()
                worker.task, worker.started = pending.popleft(), time.monotonic()
                worker.conn.send((fn, worker.task))
                busy.append(worker)
            wait_for = None
            if timeout is not None:
                now = time.monotonic()
                wait_for = max(0.0, min(w.started + timeout - now for w in busy))
            wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=wait_for)
            for worker in list(busy):
                task = worker.task
                outcome: tuple[Any, BaseException | None] | None = None
                replace = False
                if worker.conn.poll():
                    try:
                        ok, payload = worker.conn.recv()
                        outcome = (payload, None) if ok else (None, payload)
                    except (EOFError, OSError):
                        worker.process.join(timeout=10)
                        outcome = (None, WorkerDied(describe_exit(worker.process.exitcode)))
                        replace = True
                elif not worker.process.is_alive():
                    worker.process.join(timeout=10)
                    outcome = (None, WorkerDied(describe_exit(worker.process.exitcode)))
                    replace = True
                elif timeout is not None and time.monotonic() - worker.started > timeout:
                    outcome = (None, TaskTimeout(f"the task ran longer than {timeout:g} s; "
                                                 "its worker was killed"))
                    replace = True
                if outcome is None:
                    continue
                busy.remove(worker)
                worker.task = None
                if replace:
                    retire(worker, kill=True)
                    logger.warning("worker lost: %s", outcome[1])
                    if pending:
                        idle.append(start())
                else:
                    idle.append(worker)
                yield task, outcome[0], outcome[1]
    finally:
        for worker in idle:
            try:
                worker.conn.send(None)
            except OSError:
                pass
        for worker in idle + busy:
            retire(worker, kill=worker in busy)


def _run_dask(fn: Callable[..., Any], tasks: list[tuple], scheduler: str, jobs: int
              ) -> Iterator[tuple[tuple, Any, BaseException | None]]:
    try:
        # heavy optional dependency: imported only when a Dask scheduler is asked for
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - declared dependency
        raise ImportError("--scheduler needs `pip install dask[distributed]`") from exc
    cluster = None
    if scheduler in ("local", "inproc"):
        cluster = LocalCluster(n_workers=1, threads_per_worker=max(1, jobs), processes=False,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = {}
        for task in tasks:
            future = client.submit(fn, *task, pure=False)
            futures[future] = task
        for future in dask_completed(list(futures)):
            task = futures[future]
            try:
                yield task, future.result(), None
            except Exception as exc:
                yield task, None, exc
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
