"""Wall time of README's main command, ``shapebench run``, cold cache (issue 14).

Run explicitly (benchmarks are not collected by default; about 20 minutes on 2 cores)::

    python -m pytest tests/benchmarks/test_bench_runner.py -s

Each run is a fresh process with a fresh, empty cache (``SHAPEBENCH_CACHE`` in a temporary
folder) and a fresh ``--out``, on the quick matrix (``configs/quick.toml``, the built-in
synthetic data), so nothing is reused between the two. Goals (issue 14): ``--jobs 1`` (README's
command as written) in <= 5 minutes, and ``--jobs 2`` at least 1.6x faster than ``--jobs 1``.
The times, the speed-up and the machine's CPU are printed; the wall time of each run
is also in its ``run.json`` (``wall_seconds``). ``SHAPEBENCH_BENCH_JOBS=1`` (or ``=2``)
runs only that one (its goal checked alone; the speed-up needs both).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import pytest

GOAL_S = 300.0
GOAL_SPEEDUP = 1.6


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _run(tmp_path: Path, jobs: int) -> float:
    out, cache = tmp_path / f"jobs{jobs}", tmp_path / f"cache{jobs}"
    env = {**os.environ, "SHAPEBENCH_CACHE": str(cache)}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "shapebench", "run", "--out", str(out),
                           "--jobs", str(jobs)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr[-3000:]
    recorded = json.loads((out / "run.json").read_text()).get("wall_seconds")
    print(f"\nshapebench run --jobs {jobs}: {wall:.1f} s wall (run.json: {recorded} s)", flush=True)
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
    if {1, 2} <= set(walls):
        assert walls[1] / walls[2] >= GOAL_SPEEDUP
