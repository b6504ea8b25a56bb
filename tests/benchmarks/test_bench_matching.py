"""Speed of the matchers and metrics on FAUST-sized problems (5,000 vertices).

Run explicitly (benchmarks are not collected by default)::

    OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_matching.py \
        --benchmark-only -s

Goals checked here (one BLAS thread; synthetic data so they run anywhere):

* nearest-neighbour matching, 5,000 x 5,000 vertices, 128-d descriptors, float64: under
  3 s plain, under 5 s mutual (two passes);
* CMC, exact protocol, 5,000 ground-truth pairs against 5,000 targets: under 2.5 s;
* spectral matching, m = 100 source points, k = 10 candidates (1,000 assignments), with
  the geodesics supplied by a cheap callable (Euclidean rows) so that only the matcher is
  timed: under 2 s;
* ZoomOut 20 -> 100 by 5 on a 5,000-vertex pair with 1,000 sampled rows: under 5 s.

At the arithmetic limit (``-k gemm_bound``, FAUST_r; issue 33, items 1 and 2): WKS +
``fmap+zoomout`` on one 5K pair (086 -> 089), one thread, warm spectra and descriptors.
The bound is the brute-force float32 GEMM + ``argmin`` of every nearest-neighbour step the
exact matcher takes (their shapes recorded from the run), timed in the same test. Goals:
the exact matcher (the default cells kernel) <= 1.0x the bound on a cold pair; the sampled
ZoomOut (``sampling = "fps_regions"``, 2,000 samples, within 2 % of the exact matcher's
mean error) <= 0.25x it on a pair of a cell (its shapes' operator terms and samples
already computed, as for every pair after a shape's first in the runner). Printed beside
them: today's kernel (``nn_kernel = "blocks"``) and its ratio to the fused one.
``-k kept_for_the_run``: the descriptor term of ``fmap+zoomout-desc`` with its scores kept
for the run against the concatenated embedding, the same map, never slower (<= 1.05x).

On FAUST_r (``-k faust``, needs ../shared/data; issue 11): WKS + ``fmap+zoomout`` on 20
published test pairs of shapes 80-99, mean error / sqrt(area) <= 0.015 and >= 95 % of the
points within 0.05; ``nn+zoomout`` never worse on average than ``nn`` (HKS, WKS); the
issue's 5-pair table against pyFM; time per pair against pyFM's ``fit`` +
``zoomout_refine``, side by side.

The goals are set at about 2-3x the times measured on the development machine (a shared
2-core box), to catch regressions such as an accidental dense ``(n k)^2`` matrix or an
unchunked ``n x n`` distance matrix, not to rank hardware.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from threadpoolctl import threadpool_limits

from shapebench.matching.cmc import cmc_exact
from shapebench.matching.nn import nearest_neighbor_match
from shapebench.matching.spectral import spectral_match
from shapebench.matching.zoomout import zoomout

N = 5000


@pytest.fixture(autouse=True)
def _one_thread():
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def descriptors():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((N, 128)).astype(np.float32)
    perm = rng.permutation(N)
    y = (x + 0.3 * rng.standard_normal(x.shape).astype(np.float32))[perm]
    return x, y, np.argsort(perm)


def _check(benchmark, goal_s: float) -> None:
    best = benchmark.stats.stats.min
    print(f"\n{benchmark.name}: best {best:.3f} s (goal < {goal_s} s)")
    assert best < goal_s


@pytest.mark.parametrize("mutual", [False, True])
def test_bench_nn_5k(benchmark, descriptors, mutual):
    x, y, truth = descriptors
    match = benchmark.pedantic(nearest_neighbor_match, args=(x, y), kwargs={"mutual": mutual},
                               rounds=3, iterations=1)
    assert np.mean(match.target == truth) > 0.99  # the work was real
    _check(benchmark, 5.0 if mutual else 3.0)


def test_bench_cmc_5k(benchmark, descriptors):
    x, y, truth = descriptors
    gt = np.stack([np.arange(N), truth], axis=1)
    result = benchmark.pedantic(cmc_exact, args=(x, y, gt), rounds=3, iterations=1)
    assert result.cmc[0] > 0.99
    _check(benchmark, 2.5)


def test_bench_spectral_m100_k10(benchmark):
    rng = np.random.default_rng(1)
    pts = rng.standard_normal((N, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    perm = rng.permutation(N)
    tgt_pts = pts[perm]
    truth = np.argsort(perm)
    feat = np.concatenate([pts, np.sin(4 * pts)], axis=1)
    fx = feat + 0.05 * rng.standard_normal(feat.shape)
    fy = (feat + 0.05 * rng.standard_normal(feat.shape))[perm]
    src = rng.choice(N, 100, replace=False)

    def rows_x(s):
        return cdist(pts[s], pts)

    def rows_y(s):
        return cdist(tgt_pts[s], tgt_pts)

    result = benchmark.pedantic(spectral_match, args=(fx, fy, src, rows_x, rows_y),
                                kwargs={"k": 10, "sigma": 0.05}, rounds=3, iterations=1)
    assert result.params["n_assignments"] == 1000
    assert np.mean(result.target == truth[result.source]) > 0.8
    _check(benchmark, 2.0)


def test_bench_zoomout_5k(benchmark):
    rng = np.random.default_rng(2)
    q, _ = np.linalg.qr(rng.standard_normal((N, 100)))
    evecs_x = q * np.sqrt(N)  # orthonormal columns under the uniform mass 1/N
    perm = rng.permutation(N)
    evecs_y = evecs_x[perm]
    truth = np.argsort(perm)
    noisy = np.where(rng.random(N) < 0.5, truth, rng.integers(0, N, N))
    result = benchmark.pedantic(zoomout, args=(evecs_x, evecs_y, 20, 100, 5),
                                kwargs={"point_map": noisy, "mass_source": np.full(N, 1.0 / N),
                                        "n_samples": 1000, "progress": False},
                                rounds=2, iterations=1)
    assert np.mean(result.point_map == truth) > 0.99
    _check(benchmark, 5.0)


# -- FAUST_r: accuracy goals and time against pyFM (issue 11) ----------------------------
# Run:  OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_matching.py -k faust -s
# (needs ../shared/data; pyFM from the dev extra for the side-by-side rows).
ISSUE_PAIRS = (("tr_reg_086", "tr_reg_089"), ("tr_reg_083", "tr_reg_086"),
               ("tr_reg_080", "tr_reg_084"), ("tr_reg_088", "tr_reg_089"),
               ("tr_reg_082", "tr_reg_084"))


def _faust_pairs(data_root, n: int, seed: int = 0) -> list[tuple[str, str]]:
    """``n`` of the published FAUST_r test pairs whose shapes are both in 80-99 (seeded)."""
    from shapebench.datasets.vts import read_pairs

    pairs = [p for p in read_pairs(data_root / "SGA18" / "FAUST" / "test_pairs.txt")
             if all(int(s[-3:]) >= 80 for s in p)]
    pick = np.random.default_rng(seed).choice(len(pairs), n, replace=False)
    return [pairs[i] for i in sorted(pick)]


class _Faust:
    """FAUST_r shapes, spectra (k = 200), ground truth and heat-method geodesics, memoised."""

    def __init__(self, root):
        self.folder = root / "SGA18" / "FAUST" / "vtx_5k"
        self.cache: dict = {}

    def get(self, name):
        if name not in self.cache:
            from shapebench.datasets.vts import read_vts
            from shapebench.geometry.io import read_mesh
            from shapebench.geometry.spectrum import compute_spectrum

            shape = read_mesh(self.folder / f"{name}.off")
            gt = read_vts(self.folder / "corres" / f"{name}.vts", n_vertices=shape.n_vertices)
            self.cache[name] = {"shape": shape, "spectrum": compute_spectrum(shape, k=200), "gt": gt}
        return self.cache[name]

    def rows(self, name):
        entry = self.get(name)
        if "rows" not in entry:
            from shapebench.geometry.geodesics import GeodesicSolver

            result = GeodesicSolver(entry["shape"], "heat").distances(entry["gt"])
            entry["rows"], entry["solver"] = result.distances, result.solver
        return entry["rows"]

    def errors(self, a, b, point_map, sample: int | None = None) -> np.ndarray:
        """Geodesic error / sqrt(area(B)) at the ground-truth points of the pair (all, or the
        ``sample`` template points picked by farthest-point sampling on the template order)."""
        ea, eb = self.get(a), self.get(b)
        if sample is None:
            rows, keep = self.rows(b), np.arange(len(eb["gt"]))
        else:
            keep = self.sample(sample)
            rows = self.sampled_rows(b, keep)
        return rows[np.arange(len(keep)), point_map[ea["gt"][keep]]] / np.sqrt(eb["shape"].area)

    def sample(self, n: int) -> np.ndarray:
        """``n`` template points, Euclidean FPS on shape 080 (the same for every pair)."""
        from shapebench.geometry.sampling import farthest_points

        ref = self.get("tr_reg_080")
        return np.sort(farthest_points(ref["shape"].vertices[ref["gt"]], n))

    def sampled_rows(self, name, keep, symmetric: bool = False):
        """Heat-method geodesics from the ground-truth (or, ``symmetric``, the left-right
        mirrored ground-truth) points ``keep`` of ``name``: ``(len(keep), n_vertices)``."""
        entry = self.get(name)
        key = f"{'sym' if symmetric else ''}rows{len(keep)}"
        if key not in entry:
            from shapebench.geometry.geodesics import GeodesicSolver

            result = GeodesicSolver(entry["shape"], "heat").distances(
                self.symmetric_gt(name)[keep] if symmetric else entry["gt"][keep])
            entry[key], entry["solver"] = result.distances, result.solver
        return entry[key]

    def symmetric_gt(self, name) -> np.ndarray:
        """``NAME.sym.vts``: the ground truth of the left-right mirrored template."""
        entry = self.get(name)
        if "sym" not in entry:
            from shapebench.datasets.vts import read_vts

            entry["sym"] = read_vts(self.folder / "corres" / f"{name}.sym.vts",
                                    n_vertices=entry["shape"].n_vertices)
        return entry["sym"]

    def flip_diagnosis(self, a, b, point_map, sample: int = 1000) -> tuple[float, float]:
        """(mean error / sqrt(area) against the mirrored ground truth, fraction of the
        ``sample`` template points whose image is nearer the mirrored than the true point).
        A whole left-right flip has a small first number and a fraction near 1; a partial
        flip (one limb pair swapped) a large error with a fraction between."""
        keep = self.sample(sample)
        idx = point_map[self.get(a)["gt"][keep]]
        scale = np.sqrt(self.get(b)["shape"].area)
        true = self.sampled_rows(b, keep)[np.arange(len(keep)), idx] / scale
        sym = self.sampled_rows(b, keep, symmetric=True)[np.arange(len(keep)), idx] / scale
        return float(sym.mean()), float(np.mean(sym < true))

    def inputs(self, name, descriptor, **params):
        from shapebench.matching.base import MatchInput

        entry = self.get(name)
        key = f"desc:{descriptor}:{sorted(params.items())}"
        if key not in entry:
            from shapebench.descriptors.registry import make_descriptor

            entry[key] = make_descriptor(descriptor, **params).compute_from_spectrum(
                entry["spectrum"])
        spec = entry["spectrum"]
        return MatchInput(entry["shape"], entry[key], lambda: spec, None)


@pytest.fixture(scope="module")
def faust(data_root):
    return _Faust(data_root)


# The WKS of pyFM's standard pipeline (100 energies on 128 eigenpairs, descriptors/spectral.py)
STANDARD_WKS = {"recipe": "pyfm"}


def _match(faust, a, b, matcher, descriptor="wks", descriptor_params=None, **params):
    from shapebench.matching.registry import make_matcher

    dp = descriptor_params or {}
    corr = make_matcher(matcher, **params).match(faust.inputs(a, descriptor, **dp),
                                                 faust.inputs(b, descriptor, **dp))
    return corr.as_point_map(faust.get(a)["shape"].n_vertices)


def _recorded_nn_steps(run) -> list[tuple[int, int, int]]:
    """``(n_source, n_target, k)`` of every nearest-neighbour step ``run()`` takes."""
    import importlib

    zoomout_module = importlib.import_module("shapebench.matching.zoomout")
    steps: list[tuple[int, int, int]] = []
    rows, columns = zoomout_module.nearest_indices, zoomout_module.nearest_indices_columns

    def by_rows(x, y, *args, **kwargs):
        steps.append((x.shape[0], y.shape[0], x.shape[1]))
        return rows(x, y, *args, **kwargs)

    def by_columns(x, y_t, *args, **kwargs):
        steps.append((x.shape[0], y_t.shape[1], x.shape[1]))
        return columns(x, y_t, *args, **kwargs)

    zoomout_module.nearest_indices, zoomout_module.nearest_indices_columns = by_rows, by_columns
    try:
        run()
    finally:
        zoomout_module.nearest_indices, zoomout_module.nearest_indices_columns = rows, columns
    return steps


def _best_cpu_interleaved(works: dict, rounds: int = 9, warm: bool = False) -> dict:
    """Best CPU seconds of each of ``works`` over ``rounds`` rounds, each round running
    every work once in turn (operator memo cleared before each: a cold pair), so that a
    slow minute of a shared machine falls on all of them alike rather than on one. The
    order rotates by one place a round (with as many rounds as works, each work runs once
    in every place), so that no work always runs first or after the same one.

    ``warm``: each work's operator terms and samples are computed by an untimed run just
    before the timed one (as for a pair of a cell whose shapes an earlier pair already
    met): the warm pair."""
    import time

    from shapebench.matching.fmap import clear_operator_cache

    labels = list(works)
    best = dict.fromkeys(labels, float("inf"))
    for r in range(rounds):
        shift = r % len(labels)
        for label in labels[shift:] + labels[:shift]:
            clear_operator_cache()
            if warm:
                works[label]()
            t0 = time.process_time()
            works[label]()
            best[label] = min(best[label], time.process_time() - t0)
    return best


#: The sampled ZoomOut within 2 % of the exact matcher on the 190 FAUST_r pairs
#: (docs/matching_core.md): the samples' regions, 2,000 farthest points on each shape.
SAMPLED = {"zoomout.sampling": "fps_regions", "zoomout.n_samples": 2000}


@pytest.mark.realdata
def test_bench_faust_matcher_at_its_gemm_bound(faust):
    """The exact fmap+zoomout (the default, pruned "cells" kernel) <= 1.0x the float32 GEMM
    + argmin of its own nearest-neighbour steps (those of the fused kernel, which ranks
    every target), on a cold pair; the sampled variant (the regions of 2,000 farthest
    points) <= 0.25x on a pair of a cell (its shapes' operator terms and samples computed
    by an earlier pair); one thread, same run."""
    from shapebench.matching.registry import make_matcher

    a, b = ISSUE_PAIRS[0]
    src, tgt = faust.inputs(a, "wks"), faust.inputs(b, "wks")
    matchers = {"cells (default)": make_matcher("fmap+zoomout"),
                "fused": make_matcher("fmap+zoomout", **{"zoomout.nn_kernel": "fused"}),
                "blocks (before)": make_matcher("fmap+zoomout", **{"fmap.nn_kernel": "blocks",
                                                                  "zoomout.nn_kernel": "blocks"}),
                "sampled, regions 2000": make_matcher("fmap+zoomout", **SAMPLED)}
    steps = _recorded_nn_steps(lambda: matchers["fused"].match(src, tgt))
    np.testing.assert_array_equal(matchers["cells (default)"].match(src, tgt).target,
                                  matchers["fused"].match(src, tgt).target)
    rng = np.random.default_rng(0)
    arrays = [(rng.standard_normal((n, k)).astype(np.float32),
               rng.standard_normal((m, k)).astype(np.float32)) for n, m, k in steps]
    works = {"bound": lambda: [(x @ y.T).argmin(axis=1) for x, y in arrays],
             **{label: (lambda m=m: m.match(src, tgt)) for label, m in matchers.items()}}
    cold = _best_cpu_interleaved(works)
    warm = _best_cpu_interleaved(works, warm=True)
    bound, bound_warm = cold.pop("bound"), warm.pop("bound")
    print(f"\n{a}->{b}, WKS + fmap+zoomout, one thread, CPU seconds (best of 9 rounds, "
          "each round the bound and every matcher in turn, the order rotated a round):")
    print(f"  GEMM bound: {len(steps)} float32 GEMM + argmin steps "
          f"({steps[0][0]:,} x {steps[0][1]:,} x k, k = {steps[0][2]}..{steps[-1][2]}): "
          f"{bound:.3f} s (in the warm rounds {bound_warm:.3f} s)")
    print(f"  {'matcher':<22} {'cold pair':>18} {'pair of a cell':>20}")
    for label in cold:
        print(f"  {label:<22} {cold[label]:.3f} s = {cold[label] / bound:.2f}x "
              f"{warm[label]:8.3f} s = {warm[label] / bound_warm:.2f}x")
    print(f"  fused / blocks: {cold['fused'] / cold['blocks (before)']:.2f}")
    print(f"  cells / fused: {cold['cells (default)'] / cold['fused']:.2f} (the same map)")
    assert cold["cells (default)"] <= 1.0 * bound
    assert warm["sampled, regions 2000"] <= 0.25 * bound_warm


@pytest.mark.realdata
def test_bench_faust_descriptor_term_kept_for_the_run(faust, monkeypatch):
    """fmap+zoomout-desc (ZoomOut's point-map step with the descriptor term), the default
    (the descriptors' scores kept for the run, ``FixedTerm``, where ranking each row
    against its nearest targets by descriptor pays, ``CandidateCheck``) against the
    concatenated embedding multiplied at every step (the ``"cells"`` kernel): the same map,
    and never slower; one thread, same run. WKS leaves each row about 56 targets within
    its bound, so its steps are not ranked against candidates: from the second one they
    are the cells kernel with the descriptors' scores kept (``"kept, no candidates"``
    does the same from the first step the check is skipped), multiplying the spectral
    columns only (a learned descriptor's run is timed by the runner:
    docs/matching_core.md)."""
    from shapebench.matching import nn_kernels
    from shapebench.matching.registry import make_matcher

    a, b = ISSUE_PAIRS[0]
    src, tgt = faust.inputs(a, "wks", **STANDARD_WKS), faust.inputs(b, "wks", **STANDARD_WKS)
    matcher = make_matcher("fmap+zoomout", **{"zoomout.descriptor_weight": 1.0})
    # (FIXED_TERM_MAX_ELEMENTS, candidates a row): kept and pruned by each row's nearest
    # targets by descriptor (the default), kept without that pruning, not kept
    variants = {"kept (default)": (nn_kernels.FIXED_TERM_MAX_ELEMENTS, nn_kernels.FIXED_CANDIDATES),
                "kept, no candidates": (nn_kernels.FIXED_TERM_MAX_ELEMENTS, 10 ** 9),
                "concatenated": (0, nn_kernels.FIXED_CANDIDATES)}
    def run(limit, count):
        monkeypatch.setattr(nn_kernels, "FIXED_TERM_MAX_ELEMENTS", limit)
        monkeypatch.setattr(nn_kernels, "FIXED_CANDIDATES", count)
        return matcher.match(src, tgt).target

    maps = {label: run(*setting) for label, setting in variants.items()}
    times = _best_cpu_interleaved({label: (lambda s=setting: run(*s))
                                   for label, setting in variants.items()})
    ratio = times["kept (default)"] / times["concatenated"]
    print(f"\n{a}->{b}, WKS ({src.descriptors.shape[1]} columns) + fmap+zoomout-desc, one "
          "thread, CPU seconds (best of 9 rounds, each round every variant in turn, the order "
          "rotated a round, operator memo cleared):")
    for label, seconds in times.items():
        print(f"  {label:<22} {seconds:.3f} s")
    print(f"  kept / concatenated: {ratio:.2f}; candidates / none: "
          f"{times['kept (default)'] / times['kept, no candidates']:.2f}")
    np.testing.assert_array_equal(maps["kept (default)"], maps["concatenated"])
    np.testing.assert_array_equal(maps["kept, no candidates"], maps["concatenated"])
    assert ratio <= 1.05


@pytest.mark.realdata
def test_bench_faust_fmap_zoomout_goals(faust, data_root):
    """20 FAUST_r test pairs (80-99): WKS + fmap+zoomout, mean <= 0.015, >= 95 % within 0.05.

    The WKS is the one of pyFM's standard pipeline (``WKS(recipe="pyfm")``: 100 energies
    on 128 eigenpairs), the same descriptor pyFM computes for itself here.

    Side by side on every pair (when pyFM is installed): pyFM's standard pipeline
    (``tests/matching/pyfm_reference.py``: its WKS, ``fit(K=30, w_descr=1, w_lap=1e-1,
    w_dcomm=1, w_orient=1)``, ``zoomout_refine(nit=14, step=5)``) on the same eigenpairs,
    scored by the same geodesics, and the ratio ours / pyFM. Each map also gets a flip
    diagnosis against the mirrored ground truth (``.sym.vts``): its mean error there and
    the fraction of points nearer the mirrored point. Also nn+zoomout (WKS, and HKS with
    SHAPEBENCH_BENCH_HKS=1): ZoomOut must not make the map worse on average. Errors at
    1,000 template points (FPS), heat-method geodesics. SHAPEBENCH_BENCH_PAIRS sets the
    number of pairs (default 20); SHAPEBENCH_BENCH_ONLY="093-097,097-098" runs only those
    of them (for a quick look; the goals are asserted only on the full set);
    SHAPEBENCH_BENCH_BIJECTIVE=1 runs ``fmap+zoomout`` with ``bijective=True``;
    SHAPEBENCH_BENCH_NO_PYFM=1 leaves pyFM out.
    """
    import importlib.util
    import os

    pairs = _faust_pairs(data_root, int(os.environ.get("SHAPEBENCH_BENCH_PAIRS", "20")))
    only = os.environ.get("SHAPEBENCH_BENCH_ONLY")
    if only:
        wanted = set(only.split(","))
        pairs = [p for p in pairs if f"{p[0][-3:]}-{p[1][-3:]}" in wanted]
    descriptors = ("wks", "hks") if os.environ.get("SHAPEBENCH_BENCH_HKS") else ("wks",)
    zoomout_params = {"bijective": True} if os.environ.get("SHAPEBENCH_BENCH_BIJECTIVE") else {}
    with_pyfm = (importlib.util.find_spec("pyFM") is not None
                 and not os.environ.get("SHAPEBENCH_BENCH_NO_PYFM"))
    if with_pyfm:
        sys_path = str(Path(__file__).parents[1] / "matching")
        if sys_path not in sys.path:
            sys.path.insert(0, sys_path)
        from pyfm_reference import pyfm_pipeline
    rows = []
    for a, b in pairs:
        pm = _match(faust, a, b, "fmap+zoomout", descriptor_params=STANDARD_WKS, **zoomout_params)
        e = faust.errors(a, b, pm, sample=1000)
        sym, nearer = faust.flip_diagnosis(a, b, pm)
        row = {"pair": f"{a[-3:]}->{b[-3:]}", "fmap+zoomout": e.mean(), "within": np.mean(e <= 0.05),
               "sym err": sym, "nearer sym": nearer}
        if with_pyfm:
            ea, eb = faust.get(a), faust.get(b)
            _, theirs = pyfm_pipeline(ea["shape"], ea["spectrum"], eb["shape"], eb["spectrum"])
            ep = faust.errors(a, b, theirs, sample=1000)
            psym, pnearer = faust.flip_diagnosis(a, b, theirs)
            row.update({"pyFM": ep.mean(), "pyFM within": np.mean(ep <= 0.05),
                        "pyFM sym err": psym, "pyFM nearer sym": pnearer,
                        "ratio": e.mean() / ep.mean()})
        for desc in descriptors:
            row[f"{desc} nn"] = faust.errors(a, b, _match(faust, a, b, "nn", desc), 1000).mean()
            row[f"{desc} nn+zoomout"] = faust.errors(a, b, _match(faust, a, b, "nn+zoomout", desc),
                                                     1000).mean()
        rows.append(row)
        print(" ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
              flush=True)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "pair"}
    print(f"\nFAUST_r, {len(pairs)} pairs, heat geodesics ({faust.cache[pairs[0][1]]['solver']}), "
          "error / sqrt(area), 1,000 template points:")
    for k, v in mean.items():
        print(f"  {k:<18} {v:.4f}")
    if with_pyfm:
        print(f"  ratio of the means (shapebench / pyFM): {mean['fmap+zoomout'] / mean['pyFM']:.3f}")
    if only:
        return
    assert mean["fmap+zoomout"] <= 0.015
    assert mean["within"] >= 0.95
    for desc in descriptors:
        assert mean[f"{desc} nn+zoomout"] <= mean[f"{desc} nn"]


@pytest.mark.realdata
def test_bench_faust_issue_table(faust):
    """The issue's table on its 5 pairs: the project's matchers and pyFM, same eigenpairs."""
    pytest.importorskip("pyFM")
    sys_path = str(Path(__file__).parents[1] / "matching")
    if sys_path not in sys.path:
        sys.path.insert(0, sys_path)
    from pyfm_reference import pyfm_pipeline

    table: dict[str, list[float]] = {}

    def add(label, a, b, pm):
        table.setdefault(label, []).append(float(faust.errors(a, b, pm).mean()))

    for a, b in ISSUE_PAIRS:
        ea, eb = faust.get(a), faust.get(b)
        initial, final = pyfm_pipeline(ea["shape"], ea["spectrum"], eb["shape"], eb["spectrum"])
        add("pyFM fit(K=30,...) + zoomout_refine(nit=14, step=5)", a, b, final)
        add("pyFM initial map (K=30)", a, b, initial)
        add("shapebench fmap+zoomout (defaults: 30->140)", a, b, _match(faust, a, b, "fmap+zoomout"))
        add("shapebench fmap+zoomout, k_end=100 (pyFM's schedule)", a, b,
            _match(faust, a, b, "fmap+zoomout", k_end=100))
        add("shapebench fmap+zoomout, WKS recipe=pyfm (pyFM's WKS)", a, b,
            _match(faust, a, b, "fmap+zoomout", descriptor_params=STANDARD_WKS))
        add("shapebench fmap alone (k=30)", a, b, _match(faust, a, b, "fmap"))
        add("shapebench nn+zoomout (WKS)", a, b, _match(faust, a, b, "nn+zoomout"))
    print("\n| pipeline | " + " | ".join(f"{a[-3:]}->{b[-3:]}" for a, b in ISSUE_PAIRS) + " | mean |")
    print("|---|" + "---|" * (len(ISSUE_PAIRS) + 1))
    for label, values in table.items():
        print(f"| {label} | " + " | ".join(f"{v:.4f}" for v in values) + f" | {np.mean(values):.4f} |")
    ours = np.mean(table["shapebench fmap+zoomout (defaults: 30->140)"])
    assert ours <= np.mean(table["pyFM fit(K=30,...) + zoomout_refine(nit=14, step=5)"])


@pytest.mark.realdata
def test_bench_faust_time_vs_pyfm(faust):
    """Time per 5K pair, one thread, cached spectra, k up to 100, descriptors precomputed:
    shapebench fmap (k=30) + zoomout (30 -> 100 by 5) against pyFM fit(K=30, w_descr=1,
    w_lap=0.1, w_dcomm=1, w_orient=1) + zoomout_refine(nit=14, step=5), best of 2."""
    import time

    pytest.importorskip("pyFM")
    sys_path = str(Path(__file__).parents[1] / "matching")
    if sys_path not in sys.path:
        sys.path.insert(0, sys_path)
    from pyFM.functional import FunctionalMapping
    from pyfm_reference import PYFM_FIT, PYFM_PREPROCESS, PYFM_ZOOMOUT, _trimesh

    from shapebench.matching.registry import make_matcher

    a, b = ISSUE_PAIRS[0]
    ea, eb = faust.get(a), faust.get(b)
    src, tgt = faust.inputs(a, "wks", **STANDARD_WKS), faust.inputs(b, "wks", **STANDARD_WKS)
    matcher = make_matcher("fmap+zoomout", k_end=100)
    model = FunctionalMapping(_trimesh(eb["shape"], eb["spectrum"]), _trimesh(ea["shape"], ea["spectrum"]))
    model.preprocess(k_process=200, verbose=False, **PYFM_PREPROCESS)
    ours, theirs = [], []
    for _ in range(2):
        t0 = time.perf_counter()
        matcher.match(src, tgt)
        ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        model.fit(**PYFM_FIT)
        model.zoomout_refine(**PYFM_ZOOMOUT)
        theirs.append(time.perf_counter() - t0)
    print(f"\n{a}->{b}: shapebench fmap+zoomout {min(ours):.2f} s, pyFM fit+zoomout_refine "
          f"{min(theirs):.2f} s, ratio {min(ours) / min(theirs):.2f}")
    assert min(ours) <= min(theirs)


def _sparse_errors(faust, a, b, corr) -> np.ndarray:
    """Geodesic error / sqrt(area(B)) of a sparse correspondence (spectral matching) at
    the ground-truth points it covers, heat-method geodesics on B."""
    from shapebench.geometry.geodesics import GeodesicSolver
    from shapebench.matching.geodesic_error import correspondence_error

    ea, eb = faust.get(a), faust.get(b)
    covered = np.full(ea["shape"].n_vertices, -1)
    covered[ea["gt"]] = eb["gt"]
    gt = np.stack([corr.source, covered[corr.source]], axis=1)
    gt = gt[(gt[:, 1] >= 0)]
    solver = GeodesicSolver(eb["shape"], "heat")
    result, _ = correspondence_error(corr, gt, lambda s: solver.distances(s).distances,
                                     np.sqrt(eb["shape"].area), geodesic_solver="heat")
    return result.errors


@pytest.mark.realdata
def test_bench_faust_zoomout_after_every_matcher(faust, data_root):
    """What ZoomOut adds to each descriptor and initial matcher, on the 20 pairs above.

    Descriptors: HKS, WKS, OSD (fitted here on the FAUST_r train split, shapes 0-79, its
    defaults, seed 0) and, when ``SHAPEBENCH_BENCH_LEARNED=path/to/model`` names a saved
    ``diffusionnet`` checkpoint fitted on the train split (``shapebench run --config
    bench/configs/learned_faust_r.toml`` writes one under ``runs/.../models/<fit_id>/model``),
    the learned descriptor. Matchers: ``nn``, ``nn+zoomout``, ``spectral`` (100 FPS source
    points, k = 10 candidates, heat-method geodesics), ``spectral+zoomout``.
    Dense maps are scored at the 1,000 template points of the goals test, spectral matching
    at the ground-truth points among its 100 sources; error / sqrt(area(B)), heat-method
    geodesics. Asserted: ZoomOut never makes the map worse on average than its initial map,
    for every descriptor and initial matcher. ``SHAPEBENCH_BENCH_PAIRS`` as above.
    """
    import os
    import time

    from shapebench.geometry.geodesics import GeodesicSolver
    from shapebench.matching.base import MatchInput
    from shapebench.matching.registry import make_matcher

    pairs = _faust_pairs(data_root, int(os.environ.get("SHAPEBENCH_BENCH_PAIRS", "20")))
    models: dict = {}
    from shapebench.datasets.registry import load_dataset
    from shapebench.descriptors.registry import make_descriptor

    train = load_dataset("faust_r", root=data_root, split="paper").split("train")
    t0 = time.perf_counter()
    models["osd"] = make_descriptor("osd").fit([r.shape for r in train],
                                               [r.template_to_vertex for r in train])
    print(f"\nosd fitted on {len(train)} train shapes in {time.perf_counter() - t0:.0f} s")
    learned = os.environ.get("SHAPEBENCH_BENCH_LEARNED")
    if learned:
        models["diffusionnet"] = make_descriptor("diffusionnet", device="cpu",
                                                 num_threads=1).load(learned)
    names = ("hks", "wks", *models)
    solvers: dict = {}

    def side(name, desc):
        entry = faust.get(name)
        key = f"desc:{desc}"
        if key not in entry:
            model = models.get(desc) or make_descriptor(desc)
            entry[key] = (model.compute_from_spectrum(entry["spectrum"]) if desc in ("hks", "wks")
                          else model.compute(entry["shape"]))
        if name not in solvers:
            solvers[name] = GeodesicSolver(entry["shape"], "heat")
        spec, solver = entry["spectrum"], solvers[name]
        return MatchInput(entry["shape"], entry[key], lambda: spec,
                          lambda s: solver.distances(s).distances)

    matchers = ("nn", "nn+zoomout", "spectral", "spectral+zoomout")
    table: dict[tuple[str, str], list[float]] = {}
    seconds: dict[tuple[str, str], float] = {}
    for a, b in pairs:
        for desc in names:
            src, tgt = side(a, desc), side(b, desc)
            for m in matchers:
                t0 = time.perf_counter()
                corr = make_matcher(m).match(src, tgt)
                seconds[desc, m] = seconds.get((desc, m), 0.0) + time.perf_counter() - t0
                e = (_sparse_errors(faust, a, b, corr) if m == "spectral" else
                     faust.errors(a, b, corr.as_point_map(src.n_vertices), sample=1000))
                table.setdefault((desc, m), []).append(float(e.mean()))
        print(f"{a[-3:]}->{b[-3:]} " + " ".join(f"{d}/{m}={v[-1]:.4f}" for (d, m), v in table.items()),
              flush=True)
    print(f"\nFAUST_r, {len(pairs)} pairs, mean error / sqrt(area), heat geodesics "
          "(seconds per pair in brackets):")
    print("| descriptor | " + " | ".join(matchers) + " |")
    print("|---|" + "---|" * len(matchers))
    for desc in names:
        print(f"| {desc} | " + " | ".join(
            f"{np.mean(table[desc, m]):.4f} ({seconds[desc, m] / len(pairs):.1f} s)"
            for m in matchers) + " |")
    worse = [(d, m, np.mean(table[d, f"{m}+zoomout"]), np.mean(table[d, m]))
             for d in names for m in ("nn", "spectral")
             if np.mean(table[d, f"{m}+zoomout"]) > np.mean(table[d, m])]
    assert not worse, f"ZoomOut made the mean error worse: {worse}"


@pytest.mark.realdata
def test_bench_faust_zoomout_from_ground_truth(data_root):
    """How low ZoomOut can go on the pairs of ``learned_faust_r``: seeded by the ground truth.

    The descriptor-seeded goal of issue 12 (``diffusionnet`` + ``fmap+zoomout``, mean
    error / sqrt(area) <= 0.012) bounds what the refinement itself reaches. Here ZoomOut
    (the registered matcher, defaults 30 -> 140 by 5) is seeded by the *ground truth* of
    each of the 40 FAUST_r test pairs the committed config scores (same pairs, same 1,000
    farthest-point queries, heat-method geodesics, the runner's
    :class:`shapebench.evaluation.pair.Pair` and error function), beside WKS + ``fmap+zoomout``.
    Check: ZoomOut from the ground truth ends below ZoomOut
    from WKS on average. Run::

        OMP_NUM_THREADS=1 python -m pytest tests/benchmarks/test_bench_matching.py \
            -k zoomout_from_ground_truth -s
    """
    from shapebench.datasets.registry import load_dataset
    from shapebench.descriptors.registry import make_descriptor
    from shapebench.evaluation.config import builtin_config_path, load_config
    from shapebench.evaluation.pair import Pair
    from shapebench.evaluation.timings import Timings
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.base import MatchInput
    from shapebench.matching.geodesic_error import geodesic_error
    from shapebench.matching.nn import Correspondence
    from shapebench.matching.registry import make_matcher

    config = load_config(builtin_config_path("learned_faust_r"))
    spec = next(s for s in config.datasets if s.name == "faust_r")
    data = load_dataset("faust_r", root=data_root, **spec.options)
    pairs = data.pairs(split=spec.split, mode=spec.pairs, n=spec.n_pairs, seed=config.seed)
    wks = make_descriptor("wks")
    zoomout = make_matcher("zoomout")
    rows = []
    for a, b in pairs:
        pair = Pair(data[a], data[b], config.geodesic_method, Timings(),
                    max_queries=config.max_queries, seed=config.seed)
        sides = []
        for record in (pair.source, pair.target):
            spectrum = compute_spectrum(record.shape)
            sides.append(MatchInput(record.shape, wks.compute_from_spectrum(spectrum),
                                    lambda s=spectrum: s))
        gt = pair.ground_truth
        n_source = pair.source.shape.n_vertices
        seed_map = Correspondence(gt[:, 0], gt[:, 1], np.zeros(len(gt)), "ground_truth")
        from_gt = zoomout.refine(*sides, seed_map).as_point_map(n_source)
        from_wks = make_matcher("fmap+zoomout").match(*sides).as_point_map(n_source)
        q = pair.queries
        dist, solver = pair.geodesic_rows(gt[q, 1])
        norm = pair.normalisers()["sqrt_area"]
        rows.append(tuple(geodesic_error(pm[gt[q, 0]], gt[q, 1], dist, norm,
                                         geodesic_solver=solver).mean_error
                          for pm in (from_gt, from_wks)))
        print(f"{a} -> {b}: ground truth + zoomout {rows[-1][0]:.4f}, "
              f"WKS + fmap+zoomout {rows[-1][1]:.4f}")
    rows = np.array(rows)
    print(f"\nFAUST_r test, the {len(pairs)} pairs of learned_faust_r, error / sqrt(area), {solver}"
          f"; mean (median, range) over pairs:")
    for label, col in (("ground truth + zoomout (30 -> 140)", rows[:, 0]),
                       ("WKS + fmap+zoomout", rows[:, 1])):
        print(f"  {label:36s} {col.mean():.4f} ({np.median(col):.4f}, "
              f"{col.min():.4f} - {col.max():.4f})")
    assert rows[:, 0].mean() < rows[:, 1].mean()
