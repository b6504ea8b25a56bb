"""What two worker processes share on this machine (issue 33, item 5).

Two processes of in-cache arithmetic (64 x 64 float32 products, resident in L1/L2) and of
streaming (summing a 256 MiB array), each alone and then two side by side, CPU seconds.
If the side-by-side arithmetic is as fast as alone, the cores do not share execution
units (no SMT siblings), and a slowdown of two matching workers comes from the memory
system they share. On FAUST_r (``-k zoomout``, needs ../shared/data), the same for one
ZoomOut pair, WKS + ``fmap+zoomout`` without and with the descriptor term (whose steps
add the descriptors' 95 MiB of scores kept for the run), warm: how much of a worker's
slowdown beside another is the matcher's own.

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


#: The FAUST_r pair of tests/benchmarks/test_bench_matching.py's GEMM-bound benchmark.
PAIR = ("tr_reg_086", "tr_reg_089")


def _zoomout_pair(queue, folder: str, weight: float) -> None:
    """Best CPU seconds of 3 runs of WKS + fmap+zoomout (descriptor weight ``weight``) on
    :data:`PAIR`, after one untimed run (the shapes' operator terms and cells memoised,
    as for a cell's later pairs), and the map's checksum."""
    from pathlib import Path

    from threadpoolctl import threadpool_limits

    from shapebench.descriptors.registry import make_descriptor
    from shapebench.geometry.io import read_mesh
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.base import MatchInput
    from shapebench.matching.registry import make_matcher

    with threadpool_limits(1):
        sides = []
        for name in PAIR:
            shape = read_mesh(Path(folder) / f"{name}.off")
            spectrum = compute_spectrum(shape, k=200)
            wks = make_descriptor("wks").compute_from_spectrum(spectrum)
            sides.append(MatchInput(shape, wks, lambda s=spectrum: s, None))
        matcher = make_matcher("fmap+zoomout", **{"zoomout.descriptor_weight": weight})
        target = matcher.match(*sides).target
        best = float("inf")
        for _ in range(3):
            start = time.process_time()
            matcher.match(*sides)
            best = min(best, time.process_time() - start)
    queue.put((best, int(np.sum(target * np.arange(len(target)) % 9973))))


def _alone_and_side_by_side(work, *args) -> tuple[object, list[object]]:
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    process = context.Process(target=work, args=(queue, *args))
    process.start()
    process.join()
    alone = queue.get()
    pair = [context.Process(target=work, args=(queue, *args)) for _ in range(2)]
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


@pytest.mark.realdata
@pytest.mark.skipif((multiprocessing.cpu_count() or 1) < 2, reason="needs two cores")
def test_bench_zoomout_pairs_side_by_side(data_root, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    folder = str(data_root / "SGA18" / "FAUST" / "vtx_5k")
    ratios = {}
    for label, weight in (("fmap+zoomout", 0.0), ("fmap+zoomout, descriptor term", 1.0)):
        (alone, checksum), two = _alone_and_side_by_side(_zoomout_pair, folder, weight)
        assert [c for _, c in two] == [checksum, checksum]  # the same map in every process
        ratios[label] = float(np.mean([t for t, _ in two])) / alone
        print(f"\n{label}: alone {alone:.3f} CPU s, side by side {two[0][0]:.3f} and "
              f"{two[1][0]:.3f} (x{ratios[label]:.2f})")
