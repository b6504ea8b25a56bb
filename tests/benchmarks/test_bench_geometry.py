"""Speed of the geometry core: spectra (vs a bare eigsh) and all-pairs fast marching.

Run explicitly (benchmarks are not collected by default)::

    OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_geometry.py \
        --benchmark-only -s

Goals checked here:

* ``compute_spectrum(k=200, cache=False)`` within 1.3x of a bare
  ``scipy.sparse.linalg.eigsh(L, 200, M, sigma=-0.01)`` on the same mesh: the two are
  timed alternately, three rounds each, and their fastest rounds compared in CPU time
  (wall time is reported too), because the machine is shared and single wall timings
  vary by 2x;
* all-pairs fast marching on a 5,000-vertex FAUST_r mesh under 60 s of one core and under
  1 GB peak memory (CPU time and peak resident set size of a fresh process that does only
  that; its wall time is reported too, and equals the CPU time on an otherwise idle core);
* the fast-marching kernel (``shapebench.geometry.fast_marching``) at most 0.5x the CPU
  time of potpourri3d's ``MeshFastMarchingDistanceSolver`` (the same scheme, one source a
  call) on the same 1,000 sources of that mesh, timed alternately, five rounds each, the
  fastest compared; the distances equal to 1e-12 relative (``-k fmm_kernel``).

Meshes: FAUST_r ``tr_reg_000`` (4,999 vertices; skipped without the real data) and TOSCA
``centaur0`` decimated to ~12,500 vertices (a synthetic 12,500-vertex torus without the
real data). BLAS is limited to one thread.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as sla
from threadpoolctl import threadpool_limits

from shapebench.geometry.laplacian import laplacian
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import compute_spectrum

FAUST_MESH = Path("SGA18/FAUST/vtx_5k/tr_reg_000.off")
CENTAUR_MESH = Path("TOSCA_hires/centaur0.off")
SPECTRUM_RATIO_GOAL = 1.3
FMM_SECONDS_GOAL = 60.0
FMM_PEAK_BYTES_GOAL = 1 << 30
FMM_KERNEL_RATIO_GOAL = 0.5


def _read_off(path: Path) -> Shape:
    """The project's reader if present, else a minimal ASCII OFF reader."""
    try:
        from shapebench.geometry.io import read_mesh
    except ImportError:  # pragma: no cover - io.py is part of the project
        tokens = path.read_text().split()
        if tokens[0] != "OFF":
            raise ValueError(f"{path}: not an OFF file") from None
        nv, nf = int(tokens[1]), int(tokens[2])
        v = np.array(tokens[4:4 + 3 * nv], dtype=np.float64).reshape(nv, 3)
        f = np.array(tokens[4 + 3 * nv:4 + 3 * nv + 4 * nf], dtype=np.int64).reshape(nf, 4)
        return Shape(v, f[:, 1:], name=path.stem, source=str(path))
    return read_mesh(path, validate=False)


def _data_root(request) -> Path | None:
    try:
        return request.getfixturevalue("data_root")
    except pytest.skip.Exception:
        return None


def _torus(n_major: int = 125, n_minor: int = 100, R: float = 1.0, r: float = 0.35) -> Shape:
    u, w = np.meshgrid(np.arange(n_major) * 2 * np.pi / n_major,
                       np.arange(n_minor) * 2 * np.pi / n_minor, indexing="ij")
    v = np.stack([(R + r * np.cos(w)) * np.cos(u), (R + r * np.cos(w)) * np.sin(u),
                  r * np.sin(w)], axis=-1).reshape(-1, 3)
    idx = np.arange(n_major * n_minor).reshape(n_major, n_minor)
    a, b = idx, np.roll(idx, -1, axis=0)
    c, d = np.roll(b, -1, axis=1), np.roll(a, -1, axis=1)
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                        np.stack([a, c, d], -1).reshape(-1, 3)])
    return Shape(v, f, name="torus12500", source="synthetic:torus")


@pytest.fixture(scope="module")
def faust_5k(request) -> Shape:
    root = _data_root(request)
    if root is None or not (root / FAUST_MESH).exists():
        pytest.skip(f"{FAUST_MESH} not found")
    return _read_off(root / FAUST_MESH)


@pytest.fixture(scope="module")
def mesh_12k(request) -> Shape:
    root = _data_root(request)
    if root is None or not (root / CENTAUR_MESH).exists():
        return _torus()
    import pymeshlab

    centaur = _read_off(root / CENTAUR_MESH)
    meshset = pymeshlab.MeshSet()
    meshset.add_mesh(pymeshlab.Mesh(centaur.vertices, centaur.faces))
    meshset.meshing_decimation_quadric_edge_collapse(targetfacenum=25000, preservetopology=True,
                                                     preserveboundary=True)
    m = meshset.current_mesh()
    return Shape(m.vertex_matrix(), m.face_matrix(), name="centaur0-12k",
                 source=f"{root / CENTAUR_MESH} decimated")


@pytest.mark.parametrize("mesh_name", ["faust_5k", "mesh_12k"])
def test_spectrum_k200_vs_bare_eigsh(benchmark, request, mesh_name):
    shape: Shape = request.getfixturevalue(mesh_name)
    L, M = laplacian(shape.vertices, shape.faces)
    bare_wall: list[float] = []
    bare_cpu: list[float] = []
    ours_cpu: list[float] = []

    def time_bare_eigsh():  # pedantic's setup: runs (untimed) before each timed round
        wall, cpu = time.perf_counter(), time.process_time()
        sla.eigsh(L, 200, M, sigma=-0.01)
        bare_cpu.append(time.process_time() - cpu)
        bare_wall.append(time.perf_counter() - wall)

    def ours():
        cpu = time.process_time()
        spectrum = compute_spectrum(shape, k=200, cache=False)
        ours_cpu.append(time.process_time() - cpu)
        return spectrum

    with threadpool_limits(limits=1):
        spectrum = benchmark.pedantic(ours, setup=time_bare_eigsh, rounds=3, iterations=1)
    wall_ratio = benchmark.stats.stats.min / min(bare_wall)
    cpu_ratio = min(ours_cpu) / min(bare_cpu)
    benchmark.extra_info.update({
        "n_vertices": shape.n_vertices, "solver": spectrum.solver,
        "bare_eigsh_wall_s": bare_wall, "bare_eigsh_cpu_s": bare_cpu, "ours_cpu_s": ours_cpu,
        "wall_ratio_min": wall_ratio, "cpu_ratio_min": cpu_ratio})
    print(f"\n{shape.name} ({shape.n_vertices} vertices), fastest of 3 alternating rounds: "
          f"compute_spectrum {benchmark.stats.stats.min:.2f} s wall / {min(ours_cpu):.2f} s CPU, "
          f"bare eigsh {min(bare_wall):.2f} s wall / {min(bare_cpu):.2f} s CPU; "
          f"ratio {wall_ratio:.2f} wall, {cpu_ratio:.2f} CPU")
    assert spectrum.k == 200
    # CPU time, not wall time: other jobs on the shared machine skew single wall timings.
    assert cpu_ratio < SPECTRUM_RATIO_GOAL


_FMM_CHILD = textwrap.dedent("""
    import json, resource, sys, time
    from pathlib import Path
    sys.path.insert(0, {test_dir!r})
    from test_bench_geometry import _read_off
    from shapebench.geometry.geodesics import all_pairs
    shape = _read_off(Path({path!r}))
    def cpu():
        usage = resource.getrusage(resource.RUSAGE_SELF)
        return usage.ru_utime + usage.ru_stime
    start, start_cpu = time.perf_counter(), cpu()
    D = all_pairs(shape, "fmm", cache=False, progress=False)
    seconds, cpu_seconds = time.perf_counter() - start, cpu() - start_cpu
    print(json.dumps({{"seconds": seconds, "cpu_seconds": cpu_seconds,
                      "n": shape.n_vertices, "shape": list(D.shape),
                      "max": float(D.max()),
                      "maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}}))
""")


def test_all_pairs_fmm_5k(benchmark, faust_5k):
    """All-pairs FMM in a fresh process, so that its peak RSS is this computation's alone."""
    path = Path(faust_5k.source)
    script = _FMM_CHILD.format(test_dir=str(Path(__file__).parent), path=str(path))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "SHAPEBENCH_CACHE": "off"}
    report: dict = {}

    def run_child():
        out = subprocess.run([sys.executable, "-c", script], env=env, check=True,
                             capture_output=True, text=True)
        report.update(json.loads(out.stdout.strip().splitlines()[-1]))

    benchmark.pedantic(run_child, rounds=1, iterations=1)
    benchmark.extra_info.update(report)
    print(f"\nall-pairs FMM on {faust_5k.name} ({report['n']} vertices): "
          f"{report['seconds']:.1f} s wall in all_pairs "
          f"({benchmark.stats.stats.min:.1f} s with process start), "
          f"{report['cpu_seconds']:.1f} s CPU, "
          f"peak RSS {report['maxrss_bytes'] / 2**20:.0f} MiB")
    assert report["shape"] == [faust_5k.n_vertices] * 2
    assert 0 < report["max"] < np.inf
    # The goal is for one core of this 2-core machine. Helpers and CI jobs share it, so
    # the check is on the CPU time the computation used (its wall time on a free core);
    # the wall time is reported beside it.
    assert report["cpu_seconds"] < FMM_SECONDS_GOAL
    assert report["maxrss_bytes"] < FMM_PEAK_BYTES_GOAL


def test_fmm_kernel_against_potpourri3d(benchmark, faust_5k):
    """The project's fast marching against potpourri3d's on the same sources, one thread."""
    import potpourri3d as pp3d

    from shapebench.geometry.fast_marching import FastMarchingTables

    V, F = faust_5k.vertices, faust_5k.faces
    sources = np.linspace(0, faust_5k.n_vertices - 1, 1000).astype(np.int64)
    tables = FastMarchingTables.from_mesh(V, F)
    tables.distances(sources[:2])  # compiled (or loaded from numba's cache) before timing
    solver = pp3d.MeshFastMarchingDistanceSolver(V, F)
    peer_cpu: list[float] = []
    ours_cpu: list[float] = []
    reference: list[np.ndarray] = []

    def time_potpourri3d():  # pedantic's setup: runs (untimed) before each timed round
        cpu = time.process_time()
        D = np.stack([solver.compute_distance([[(int(s), [])]]) for s in sources])
        peer_cpu.append(time.process_time() - cpu)
        reference[:] = [D]

    def ours():
        cpu = time.process_time()
        D = tables.distances(sources)
        ours_cpu.append(time.process_time() - cpu)
        return D

    D = benchmark.pedantic(ours, setup=time_potpourri3d, rounds=5, iterations=1)
    ratio = min(ours_cpu) / min(peer_cpu)
    benchmark.extra_info.update({"n_vertices": faust_5k.n_vertices, "n_sources": sources.size,
                                 "potpourri3d_cpu_s": peer_cpu, "ours_cpu_s": ours_cpu,
                                 "cpu_ratio_min": ratio})
    print(f"\nfast marching on {faust_5k.name} ({faust_5k.n_vertices} vertices), "
          f"{sources.size} sources, fastest of 5 alternating rounds: ours {min(ours_cpu):.2f} "
          f"CPU s ({min(ours_cpu) / sources.size * 1e3:.2f} ms a source), potpourri3d "
          f"{min(peer_cpu):.2f} CPU s; ratio {ratio:.2f} (goal <= {FMM_KERNEL_RATIO_GOAL})")
    np.testing.assert_allclose(D, reference[0], rtol=1e-12, atol=1e-14)
    assert ratio <= FMM_KERNEL_RATIO_GOAL
