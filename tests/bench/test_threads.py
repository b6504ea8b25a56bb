"""Every process runs on its share of the free cores (issue 27): the plan, the caps, run.json."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from shapebench.core.parallel import busy_cores, capped_threads, thread_plan, thread_state
from shapebench.evaluation.config import config_from_dict
from shapebench.run.runner import run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}


def test_plan_divides_the_free_cores(monkeypatch):
    monkeypatch.delenv("SHAPEBENCH_THREADS", raising=False)
    assert thread_plan(1, cores=8, busy=0.0)["threads_per_job"] == 8
    assert thread_plan(2, cores=8, busy=0.0)["threads_per_job"] == 4
    assert thread_plan(3, cores=8, busy=0.0)["threads_per_job"] == 2
    # a busy core is not counted: --jobs 1 beside one busy job of two cores gets one thread
    assert thread_plan(1, cores=2, busy=1.0)["threads_per_job"] == 1
    assert thread_plan(1, cores=8, busy=2.4)["threads_per_job"] == 6
    # never zero, even on a saturated machine
    assert thread_plan(4, cores=2, busy=2.0)["threads_per_job"] == 1
    for cores in (1, 2, 8, 16):
        for jobs in (1, 2, 3, 8):
            for busy in (0.0, 0.6, 1.5):
                plan = thread_plan(jobs, cores=cores, busy=busy)
                assert jobs * plan["threads_per_job"] <= max(cores, jobs)


def test_environment_sets_the_count(monkeypatch):
    monkeypatch.setenv("SHAPEBENCH_THREADS", "3")
    plan = thread_plan(2, cores=2)
    assert plan["threads_per_job"] == 3 and plan["source"] == "env"
    monkeypatch.setenv("SHAPEBENCH_THREADS", "many")
    with pytest.raises(ValueError, match="SHAPEBENCH_THREADS"):
        thread_plan(1)


def test_busy_cores_is_a_measurement():
    busy = busy_cores(0.05)
    assert 0.0 <= busy <= 64


def test_capped_threads_caps_torch_and_blas_then_restores():
    torch = pytest.importorskip("torch")
    from threadpoolctl import threadpool_info

    before = torch.get_num_threads()
    blas_before = [p["num_threads"] for p in threadpool_info()]
    with capped_threads(1) as state:
        assert torch.get_num_threads() == 1
        assert all(p["num_threads"] == 1 for p in threadpool_info())
        assert state["torch_intra_op"] == 1
    assert torch.get_num_threads() == before
    assert [p["num_threads"] for p in threadpool_info()] == blas_before


PLUGIN = '''
import numpy as np
from shapebench.descriptors.base import Descriptor, DescriptorInfo

SEEN = []

class TorchThreads(Descriptor):
    """Records torch's intra-op threads while it computes (in the runner's process)."""
    info = DescriptorInfo(name="torch_threads", kind="baseline")

    def _compute(self, shape):
        import torch
        SEEN.append(torch.get_num_threads())
        return np.asarray(shape.vertices, dtype=np.float32)
'''


def test_jobs_1_run_caps_torch_in_its_own_process(tmp_path, monkeypatch):
    """The issue's probe: with --jobs 1 the cells run in the runner's process, whose
    torch pool was left at its default (all cores, beside a busy core: 276 s for 20 s)."""
    monkeypatch.setenv("SHAPEBENCH_THREADS", "1")
    (tmp_path / "torch_threads_plugin.py").write_text(textwrap.dedent(PLUGIN))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({"datasets": [dict(TINY)],
                               "descriptors": [{"name": "torch_threads_plugin:TorchThreads"}],
                               "matchers": [{"name": "nn"}], "max_queries": 50})
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(2)  # as uncapped on two cores
    try:
        run_benchmark(config, tmp_path / "run", jobs=1, progress=False)
        assert torch.get_num_threads() == 2  # restored after the run
    finally:
        torch.set_num_threads(before)
    seen = sys.modules["torch_threads_plugin"].SEEN
    assert seen and set(seen) == {1}
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    threads = meta["threads"]
    assert threads["threads_per_job"] == 1 and threads["jobs"] == 1
    assert threads["this_process_end"]["torch_intra_op"] == 1
    assert all(p.endswith("=1") for p in threads["this_process"]["pools"])
    assert meta["threads_per_job"] == 1


def test_thread_state_names_the_pools():
    state = thread_state()
    assert isinstance(state["pools"], list)
    assert "OMP_NUM_THREADS" in state["env"]


def _worker_env(_):
    import os

    return os.environ.get("OMP_NUM_THREADS")


@pytest.mark.slow
def test_dask_worker_processes_divide_their_hosts_cores():
    distributed = pytest.importorskip("distributed")
    from shapebench.core.parallel import available_cores, run_tasks

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        out = [r for _, r, _ in run_tasks(_worker_env, [(0,), (1,), (2,)],
                                          scheduler=cluster.scheduler_address)]
    share = max(1, available_cores() // 2)  # fewer where other processes keep cores busy
    assert out and all(1 <= int(v) <= share for v in out), out


_FAULTS = textwrap.dedent("""
    import ctypes, resource, sys
    import numpy as np
    from shapebench.core.parallel import set_malloc_thresholds

    # transparent huge pages off for this process (PR_SET_THP_DISABLE): a host whose THP
    # is "always" faults an 8 MiB array in as a few 2 MiB pages, hiding the count below
    ctypes.CDLL(None, use_errno=True).prctl(41, 1, 0, 0, 0)
    (getattr(np, "_core", None) or np.core).multiarray._set_madvise_hugepage(False)  # and numpy's madvise

    def faults():  # minor page faults of 40 allocations of 8 MiB, each written and freed
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(40):
            a = np.empty(2 ** 20)
            a.fill(1.0)
            del a
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

    faults()
    trimmed = faults()
    changed = set_malloc_thresholds()
    faults()
    print(trimmed, faults(), changed)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_workers_allocation_thresholds_are_fixed_whatever_it_inherited():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 (and a LocalCluster leaves it in its
    process's environment for the workers started after it): every large array is then a
    fresh mmap, faulted in page by page. ``set_malloc_thresholds`` fixes glibc's
    thresholds, so freed blocks are reused (the faults counted in a process started with
    the variable, and in one without it)."""
    import os
    import subprocess

    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    trimmed, restored, changed = int(out[0]), int(out[1]), out[2]
    assert changed == "True"
    assert trimmed >= 40 * 1000  # each array faulted in anew, 2,048 pages of 4 KiB
    assert restored < trimmed / 20
    env.pop("MALLOC_TRIM_THRESHOLD_")  # without the variable: few faults, fixed alike
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[2] == "True" and int(out[0]) < trimmed / 20 and int(out[1]) < trimmed / 20


def test_local_workers_fix_their_allocation_thresholds(monkeypatch):
    """A local worker process calls ``set_malloc_thresholds`` before its first task, as
    Dask workers do (its inherited environment may hold a nanny's MALLOC_TRIM_THRESHOLD_)."""
    from shapebench.core import parallel

    calls = []
    monkeypatch.setattr(parallel, "set_malloc_thresholds", lambda: calls.append(1) or True)
    monkeypatch.setattr(parallel, "limit_threads", lambda n: None)

    class Conn:
        def __init__(self):
            self.sent, self.inbox = [], [(len, ("abc",)), None]

        def recv(self):
            return self.inbox.pop(0)

        def send(self, reply):
            self.sent.append(reply)

    conn = Conn()
    parallel._worker_main(conn, 1)
    assert calls == [1] and conn.sent == [(True, 3)]
