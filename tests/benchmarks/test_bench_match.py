"""``shapebench match`` with ground-truth evaluation on one FAUST_r pair, cold and warm (issue 27).

Run explicitly (needs the real data; a few minutes on a loaded machine)::

    SHAPEBENCH_DATA=/work/shared/data python -m pytest tests/benchmarks/test_bench_match.py -s

The pair is FAUST_r ``tr_reg_086 -> tr_reg_089`` (5,001 and 5,000 vertices), descriptor
``wks``, matcher ``fmap+zoomout`` (the command's defaults), scored at the runner's default
1,000 query points. Each call is a fresh process:

- ``cold``: an empty cache (``SHAPEBENCH_CACHE`` in a temporary folder): both spectra, both
  descriptors, the point map, the geodesic rows of the queries and the target's diameter
  are computed;
- ``warm``: the same command again (everything from the cache, as a re-run is);
- ``warm, map recomputed``: ``--no-map-cache``: only the matcher runs again.

Goals (issue 27, two quiet cores): cold <= 15 s, warm <= 3 s. Wall and CPU seconds
(user + system of the child, which says what the call costs on a loaded machine) are
printed; the goals are checked on wall time unless ``SHAPEBENCH_BENCH_CPU=1`` (a shared
machine: the CPU seconds are then compared with the goals instead, stated as such).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

GOAL_COLD_S = 15.0
GOAL_WARM_S = 3.0


def _call(args: list[str], cache: Path) -> tuple[float, float, str]:
    env = {**os.environ, "SHAPEBENCH_CACHE": str(cache)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "shapebench", "-v", "match", *args], env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert proc.returncode == 0, proc.stderr[-3000:]
    took = [line for line in proc.stderr.splitlines() if "shapebench.cli.match" in line]
    return wall, cpu, proc.stdout + "\n".join(took)


@pytest.mark.slow
def test_bench_match_faust_r_pair_cold_and_warm(data_root, tmp_path):
    folder = data_root / "SGA18" / "FAUST" / "vtx_5k"
    if not (folder / "tr_reg_086.off").is_file():
        pytest.skip("FAUST_r not found")
    args = [str(folder / "tr_reg_086.off"), str(folder / "tr_reg_089.off"),
            "--gt-a", str(folder / "corres" / "tr_reg_086.vts"),
            "--gt-b", str(folder / "corres" / "tr_reg_089.vts"), "--out", str(tmp_path / "map.npy")]
    cache = tmp_path / "cache"
    runs = {"cold": _call(args, cache), "warm": _call(args, cache),
            "warm, map recomputed": _call([*args, "--no-map-cache"], cache)}
    for name, (wall, cpu, stdout) in runs.items():
        print(f"\nmatch {name}: {wall:.2f} s wall, {cpu:.2f} s CPU (load {os.getloadavg()[0]:.1f})"
              f"\n{stdout.strip()}", flush=True)
    scores = [[line for line in r[2].splitlines() if "mean error" in line] for r in runs.values()]
    assert scores[0] == scores[1] == scores[2] and len(scores[0]) == 2  # the same scores
    use_cpu = os.environ.get("SHAPEBENCH_BENCH_CPU") == "1"
    pick = 1 if use_cpu else 0
    what = "CPU" if use_cpu else "wall"
    print(f"\ngoals ({what} seconds): cold {runs['cold'][pick]:.1f} <= {GOAL_COLD_S}, "
          f"warm {runs['warm'][pick]:.1f} <= {GOAL_WARM_S}")
    assert runs["cold"][pick] <= GOAL_COLD_S
    assert runs["warm"][pick] <= GOAL_WARM_S
