"""Speed of the report's mesh rendering on 5K-vertex meshes.

Run explicitly (benchmarks are not collected by default)::

    OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_report.py --benchmark-only -s

The mesh is FAUST_r ``tr_reg_000`` (4,999 vertices, 9,994 faces) when the real data is
there, else an icosphere(5) (10,242 vertices, 20,480 faces: twice the work). Goals (one
BLAS thread), set at about 2-3x the times measured on the development machine (a shared
2-core box), to catch regressions (mplot3d, per-face Python loops), not to rank hardware:

* ``draw_mesh`` of a coloured 5K-vertex mesh and rendering it to a PNG: under 1.2 s;
* visibility of 100 points (the matches figure's occlusion test): under 0.15 s;
* the report of two runs with 20 series (3 descriptors x 2 matchers + RF, each run; the
  runs differ in a descriptor parameter), every figure (a matches figure per matcher cell
  with its best, median and worst pair) and the 3D view: under 30 s.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from shapebench.reports.meshplot import choose_view, draw_mesh, visible_vertices  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def mesh():
    root = Path(os.environ.get("SHAPEBENCH_DATA") or Path(__file__).resolve().parents[3] / "shared" / "data")
    path = root / "SGA18" / "FAUST" / "vtx_5k" / "tr_reg_000.off"
    if path.is_file():
        from shapebench.geometry.io import read_mesh

        shape = read_mesh(path)
    else:
        from shapebench.geometry.primitives import icosphere

        shape = icosphere(5)
    return shape.vertices, shape.faces


def _check(benchmark, goal_s: float) -> None:
    best = benchmark.stats.stats.min
    print(f"\n{benchmark.name}: best {best:.3f} s (goal < {goal_s} s)")
    assert best < goal_s


def test_bench_draw_mesh_5k_to_png(benchmark, mesh):
    vertices, faces = mesh
    up, azimuth = choose_view(vertices, "faust")
    values = np.linalg.norm(vertices - vertices[0], axis=1)

    def render() -> int:
        fig, ax = plt.subplots(figsize=(3, 5))
        draw_mesh(ax, vertices, faces, values, up=up, azimuth=azimuth)
        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=110)
        plt.close(fig)
        return buffer.tell()

    size = benchmark.pedantic(render, rounds=3, iterations=1)
    assert size > 10_000  # a real image was written
    _check(benchmark, 1.2)


def test_bench_visibility_100_points(benchmark, mesh):
    vertices, faces = mesh
    index = np.linspace(0, len(vertices) - 1, 100).astype(np.int64)
    seen = benchmark.pedantic(visible_vertices, args=(vertices, faces, index), rounds=3, iterations=1)
    assert 0 < seen.sum() < len(index)  # some points are in front, some behind
    _check(benchmark, 0.15)


TWO_RUN_CONFIG = """
name = "bench-report"
seed = 0
max_queries = 100
[[datasets]]
name = "synthetic"
options = { preset = "tiny" }
n_pairs = 3
[[descriptors]]
name = "hks"
[[descriptors]]
name = "wks"
params = { k = 30 }
[[descriptors]]
name = "xyz"
[[matchers]]
name = "nn"
[[matchers]]
name = "spectral"
[[methods]]
name = "rf"
params = { n_classes = 40, n_estimators = 4 }
"""


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """A tiny run made by ``shapebench run``, and a copy whose configuration says wks ran
    with k = 60 (the report reads results; the numbers need not differ for its speed)."""
    import json
    import shutil

    from shapebench.cli import main

    root = tmp_path_factory.mktemp("bench-report")
    config = root / "a.toml"
    config.write_text(TWO_RUN_CONFIG)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SHAPEBENCH_CACHE", str(root / "cache"))
        assert main(["run", "--config", str(config), "--out", str(root / "a"), "--quiet",
                     "--no-report"]) == 0
    shutil.copytree(root / "a", root / "b")
    meta = json.loads((root / "b" / "run.json").read_text())
    next(d for d in meta["config"]["descriptors"] if d["label"] == "wks")["params"] = {"k": 60}
    (root / "b" / "run.json").write_text(json.dumps(meta))
    return root / "a", root / "b"


def test_bench_report_of_two_runs(benchmark, two_runs, tmp_path):
    from shapebench.reports.report import write_report

    counter = iter(range(100))
    path = benchmark.pedantic(lambda: write_report(list(two_runs), tmp_path / f"r{next(counter)}"),
                              rounds=1, iterations=1)
    html = path.read_text()
    assert "b: wks[k=60] + spectral" in html and 'class="sb-viewer"' in html
    print(f"report.html: {path.stat().st_size / 1e6:.1f} MB")
    _check(benchmark, 30.0)


@pytest.mark.slow
def test_bench_report_command_on_the_quick_run(tmp_path):
    """Issue 28's goal: ``shapebench report runs/quick`` <= 15 s on 2 cores, end to end in a
    fresh process (imports, tables, every figure drawn; the figures in worker processes when
    cores are free: ``shapebench.reports.render``).

    The quick run is ``SHAPEBENCH_BENCH_QUICK_RUN`` (a finished ``shapebench run``
    directory), else one made here first with ``shapebench run --no-report`` (minutes,
    not timed). Three reports are timed; the median is checked, every one printed with its
    CPU seconds and the load average.
    """
    import resource
    import subprocess
    import sys
    import time

    run = os.environ.get("SHAPEBENCH_BENCH_QUICK_RUN")
    if run is None:
        run = tmp_path / "quick"
        subprocess.run([sys.executable, "-m", "shapebench", "run", "--out", str(run), "--no-report",
                        "--quiet"], check=True, env={**os.environ,
                                                     "SHAPEBENCH_CACHE": str(tmp_path / "cache")})
    walls = []
    for i in range(3):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "shapebench", "report", str(run), "--out",
                        str(tmp_path / f"report{i}")], check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
        print(f"\nshapebench report {run}: {walls[-1]:.1f} s wall, {cpu:.1f} s CPU (all processes), "
              f"load {os.getloadavg()[0]:.1f}", flush=True)
    median = sorted(walls)[1]
    print(f"median {median:.1f} s (goal <= 15 s on 2 cores)")
    assert median <= 15.0
