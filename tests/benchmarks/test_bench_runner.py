"""Wall time of README's main command, ``shapebench run``, cold cache (issue 14).

Run explicitly (benchmarks are not collected by default; about 20 minutes on 2 cores)::

    python -m pytest tests/benchmarks/test_bench_runner.py -s

Each run prints its wall and CPU seconds and the CPU seconds of each stage (the run's
``cpu-time`` timing rows), which say where the time goes even on a loaded machine.
Each run is a fresh process with a fresh, empty cache (``SHAPEBENCH_CACHE`` in a temporary
folder) and a fresh ``--out``, on the quick matrix (``configs/quick.toml``, the built-in
synthetic data), so nothing is reused between the two. Goals (issue 27): ``--jobs 1`` (README's
command as written) in <= 5 minutes, and ``--jobs 2`` in <= 3 minutes (1.6x faster than
``--jobs 1``).
The times, the speed-up and the machine's CPU are printed; the wall time of each run
is also in its ``run.json`` (``wall_seconds``). ``SHAPEBENCH_BENCH_JOBS=1`` (or ``=2``)
runs only that one (its goal checked alone; the speed-up needs both).
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

GOAL_S = 300.0
GOAL_SPEEDUP = 1.6
GOAL_JOBS2_S = 180.0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def stage_cpu_seconds(run_dir: Path) -> dict[str, float]:
    """CPU seconds by stage of a run (``cpu-time`` rows of ``timings.parquet``; every
    shared row is one computation, a cache miss, so all count; a fit once): where the
    time goes, load or not."""
    import pandas as pd

    timings = pd.read_parquet(run_dir / "timings.parquet")
    timings = timings[timings["device"] == "cpu-time"]
    shared = timings["stage"].str.startswith("shared:")
    fits = timings["stage"] == "descriptor_fit"
    parts = [timings[~shared & ~fits & (timings["stage"] != "cell_total")],
             timings[shared],
             timings[fits & (timings["descriptor"] != "-")].drop_duplicates(["descriptor"]),
             timings[fits & (timings["descriptor"] == "-")]]  # methods: a fit in each cell
    whole = pd.concat(parts)
    fit_of = whole["descriptor"].where(whole["descriptor"] != "-", whole["matcher"]).astype(str)
    whole = whole.assign(stage=whole["stage"].where(whole["stage"] != "descriptor_fit",
                                                    "fit:" + fit_of))
    return whole.groupby("stage")["seconds"].sum().round(1).sort_values(ascending=False).to_dict()


def _run(tmp_path: Path, jobs: int, tag: str = "") -> float:
    out, cache = tmp_path / f"jobs{jobs}{tag}", tmp_path / f"cache{jobs}{tag}"
    env = {**os.environ, "SHAPEBENCH_CACHE": str(cache)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "shapebench", "run", "--out", str(out),
                           "--jobs", str(jobs)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads((out / "run.json").read_text())
    print(f"\nshapebench run --jobs {jobs}{tag}: {wall:.1f} s wall, {cpu:.1f} s CPU (run.json: "
          f"{meta.get('wall_seconds')} s; threads {meta.get('threads', {}).get('threads_per_job')} "
          f"per job; load {os.getloadavg()[0]:.1f})\nCPU seconds by stage: "
          f"{stage_cpu_seconds(out)}", flush=True)
    return wall


@pytest.mark.slow
def test_bench_readme_run_cold_cache(tmp_path):
    wanted = [int(j) for j in os.environ.get("SHAPEBENCH_BENCH_JOBS", "1,2").split(",")]
    walls = {jobs: _run(tmp_path, jobs) for jobs in wanted}
    line = ", ".join(f"--jobs {j} {w:.1f} s" for j, w in walls.items())
    print(f"\nquick matrix, cold cache, {os.cpu_count()} cores ({_cpu()}): {line}"
          + (f", speed-up {walls[1] / walls[2]:.2f}x (goal >= {GOAL_SPEEDUP}x)"
             if {1, 2} <= set(walls) else "") + f"; goal for --jobs 1 <= {GOAL_S:.0f} s")
    if 1 in walls:
        assert walls[1] <= GOAL_S
    if 2 in walls:
        assert walls[2] <= GOAL_JOBS2_S
    if {1, 2} <= set(walls):
        assert walls[1] / walls[2] >= GOAL_SPEEDUP


def _busy(seconds: float) -> None:  # one core kept busy (a child process)
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


@pytest.mark.slow
def test_bench_quick_matrix_beside_a_busy_core(tmp_path):
    """Issue 27: the quick matrix ``--jobs 1`` on a quiet machine and again beside one
    busy core (another process spinning). With the threads capped to the free cores the
    second is not the 2-14x slower run of oversubscribed pools; printed side by side."""
    import multiprocessing as mp

    quiet = _run(tmp_path, 1, "-quiet")
    spinner = mp.get_context("spawn").Process(target=_busy, args=(3 * quiet + 600,), daemon=True)
    spinner.start()
    try:
        busy = _run(tmp_path, 1, "-busy")
    finally:
        spinner.kill()
    print(f"\nquick matrix --jobs 1: quiet {quiet:.1f} s, beside a busy core {busy:.1f} s "
          f"({busy / quiet:.2f}x)")
