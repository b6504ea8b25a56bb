"""Worker thread caps and task execution back ends."""

from __future__ import annotations

import os

import pytest

from shapebench.core.parallel import limit_threads, run_tasks, threads_per_job


def test_threads_per_job_never_oversubscribes():
    for cores in (1, 2, 8, 16):
        for jobs in (1, 2, 3, 8, 32):
            t = threads_per_job(jobs, cores)
            assert t >= 1
            assert jobs * t <= max(cores, jobs)


def _square(x):
    return x * x


def _fail(x):
    raise RuntimeError(f"boom {x}")


def _worker_threads(_):
    from threadpoolctl import threadpool_info

    return os.environ.get("OMP_NUM_THREADS"), [p["num_threads"] for p in threadpool_info()]


def test_in_process_and_pool_give_same_results():
    tasks = [(i,) for i in range(6)]
    serial = sorted(r for _, r, e in run_tasks(_square, tasks, jobs=1))
    pooled = sorted(r for _, r, e in run_tasks(_square, tasks, jobs=2))
    assert serial == pooled == [i * i for i in range(6)]


def test_errors_are_returned_not_raised():
    out = list(run_tasks(_fail, [(1,), (2,)], jobs=1))
    assert all(isinstance(e, RuntimeError) for _, _, e in out)


def test_pool_workers_cap_their_threads():
    results = [r for _, r, _ in run_tasks(_worker_threads, [(0,), (1,)], jobs=2)]
    per_job = threads_per_job(2)
    for env, pools in results:
        assert env == str(per_job)
        assert all(n <= per_job for n in pools)


def test_limit_threads_caps_blas():
    from threadpoolctl import threadpool_info

    limit_threads(1)
    assert all(p["num_threads"] == 1 for p in threadpool_info())


@pytest.mark.slow
def test_dask_local_cluster_runs_tasks():
    out = sorted(r for _, r, e in run_tasks(_square, [(2,), (3,)], scheduler="local"))
    assert out == [4, 9]


def _report_pid_and_sleep(folder):
    import time
    from pathlib import Path

    Path(folder, f"{os.getpid()}.pid").write_text("")
    time.sleep(120)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as handle:
            return not any(line.startswith("State:") and "Z" in line.split()[1]
                           for line in handle)
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc to watch processes")
def test_workers_of_a_killed_runner_exit(tmp_path):
    """A runner killed outright (SIGKILL: no clean-up runs) must not leave its workers
    running their tasks on the cores."""
    import signal
    import subprocess
    import sys
    import time

    here, folder = os.path.dirname(__file__), str(tmp_path)
    code = (f"import sys; sys.path.insert(0, {here!r})\n"
            "from test_parallel import _report_pid_and_sleep\n"
            "from shapebench.core.parallel import run_tasks\n"
            f"list(run_tasks(_report_pid_and_sleep, [({folder!r},), ({folder!r},)], jobs=2))\n")
    runner = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("*.pid"))) < 2:
            assert time.monotonic() < deadline, "the workers did not start"
            assert runner.poll() is None, "the runner exited early"
            time.sleep(0.1)
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert all(_alive(pid) for pid in workers)
        runner.send_signal(signal.SIGKILL)
        runner.wait(timeout=10)
        deadline = time.monotonic() + 15
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(pid) for pid in workers), "orphaned workers still running"
    finally:
        if runner.poll() is None:
            runner.kill()
