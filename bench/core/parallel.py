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

import contextlib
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


def busy_cores(interval: float = 0.1) -> float:
    """Cores kept busy by other processes, measured over ``interval`` seconds.

    Read from ``/proc/stat`` (all CPUs' non-idle time) minus this process's own CPU time
    over the same interval; ``0.0`` where ``/proc/stat`` is unavailable.
    """
    def sample() -> tuple[float, float, float]:
        with open("/proc/stat") as handle:
            fields = [float(x) for x in handle.readline().split()[1:]]
        idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)  # idle + iowait
        return sum(fields), idle, time.process_time()

    try:
        total0, idle0, own0 = sample()
        time.sleep(interval)
        total1, idle1, own1 = sample()
    except (OSError, ValueError, IndexError):
        return 0.0
    ticks = total1 - total0
    if ticks <= 0:
        return 0.0
    n_cpus = os.cpu_count() or 1
    busy = (1.0 - (idle1 - idle0) / ticks) * n_cpus  # in cores, over the whole machine
    own = (own1 - own0) / interval
    return max(0.0, min(float(available_cores()), busy - own))


def thread_plan(jobs: int, cores: int | None = None, busy: float | None = None) -> dict[str, Any]:
    """How many threads each of ``jobs`` processes may use: its share of the free cores.

    The cores are this process's (CPU affinity); cores kept busy by other processes
    (:func:`busy_cores`, measured now unless ``busy`` is given) are not counted, so a
    run beside a busy core does not put two threads on the one core left. At least one
    thread per job. ``SHAPEBENCH_THREADS=N`` sets the per-job count instead (no
    measurement).

    Returns
    -------
    dict
        ``cores``, ``busy_cores`` (measured; ``None`` when set by the environment),
        ``jobs``, ``threads_per_job`` and ``source`` (``"measured"`` or ``"env"``);
        recorded in ``run.json`` as ``threads``.
    """
    cores = cores or available_cores()
    jobs = max(1, int(jobs))
    fixed = os.environ.get("SHAPEBENCH_THREADS", "").strip()
    if fixed:
        try:
            per_job = max(1, int(fixed))
        except ValueError:
            raise ValueError(f"SHAPEBENCH_THREADS must be a positive integer, got {fixed!r}") from None
        return {"cores": cores, "busy_cores": None, "jobs": jobs, "threads_per_job": per_job,
                "source": "env"}
    busy = busy_cores() if busy is None else float(busy)
    free = max(1, int(round(cores - busy)))
    return {"cores": cores, "busy_cores": round(busy, 2), "jobs": jobs,
            "threads_per_job": max(1, free // jobs), "source": "measured"}


def thread_state() -> dict[str, Any]:
    """The thread pools of this process as they are: BLAS/OpenMP libraries and torch."""
    from threadpoolctl import threadpool_info

    state: dict[str, Any] = {"pools": sorted({f"{p.get('internal_api')}={p.get('num_threads')}"
                                              for p in threadpool_info()})}
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        state["torch_intra_op"] = torch.get_num_threads()
    state["env"] = {var: os.environ.get(var) for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    return state


def limit_threads(n_threads: int) -> None:
    """Cap BLAS/OpenMP (threadpoolctl), torch (if imported) and env vars to ``n_threads``.

    The environment variables cap the pools of libraries loaded later (torch reads
    ``OMP_NUM_THREADS`` when it is imported), threadpoolctl those already loaded.
    """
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


@contextlib.contextmanager
def capped_threads(n_threads: int) -> Iterator[dict[str, Any]]:
    """Cap this process's thread pools to ``n_threads`` for the duration of a block.

    Like :func:`limit_threads` (BLAS/OpenMP through threadpoolctl, torch's intra-op
    threads now and, through the environment, when torch is imported inside the
    block), then restores what was there. Yields :func:`thread_state` as it was once
    capped.
    """
    saved_env = {var: os.environ.get(var) for var in (*THREAD_ENV_VARS, "SHAPEBENCH_WORKER_THREADS")}
    torch_threads = sys.modules["torch"].get_num_threads() if "torch" in sys.modules else None
    global _LIMITER
    saved_limiter = _LIMITER
    limit_threads(n_threads)
    limiter = _LIMITER
    try:
        yield thread_state()
    finally:
        limiter.restore_original_limits()
        _LIMITER = saved_limiter
        for var, value in saved_env.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(torch_threads or available_cores())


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
    set_malloc_thresholds()  # as every Dask worker's, whatever environment was inherited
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
              scheduler: str | None = None, timeout: float | None = None,
              threads: int | None = None) -> Iterator[tuple[tuple, Any, BaseException | None]]:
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
    threads : int, optional
        Threads each worker process (local or Dask) caps its pools to (default
        :func:`threads_per_job`); tasks run in this process use its own caps.
    """
    tasks = list(tasks)
    if scheduler:
        yield from _run_dask(fn, tasks, scheduler, jobs, threads)
        return
    if jobs <= 1 and timeout is None:
        for task in tasks:
            try:
                yield task, fn(*task), None
            except Exception as exc:  # the caller records it; the run goes on
                yield task, None, exc
        return
    yield from _run_workers(fn, tasks, max(1, jobs), timeout, threads)


def _run_workers(fn: Callable[..., Any], tasks: list[tuple], jobs: int, timeout: float | None,
                 threads: int | None = None) -> Iterator[tuple[tuple, Any, BaseException | None]]:
    context = mp.get_context("spawn")
    n_threads = threads or threads_per_job(jobs)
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


#: glibc's ``mallopt`` parameters, and the thresholds its dynamic rule settles at on a
#: 64-bit system (mmap threshold at most 32 MiB, trim threshold twice it).
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
MALLOC_MMAP_THRESHOLD = 32 * 2 ** 20
MALLOC_TRIM_THRESHOLD = 64 * 2 ** 20


def set_malloc_thresholds() -> bool:
    """Fix glibc's allocation thresholds in a worker process (mmap 32 MiB, trim 64 MiB, the
    values its dynamic rule settles at on a 64-bit system) with ``mallopt``; returns
    whether it did (only on Linux with glibc).

    Every worker of a run calls it (local ones at start, Dask ones through
    :func:`_cap_worker_share`), so that all of them allocate alike whatever environment
    they inherited. Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``
    (``distributed.nanny.pre-spawn-environ``, to hand freed memory back at once), which
    turns off the dynamic thresholds: every array over 128 KiB is then a fresh ``mmap``,
    zero-filled page by page on first touch and unmapped when freed (measured: 27x the
    minor faults, 1.5 s of system time against 0.2 s on a FAUST_r pair). Starting a
    ``LocalCluster`` also leaves that variable in its own process's environment, so
    local workers started later by the same process inherited it (measured: 2.2x the
    matching CPU a pair; docs/matching_core.md, item 5). Fixed values also spare what
    glibc's own dynamic rule, which raises the thresholds only as large blocks are freed,
    faults in again and again (``tests/bench/test_threads.py`` counts the faults).
    """
    if not sys.platform.startswith("linux"):
        return False
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, MALLOC_MMAP_THRESHOLD)
                and mallopt(M_TRIM_THRESHOLD, MALLOC_TRIM_THRESHOLD))


def _cap_worker_share(workers_on_host: int, threads: int | None) -> int:
    """In a Dask worker: cap its pools to ``threads``, else to its host's free cores (those
    not kept busy by other processes, :func:`busy_cores`, measured now while the workers
    wait for tasks) divided by the workers on that host; give back glibc's allocation
    thresholds (:func:`set_malloc_thresholds`); returns the cap."""
    free = max(1, int(round(available_cores() - busy_cores())))
    n = threads or max(1, free // max(1, workers_on_host))
    limit_threads(n)
    if set_malloc_thresholds():
        logger.info("Dask worker: glibc's allocation thresholds fixed (mmap %d MiB)",
                    MALLOC_MMAP_THRESHOLD >> 20)
    return n


def dask_worker_count(scheduler: str, jobs: int = 1) -> int:
    """Worker processes a Dask scheduler has now (``jobs`` for ``"local"``/``"inproc"``,
    the in-process cluster of ``jobs`` threads)."""
    if scheduler in ("local", "inproc"):
        return max(1, jobs)
    from distributed import Client  # heavy optional dependency: only with a scheduler

    with Client(scheduler) as client:
        return max(1, len(client.scheduler_info().get("workers", {})))


def _run_dask(fn: Callable[..., Any], tasks: list[tuple], scheduler: str, jobs: int,
              threads: int | None = None) -> Iterator[tuple[tuple, Any, BaseException | None]]:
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
        # each worker process gets its share of the cores its workers share (one machine
        # per host: the workers of a host divide its cores)
        workers = client.scheduler_info().get("workers", {})
        per_host: dict[str, int] = {}
        for address in workers:
            host = address.rsplit(":", 1)[0]
            per_host[host] = per_host.get(host, 0) + 1
        for address in workers:
            client.run(_cap_worker_share, per_host[address.rsplit(":", 1)[0]], threads,
                       workers=[address])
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
