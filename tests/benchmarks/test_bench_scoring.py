"""Speed of ``shapebench score``: all 190 FAUST_r pairs of one method, one protocol.

Run explicitly (benchmarks are not collected by default; needs the real data)::

    OMP_NUM_THREADS=1 SHAPEBENCH_DATA=../shared/data python -m pytest \\
        tests/benchmarks/test_bench_scoring.py --benchmark-only -s

Goals (issue 25): the 190 unordered test pairs under ``attentivefmaps``, maps given as
``SOURCE-TARGET.npy`` files, scored end to end by the command (a fresh process: dataset
loading, the run directory, the tables) in

* at most 10 minutes the first time, with an empty cache (the 20 symmetrised fast-marching
  matrices computed, ``--jobs`` = the available cores);
* at most 3 minutes with the geodesics cached (the same command again, same cache).

``test_score_with_a_warm_cache`` times the cached case alone, for any protocol, with the
cache named by ``SHAPEBENCH_BENCH_CACHE`` (skipped without it), e.g. the user's cache
after a run has computed the matrices::

    SHAPEBENCH_BENCH_CACHE=~/.cache/shapebench SHAPEBENCH_DATA=../shared/data \
        python -m pytest tests/benchmarks/test_bench_scoring.py -k warm --benchmark-only -s

The maps are the ground truth with 30% of the vertices sent to random vertices (the
time does not depend on the maps). Wall and CPU times are printed (the goals are wall
times on 2 cores; on a shared machine the CPU time says what the command itself cost), with
the load average: quote it beside any number.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

COLD_GOAL_S = 600.0
WARM_GOAL_S = 180.0


def _maps(folder: Path, data_root: Path, protocol: str) -> Path:
    from shapebench.datasets.registry import load_dataset
    from shapebench.evaluation.map_scoring import protocol_pairs

    dataset = load_dataset("faust_r", root=str(data_root), progress=False)
    rng = np.random.default_rng(0)
    pairs = protocol_pairs(protocol, dataset)
    for s, t in pairs:
        a, b = dataset[s], dataset[t]
        m = rng.integers(0, b.shape.n_vertices, a.shape.n_vertices)
        keep = rng.random(a.shape.n_vertices) > 0.3
        truth = np.full(a.shape.n_vertices, -1)
        truth[a.template_to_vertex] = b.template_to_vertex
        keep &= truth >= 0
        m[keep] = truth[keep]
        np.save(folder / f"{s}-{t}.npy", m)
    return folder


@pytest.fixture(scope="module")
def maps_dir(tmp_path_factory, data_root):
    folder = _maps(tmp_path_factory.mktemp("maps"), data_root, "attentivefmaps")
    assert len(list(folder.glob("*.npy"))) == 190
    return folder


def _score(maps: Path, out: Path, data_root: Path, cache: Path,
           protocol: str = "attentivefmaps") -> float:
    env = {**os.environ, "SHAPEBENCH_CACHE": str(cache), "OMP_NUM_THREADS": "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "shapebench", "score", str(maps),
                           "--dataset", "faust_r", "--data-root", str(data_root),
                           "--protocol", protocol, "--out", str(out), "--quiet"],
                          env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{protocol}: mean geodesic error" in done.stdout
    print(done.stdout.strip())
    print(f"wall {seconds:.1f} s, CPU {cpu:.1f} s (the command and its workers)")
    return seconds


def test_score_190_faust_r_pairs_cold_then_cached(benchmark, maps_dir, data_root, tmp_path):
    cache = tmp_path / "cache"
    cold = _score(maps_dir, tmp_path / "cold", data_root, cache)
    warm = benchmark.pedantic(_score, args=(maps_dir, tmp_path / "warm", data_root, cache),
                              rounds=1, iterations=1)
    print(f"shapebench score, 190 FAUST_r pairs, attentivefmaps: cold {cold:.0f} s "
          f"(goal {COLD_GOAL_S:.0f}), cached {warm:.0f} s (goal {WARM_GOAL_S:.0f}), "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}")
    assert warm <= WARM_GOAL_S
    assert cold <= COLD_GOAL_S


@pytest.mark.parametrize("protocol", ["attentivefmaps", "ulrssm"])
def test_score_with_a_warm_cache(benchmark, data_root, tmp_path, protocol):
    cache = os.environ.get("SHAPEBENCH_BENCH_CACHE")
    if not cache:
        pytest.skip("set SHAPEBENCH_BENCH_CACHE to a cache holding the geodesic matrices")
    (tmp_path / "maps").mkdir()
    maps = _maps(tmp_path / "maps", data_root, protocol)
    seconds = benchmark.pedantic(_score, args=(maps, tmp_path / "out", data_root,
                                               Path(cache).expanduser(), protocol),
                                 rounds=1, iterations=1)
    n = len(list(maps.glob("*.npy")))
    print(f"shapebench score, {n} FAUST_r pairs, {protocol}, warm cache: {seconds:.0f} s "
          f"(goal {WARM_GOAL_S:.0f} for 190 pairs), load average {os.getloadavg()[0]:.1f}")
    assert seconds <= WARM_GOAL_S * n / 190
