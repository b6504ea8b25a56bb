"""What two worker processes share on this machine (issue 33, item 5).

Two processes of in-cache arithmetic (64 x 64 float32 products, resident in L1/L2) and of
streaming (summing a 256 MiB array), each alone and then two side by side, CPU seconds.
If the side-by-side arithmetic is as fast as alone, the cores do not share execution
units (no SMT siblings), and a slowdown of two matching workers comes from the memory
system they share.

    python -m pytest tests/benchmarks/test_bench_cores.py -s
"""

from __future__ import annotations

import multiprocessing
import time

import numpy as np
import pytest


def _arithmetic(queue) -> None:
    a = np.random.default_rng(0).standard_normal((64, 64)).astype(np.float32)
    b = a.copy()
    start = time.process_time()
    for _ in range(60_000):
        b = a @ b
        b *= 0.01
    queue.put(time.process_time() - start)


def _streaming(queue) -> None:
    x = np.ones(2 ** 26, dtype=np.float32)
    start = time.process_time()
    for _ in range(30):
        x.sum()
    queue.put(time.process_time() - start)


def _alone_and_side_by_side(work) -> tuple[float, list[float]]:
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=work, args=(queue,))
    process.start()
    process.join()
    alone = queue.get()
    pair = [context.Process(target=work, args=(queue,)) for _ in range(2)]
    for p in pair:
        p.start()
    for p in pair:
        p.join()
    return alone, [queue.get(), queue.get()]


@pytest.mark.skipif((multiprocessing.cpu_count() or 1) < 2, reason="needs two cores")
def test_bench_two_processes_side_by_side(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # one BLAS thread a process
    ratios = {}
    for name, work in (("in-cache arithmetic", _arithmetic), ("streaming", _streaming)):
        alone, two = _alone_and_side_by_side(work)
        ratios[name] = float(np.mean(two)) / alone
        print(f"\n{name}: alone {alone:.2f} CPU s, side by side {two[0]:.2f} and "
              f"{two[1]:.2f} (x{ratios[name]:.2f})")
    # the claim of docs/matching_core.md: the two cores compute independently
    assert ratios["in-cache arithmetic"] <= 1.25
