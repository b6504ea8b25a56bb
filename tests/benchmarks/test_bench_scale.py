"""How cost grows: meshes to 100K vertices, the full FAUST_r test set, workers (issue 27, item 5).

Run by name (each part alone; they take minutes to hours)::

    python -m pytest tests/benchmarks/test_bench_scale.py -s -k curves              # (a)
    python -m pytest tests/benchmarks/test_bench_scale.py -s -k full_test_set       # (b) *
    python -m pytest tests/benchmarks/test_bench_scale.py -s -k faust_r_dask        # (b) *
    python -m pytest tests/benchmarks/test_bench_scale.py -s -k test_bench_workers  # (c)

(* FAUST_r: ``SHAPEBENCH_DATA=../shared/data`` or ``../shared/data`` beside the checkout.)

(a) **Cost curves.** (``fmap+zoomout-fps`` is the sampled ZoomOut, 1,000 farthest-point
samples, its full steps by the ``"ivf"`` kernel; goals at 100K: <= 120 CPU s, <= 1 GiB,
time exponent from 5K <= 1.3.) For meshes of 5K, 12.5K, 50K and 100K vertices (the synthetic human,
subject 0, poses 0 and 1, remeshed to that size; ``SHAPEBENCH_SCALE_SIZES=5000,12500``
picks sizes, ``SHAPEBENCH_SCALE_STAGES=spectrum,wks`` stages) every stage of a cell runs alone in a
fresh process: per mesh the spectrum (200 eigenpairs), HKS, WKS and the geodesic rows of
1,000 farthest-point queries (fast marching, the runner's default); per pair exact CMC
(WKS) and each matcher (nn, mutual_nn, spectral, fmap, fmap+zoomout, nn+zoomout) at the
1,000 queries, as a run's cell calls them. Each records wall and CPU seconds and its peak
memory (the process's high-water RSS, reset before the stage, minus its RSS before it).
The growth exponent of each stage (least-squares slope of log seconds and of log peak
memory on log n) is fitted, and the table and a figure are written to
``scale_curves.md`` / ``scale_curves.png`` in the test's temporary folder, or where
``SHAPEBENCH_SCALE_DOCS`` says (``SHAPEBENCH_SCALE_DOCS=docs`` updates the committed table;
a partial run then adds its rows to those there). Goal: the whole 100K cell within 4 GB
peak; the CMC and geodesic stages not quadratic in memory (exponent well below 2, asserted < 1.5).

(b) **The full FAUST_r test set**: all 190 unordered pairs of shapes 80-99, WKS and
DiffusionNet (``learned_faust_r``'s parameters, so its cached fit is reused) with ``nn``
and ``fmap+zoomout-desc``, run twice through the runner into fresh run directories with
``--jobs 2``: cold (derived data computed where the cache lacks it) and warm (all
cached). The maps are files (``export_maps``), so each cell's pairs are matched in shards
on both workers. Wall and CPU seconds by stage from ``timings.parquet``.
``SHAPEBENCH_BENCH_PAIRS=N`` runs N pairs instead and extrapolates to 190 by the per-pair
cost, labelled as such; ``SHAPEBENCH_BENCH_DESCRIPTORS`` / ``_MATCHERS`` pick the matrix.
``-k faust_r_dask`` runs one cell on ``SHAPEBENCH_BENCH_DASK_PAIRS`` pairs (default 40)
on Dask clusters of 1 and 2 single-thread workers and on 2 local workers, in
``SHAPEBENCH_BENCH_DASK_ROUNDS`` interleaved rounds (default 2; best of each). Goal:
<= 15 min warm (geodesics cached) on 2 cores for one descriptor + ``fmap+zoomout-desc``;
2 Dask workers >= 1.8x faster than 1.

(c) **Workers.** One matrix (synthetic ``default``, HKS and WKS, nn and fmap+zoomout, 4
pairs), caches warm, cells recomputed (``overwrite``) with ``--jobs 1``, ``--jobs 2``, and
a Dask ``LocalCluster`` of 1 and of 2 worker processes (one thread each); speed-ups
against ``--jobs 1``. Goal: 2 Dask workers >= 1.8x faster than 1.

On a loaded machine the wall clock grows with the load; the CPU seconds do not, and are
printed beside it (the docs' table states the load average during the run).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SIZES = (5000, 12500, 50000, 100000)
MESH_STAGES = ("spectrum", "hks", "wks", "geodesic_rows")
PAIR_STAGES = ("cmc_exact", "nn", "mutual_nn", "spectral", "fmap", "fmap+zoomout", "nn+zoomout",
               "fmap+zoomout-fps")
#: Stages that are a matcher with parameters: the sampled ZoomOut of issue 33 (item 3),
#: farthest-point samples on both shapes, its full steps by the inverted-file kernel; and
#: the exact ZoomOut with the fused kernel instead of the default "cells" (named only:
#: not in the default run, it is quadratic).
MATCHER_STAGES = {"fmap+zoomout-fps": ("fmap+zoomout", {
    "zoomout.sampling": "fps", "zoomout.n_samples": 1000, "fmap.nn_kernel": "ivf",
    "zoomout.nn_kernel": "ivf"}),
    "fmap+zoomout-fused": ("fmap+zoomout", {"zoomout.nn_kernel": "fused"})}
#: Goals of the sampled stage at the largest size (issue 33, item 3).
SAMPLED_GOALS = {"cpu_s": 120.0, "peak_mib": 1024.0, "exponent": 1.3}
N_QUERIES = 1000
GOAL_PEAK_GB = 4.0
GOAL_DASK_SPEEDUP = 1.8  # 2 Dask workers against 1
#: ``docs/scale_curves.md`` from this line on (notes on the measured runs) is kept when the
#: table above it is rewritten.
KEEP_MARKER = "<!-- notes on the runs: kept when the table is rewritten -->"


# -- (a) one stage in this process (the child side) ----------------------------------------
def _rss_mib() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _hwm_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _reset_hwm() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM (Linux >= 4.0)
    except OSError:
        pass


def _records(n: int):
    from shapebench.datasets.synthetic import generate_record

    return (generate_record("human", 0, 0, n_vertices=n, remesh=True),
            generate_record("human", 0, 1, n_vertices=n, remesh=True))


def _queries(a, b) -> tuple[np.ndarray, np.ndarray]:
    from shapebench.datasets.base import ground_truth_pairs
    from shapebench.evaluation.pair import query_points

    gt = ground_truth_pairs(a, b)
    return gt, gt[query_points(gt[:, 0], a.shape, N_QUERIES, seed=0)]


def run_stage(stage: str, n: int) -> dict:
    """Run one stage on the n-vertex pair; its inputs are loaded (from the cache) first."""
    from shapebench.descriptors import make_descriptor
    from shapebench.geometry.geodesics import GeodesicSolver
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.base import MatchInput
    from shapebench.matching.cmc import cmc_exact
    from shapebench.matching.registry import make_matcher

    a, b = _records(n)
    gt, q = _queries(a, b)
    wks = make_descriptor("wks")
    if stage not in ("spectrum", "geodesic_rows"):
        sa, sb = compute_spectrum(a.shape), compute_spectrum(b.shape)
    if stage in PAIR_STAGES or stage in MATCHER_STAGES:
        da, db = wks.compute_cached(a.shape), wks.compute_cached(b.shape)
    work = {
        "spectrum": lambda: compute_spectrum(a.shape, cache=False),
        "hks": lambda: make_descriptor("hks").compute_from_spectrum(sa),
        "wks": lambda: wks.compute_from_spectrum(sa),
        "geodesic_rows": lambda: GeodesicSolver(b.shape, "fmm").distances(q[:, 1]),
        "cmc_exact": lambda: cmc_exact(da, db, gt, max_rank=100),
    }.get(stage)
    if work is None:
        name, params = MATCHER_STAGES.get(stage, (stage, {}))
        matcher = make_matcher(name, **params)
        work = lambda: matcher.match(MatchInput(a.shape, da, lambda: sa),  # noqa: E731
                                     MatchInput(b.shape, db, lambda: sb), queries=q[:, 0])
    before = _rss_mib()
    _reset_hwm()
    t0, c0 = time.perf_counter(), time.process_time()
    work()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"stage": stage, "n": a.shape.n_vertices, "wall_s": wall, "cpu_s": cpu,
            "peak_mib": max(0.0, _hwm_mib() - before)}


def _child(stage: str, n: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, __file__, stage, str(n)], env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def growth_exponent(n: list[float], values: list[float]) -> float:
    """Least-squares slope of log(values) on log(n) (values <= 0 left out)."""
    n, values = np.asarray(n, float), np.asarray(values, float)
    keep = values > 0
    if keep.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(n[keep]), np.log(values[keep]), 1)[0])


def write_docs(rows: list[dict], folder: Path, load: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    frame = pd.DataFrame(rows)
    folder.mkdir(parents=True, exist_ok=True)
    stages = [s for s in dict.fromkeys((*MESH_STAGES, *PAIR_STAGES, *MATCHER_STAGES))
              if s in set(frame["stage"])]
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4))
    for ax in axes:
        ax.set_prop_cycle(color=plt.get_cmap("tab20").colors[::2] + plt.get_cmap("tab20").colors[1::2])
    lines = ["# Cost curves (issue 27, item 5a)", "",
             "Produced by `SHAPEBENCH_SCALE_DOCS=docs python -m pytest "
             "tests/benchmarks/test_bench_scale.py -s -k curves`: "
             "each stage alone in a fresh process on the synthetic human (subject 0, poses 0 "
             f"and 1) remeshed to n vertices; geodesic rows, CMC and matchers at {N_QUERIES} "
             f"farthest-point queries. Machine: {os.cpu_count()} cores; {load}. CPU seconds "
             "are this process's (all threads); on a loaded machine compare those, not the "
             "wall clock. Peak = high-water RSS during the stage minus RSS before it.", "",
             "| stage | " + " | ".join(f"n={n:,} CPU s / wall s / peak MiB" for n in
                                         sorted(frame["n"].unique()))
             + " | exponent (CPU) | exponent (peak) |",
             "|---|" + "---|" * (frame["n"].nunique() + 2)]
    sizes = sorted(frame["n"].unique())
    for stage in stages:
        part = frame[frame["stage"] == stage].sort_values("n")
        by_n = {r.n: f"{r.cpu_s:.2f} / {r.wall_s:.2f} / {r.peak_mib:.0f}" for r in part.itertuples()}
        cells = [by_n.get(n, "—") for n in sizes]  # each in its size's column
        e_t = growth_exponent(part["n"].tolist(), part["cpu_s"].tolist())
        e_m = growth_exponent(part["n"].tolist(), part["peak_mib"].tolist())
        lines.append(f"| {stage} | " + " | ".join(cells) + f" | {e_t:.2f} | {e_m:.2f} |")
        axes[0].loglog(part["n"], part["cpu_s"], "o-", label=stage)
        seen = part[part["peak_mib"] > 0]  # a peak of 0 is below what RSS resolves: not drawn
        axes[1].loglog(seen["n"], seen["peak_mib"], "o-", label=stage)
    axes[0].set(xlabel="vertices", ylabel="CPU seconds", title="time")
    axes[1].set(xlabel="vertices", ylabel="peak MiB (stage)", title="memory")
    fig.legend(*axes[0].get_legend_handles_labels(), loc="center left", bbox_to_anchor=(0.86, 0.5),
               fontsize=8, frameon=False)  # beside the panels, over no line
    fig.tight_layout(rect=(0, 0, 0.86, 1))
    fig.savefig(folder / "scale_curves.png", dpi=110)
    plt.close(fig)
    md = folder / "scale_curves.md"
    kept = ""  # the notes on runs of (a), (b) and (c) after the marker stay as written
    if md.is_file() and KEEP_MARKER in md.read_text():
        kept = "\n" + KEEP_MARKER + md.read_text().split(KEEP_MARKER, 1)[1]
    md.write_text("\n".join(lines) + "\n\n![cost curves](scale_curves.png)\n" + kept)
    (folder / "scale_curves.json").write_text(json.dumps(rows, indent=1))
    return folder / "scale_curves.md"


@pytest.mark.slow
def test_bench_scale_curves(tmp_path):
    sizes = [int(s) for s in os.environ.get("SHAPEBENCH_SCALE_SIZES", "").split(",") if s] or SIZES
    stages = [s for s in os.environ.get("SHAPEBENCH_SCALE_STAGES", "").split(",") if s] \
        or [*MESH_STAGES, *PAIR_STAGES]
    # written where SHAPEBENCH_SCALE_DOCS says (docs/ to update the committed table);
    # by default into the test's temporary folder: a benchmark never writes docs/ unasked
    folder = Path(os.environ.get("SHAPEBENCH_SCALE_DOCS") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    load0 = os.getloadavg()[0]
    for n in sizes:
        for stage in stages:
            row = _child(stage, n)
            rows.append(row)
            print(f"\nn={row['n']:>6} {stage:<13} {row['cpu_s']:8.2f} s CPU {row['wall_s']:8.2f} s "
                  f"wall {row['peak_mib']:8.1f} MiB", flush=True)
    load = f"load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
    for row in rows:
        row["load"] = round(load0, 1)  # this run's; earlier rows keep theirs
    earlier = folder / "scale_curves.json"  # a run of some sizes or stages adds to the others
    if earlier.is_file():
        new = {(r["stage"], r["n"]) for r in rows}
        rows = [r for r in json.loads(earlier.read_text()) if (r["stage"], r["n"]) not in new] + rows
        load += " (for the rows of this run; see scale_curves.json for each row's load)"
    print(f"\nwrote {write_docs(rows, folder, load)}")
    by_stage: dict[str, list[dict]] = {}
    for row in rows:
        by_stage.setdefault(row["stage"], []).append(row)
    for stage in ("cmc_exact", "geodesic_rows"):
        part = by_stage.get(stage, [])
        if len({r["n"] for r in part}) >= 2:
            exponent = growth_exponent([r["n"] for r in part], [r["peak_mib"] for r in part])
            assert not exponent >= 1.5, f"{stage}: peak memory grows as n^{exponent:.2f}"
    biggest = max(r["n"] for r in rows)
    cell = [r for r in rows if r["n"] == biggest and r["stage"] in
            ("spectrum", "wks", "geodesic_rows", "cmc_exact", "fmap+zoomout")]
    if cell:
        assert max(r["peak_mib"] for r in cell) / 1024 <= GOAL_PEAK_GB
    sampled = sorted(by_stage.get("fmap+zoomout-fps", []), key=lambda r: r["n"])
    if sampled and sampled[-1]["n"] >= 90000 and sampled[0]["n"] <= 6000:
        exponent = growth_exponent([r["n"] for r in sampled], [r["cpu_s"] for r in sampled])
        print(f"\nfmap+zoomout-fps at n={sampled[-1]['n']:,}: {sampled[-1]['cpu_s']:.1f} CPU s "
              f"(goal <= {SAMPLED_GOALS['cpu_s']:.0f}), {sampled[-1]['peak_mib']:.0f} MiB (goal <= "
              f"{SAMPLED_GOALS['peak_mib']:.0f}), time exponent {exponent:.2f} (goal <= "
              f"{SAMPLED_GOALS['exponent']})")
        assert sampled[-1]["cpu_s"] <= SAMPLED_GOALS["cpu_s"]
        assert sampled[-1]["peak_mib"] <= SAMPLED_GOALS["peak_mib"]
        assert exponent <= SAMPLED_GOALS["exponent"]


@pytest.mark.slow
def test_bench_ivf_against_the_exact_kernel():
    """The sampled stage's full steps by the inverted file (``"ivf"``) against the exact
    fused kernel, on the largest pair (``SHAPEBENCH_SCALE_SIZES``, default 100,000): CPU
    seconds of each, the vertices mapped to the same target, the distance between the two
    targets where they differ and each map's error against the ground truth (Euclidean,
    / sqrt(area)). A measurement: nothing asserted but that the maps are whole."""
    from shapebench.datasets.base import ground_truth_pairs
    from shapebench.descriptors import make_descriptor
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.base import MatchInput
    from shapebench.matching.registry import make_matcher

    sizes = [int(s) for s in os.environ.get("SHAPEBENCH_SCALE_SIZES", "").split(",") if s]
    a, b = _records(max(sizes) if sizes else SIZES[-1])
    sa, sb = compute_spectrum(a.shape), compute_spectrum(b.shape)
    wks = make_descriptor("wks")
    src = MatchInput(a.shape, wks.compute_cached(a.shape), lambda: sa)
    tgt = MatchInput(b.shape, wks.compute_cached(b.shape), lambda: sb)
    name, params = MATCHER_STAGES["fmap+zoomout-fps"]
    maps, seconds = {}, {}
    from shapebench.matching.fmap import clear_operator_cache

    for kernel in ("fused", "ivf"):
        matcher = make_matcher(name, **{**params, "fmap.nn_kernel": kernel,
                                        "zoomout.nn_kernel": kernel})
        clear_operator_cache()  # each kernel from a cold pair
        t0 = time.process_time()
        maps[kernel] = matcher.match(src, tgt).target
        seconds[kernel] = time.process_time() - t0
        assert (maps[kernel] >= 0).all()
    scale = np.sqrt(b.shape.area)
    gap = np.linalg.norm(b.shape.vertices[maps["ivf"]] - b.shape.vertices[maps["fused"]], axis=1)
    gt = ground_truth_pairs(a, b)
    error = {k: float(np.mean(np.linalg.norm(b.shape.vertices[m[gt[:, 0]]]
                                             - b.shape.vertices[gt[:, 1]], axis=1)) / scale)
             for k, m in maps.items()}
    print(f"\nn={a.shape.n_vertices:,}: fused {seconds['fused']:.1f} CPU s, ivf {seconds['ivf']:.1f} "
          f"CPU s; same target for {np.mean(maps['ivf'] == maps['fused']):.1%} of the vertices; "
          f"gap / sqrt(area) mean {gap.mean() / scale:.4f}, 99th percentile "
          f"{np.percentile(gap, 99) / scale:.4f}; error to the ground truth / sqrt(area): "
          f"fused {error['fused']:.4f}, ivf {error['ivf']:.4f}")


# -- (b) the full FAUST_r test set --------------------------------------------------------
DN = {"width": 64, "n_blocks": 4, "out_dim": 128, "k_eig": 128, "loss": "contrastive",
      "max_minutes": 22.0, "max_steps": 100000, "eval_every": 100, "n_val_shapes": 4,
      "num_threads": 1}  # learned_faust_r's: its cached fit is reused
DESCRIPTORS = {"wks": {"name": "wks"}, "diffusionnet": {"name": "diffusionnet", "params": DN}}
MATCHERS = {"nn": {"name": "nn"},
            "fmap+zoomout-desc": {"name": "fmap+zoomout", "label": "fmap+zoomout-desc",
                                  "params": {"zoomout.descriptor_weight": 1.0}}}


def _env_list(name: str, default: list[str]) -> list[str]:
    value = os.environ.get(name, "").strip()
    return [v.strip() for v in value.split(",") if v.strip()] if value else default


def _faust_r_config(n_pairs: int | None, descriptors: list[str], matchers: list[str]) -> dict:
    return {"name": "faust_r_190", "seed": 0, "metrics": ["geodesic_error"],
            "max_queries": 1000, "geodesic_method": "heat", "report": False,
            # the maps are files, so each cell's pairs are matched in shards on all workers
            "export_maps": True,
            "datasets": [{"name": "faust_r", "label": "FAUST_r", "options": {"split": "paper"},
                          "pairs": "unordered", "n_pairs": n_pairs}],
            "descriptors": [DESCRIPTORS[d] for d in descriptors],
            "matchers": [MATCHERS[m] for m in matchers]}


def _stage_seconds(run_dir: Path) -> dict[str, dict[str, float]]:
    import pandas as pd

    timings = pd.read_parquet(run_dir / "timings.parquet")
    shared = timings["stage"].str.startswith("shared:")
    fits = timings["stage"] == "descriptor_fit"  # each cell repeats its fit's row: once
    per_shape = timings[shared]  # each row one computation (a cache miss)
    per_fit = timings[fits].drop_duplicates(["descriptor", "device"])
    whole = pd.concat([timings[~shared & ~fits], per_shape, per_fit])
    table = whole.groupby(["stage", "device"])["seconds"].sum()
    return {f"{stage} [{device}]": round(float(s), 1) for (stage, device), s in table.items()}


@pytest.mark.slow
def test_bench_faust_r_full_test_set(data_root, tmp_path, monkeypatch):
    """All 190 unordered FAUST_r test pairs, cold then warm, with ``--jobs`` workers
    (``SHAPEBENCH_BENCH_JOBS``, default 2): each cell's pairs are matched in shards on
    the workers.

    ``SHAPEBENCH_BENCH_DESCRIPTORS`` / ``SHAPEBENCH_BENCH_MATCHERS`` pick the matrix
    (default: ``wks,diffusionnet`` x ``nn,fmap+zoomout-desc``); ``SHAPEBENCH_BENCH_CACHE=DIR``
    runs on that cache instead of the session's fresh one (e.g. a fresh folder holding only
    a copy of the DiffusionNet fit, ``fits/<fit_id>``, so that "cold" computes all derived
    data but does not refit for 22 minutes)."""
    from shapebench.evaluation.config import config_from_dict
    from shapebench.run.runner import run_benchmark

    if os.environ.get("SHAPEBENCH_BENCH_CACHE"):
        monkeypatch.setenv("SHAPEBENCH_CACHE", os.environ["SHAPEBENCH_BENCH_CACHE"])
    n_pairs = int(os.environ["SHAPEBENCH_BENCH_PAIRS"]) if os.environ.get("SHAPEBENCH_BENCH_PAIRS") else None
    jobs = int(os.environ.get("SHAPEBENCH_BENCH_JOBS", "2"))
    descriptors = _env_list("SHAPEBENCH_BENCH_DESCRIPTORS", ["wks", "diffusionnet"])
    matchers = _env_list("SHAPEBENCH_BENCH_MATCHERS", ["nn", "fmap+zoomout-desc"])
    config = _faust_r_config(n_pairs, descriptors, matchers)
    config["datasets"][0]["root"] = str(data_root)
    walls = {}
    for name in ("cold", "warm"):
        t0 = time.perf_counter()
        results = run_benchmark(config_from_dict(config), tmp_path / name, progress="cells",
                                jobs=jobs)
        walls[name] = time.perf_counter() - t0
        assert not results.meta.get("failed_cells")
        pairs = results.pairs[["source", "target"]].drop_duplicates()
        cells = {f"{i['descriptor']}+{i['matcher']}": i["wall_seconds"] for i in
                 (json.loads(p.read_text()) for p in (tmp_path / name / "cells").glob("*/cell.json"))}
        print(f"\nFAUST_r {name}: {len(pairs)} pairs, --jobs {jobs}, {walls[name]:.0f} s wall "
              f"(load {os.getloadavg()[0]:.1f}); map shards {results.meta['map_shards']}; "
              f"cells' own wall s (scoring, after their shards) {cells}; by stage: "
              f"{_stage_seconds(tmp_path / name)}", flush=True)
    if n_pairs:
        print(f"\nEXTRAPOLATED to 190 pairs from {n_pairs}: warm {walls['warm'] * 190 / n_pairs:.0f} s "
              "(per-pair cost x 190; fits and per-shape work not scaled separately)")


@pytest.mark.slow
def test_bench_faust_r_dask_workers(data_root, tmp_path, monkeypatch):
    """One descriptor (the last of ``SHAPEBENCH_BENCH_DESCRIPTORS``, default diffusionnet)
    + ``fmap+zoomout-desc`` on ``SHAPEBENCH_BENCH_DASK_PAIRS`` (default 40) FAUST_r test
    pairs, warm (a first run fills the cache), on a Dask ``LocalCluster`` of 1 and of 2
    worker processes with one thread each (``SHAPEBENCH_THREADS=1``: a worker is a core,
    so the single worker does not also use the second core through threads), and with
    2 local workers (``--jobs 2``). Goals: 2 workers >= 1.8x faster than 1, and a pair's
    matching CPU on 2 Dask workers within 10 % of 2 local ones. ``SHAPEBENCH_BENCH_CACHE``
    as above.

    ``SHAPEBENCH_BENCH_DASK_ROUNDS`` rounds (default 2), each running the three setups in
    turn into fresh run directories, the order rotated a round; each setup's best wall
    (and the matching CPU of its best round) is compared, so that a slow minute of a
    shared machine (its pace drifts by 1.2-1.7x) falls on every setup alike rather than on
    the one that happened to run then."""
    from distributed import LocalCluster

    from shapebench.evaluation.config import config_from_dict
    from shapebench.run.runner import run_benchmark

    if os.environ.get("SHAPEBENCH_BENCH_CACHE"):
        monkeypatch.setenv("SHAPEBENCH_CACHE", os.environ["SHAPEBENCH_BENCH_CACHE"])
    monkeypatch.setenv("SHAPEBENCH_THREADS", "1")
    n_pairs = int(os.environ.get("SHAPEBENCH_BENCH_DASK_PAIRS", "40"))
    rounds = int(os.environ.get("SHAPEBENCH_BENCH_DASK_ROUNDS", "2"))
    descriptor = _env_list("SHAPEBENCH_BENCH_DESCRIPTORS", ["diffusionnet"])[-1]
    config = _faust_r_config(n_pairs, [descriptor], ["fmap+zoomout-desc"])
    config["datasets"][0]["root"] = str(data_root)
    run_benchmark(config_from_dict(config), tmp_path / "warmup", progress=False, jobs=2)

    def local2(out: Path) -> float:  # each setup returns its wall seconds
        t0 = time.perf_counter()
        run_benchmark(config_from_dict(config), out, progress="cells", jobs=2)
        return time.perf_counter() - t0

    def dask(n_workers: int):
        def run(out: Path) -> float:
            with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                              dashboard_address=None) as cluster:
                t0 = time.perf_counter()  # the cluster's start left out
                results = run_benchmark(config_from_dict(config), out, progress="cells",
                                        scheduler=cluster.scheduler_address)
                wall = time.perf_counter() - t0
            assert not results.meta.get("failed_cells")
            print(f"map shards {results.meta['map_shards']}", flush=True)
            return wall
        return run

    setups = {"local2": local2, "dask1": dask(1), "dask2": dask(2)}
    walls: dict[str, list[float]] = {label: [] for label in setups}
    cpu: dict[str, list[float]] = {label: [] for label in setups}
    labels = list(setups)
    for r in range(rounds):
        shift = r % len(labels)
        for label in labels[shift:] + labels[:shift]:
            out = tmp_path / f"{label}-{r}"
            walls[label].append(setups[label](out))
            cpu[label].append(_matching_cpu(out) / n_pairs)
            print(f"\nround {r + 1}, {label}, {descriptor} + fmap+zoomout-desc, {n_pairs} pairs "
                  f"warm: {walls[label][-1]:.1f} s (load {os.getloadavg()[0]:.1f}); matching "
                  f"{cpu[label][-1]:.2f} CPU s a pair", flush=True)
    best = {label: int(np.argmin(walls[label])) for label in labels}
    wall = {label: walls[label][best[label]] for label in labels}
    pair = {label: cpu[label][best[label]] for label in labels}
    print(f"\nbest of {rounds} rounds: local --jobs 2 {wall['local2']:.1f} s, Dask 1 worker "
          f"{wall['dask1']:.1f} s, 2 workers {wall['dask2']:.1f} s")
    print(f"2 Dask workers against 1: {wall['dask1'] / wall['dask2']:.2f}x (goal >= 1.8x); "
          f"matching CPU a pair, 2 Dask workers against 2 local ones: {pair['dask2']:.2f} / "
          f"{pair['local2']:.2f} s = {pair['dask2'] / pair['local2']:.2f} (goal <= 1.10)")
    assert wall["dask1"] / wall["dask2"] >= GOAL_DASK_SPEEDUP
    assert pair["dask2"] / pair["local2"] <= 1.10


def _matching_cpu(run_dir: Path) -> float:
    """CPU seconds of the ``matching`` stage over a run's cells and shards."""
    import pandas as pd

    timings = pd.read_parquet(run_dir / "timings.parquet")
    rows = timings[(timings["stage"] == "matching") & (timings["device"] == "cpu-time")]
    return float(rows["seconds"].sum())


# -- (c) workers ------------------------------------------------------------------------
@pytest.mark.slow
def test_bench_workers(tmp_path):
    from distributed import LocalCluster

    from shapebench.evaluation.config import config_from_dict
    from shapebench.run.runner import run_benchmark

    config = config_from_dict({
        "name": "workers", "seed": 0, "max_queries": 200, "metrics": ["cmc", "geodesic_error"],
        "report": False, "datasets": [{"name": "synthetic", "options": {"preset": "default"},
                                       "n_pairs": 4}],
        "descriptors": [{"name": "hks"}, {"name": "wks"}],
        "matchers": [{"name": "nn"}, {"name": "fmap+zoomout"}]})
    run_benchmark(config, tmp_path / "warmup", progress=False)  # caches warm for every run
    walls = {}

    def timed(name: str, **kwargs) -> None:
        resources = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        run_benchmark(config, tmp_path / name, overwrite=True, progress=False, **kwargs)
        walls[name] = time.perf_counter() - t0
        cpu = resource.getrusage(resource.RUSAGE_CHILDREN).ru_utime - resources.ru_utime
        print(f"\n{name}: {walls[name]:.1f} s wall (children CPU {cpu:.1f} s, load "
              f"{os.getloadavg()[0]:.1f})", flush=True)

    timed("jobs1", jobs=1)
    timed("jobs2", jobs=2)
    for n_workers in (1, 2):
        with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            timed(f"dask{n_workers}", scheduler=cluster.scheduler_address)
    base = walls["jobs1"]
    print("\nspeed-ups against --jobs 1: " + ", ".join(f"{k} {base / v:.2f}x" for k, v in walls.items())
          + f"; 2 Dask workers against 1: {walls['dask1'] / walls['dask2']:.2f}x (goal >= 1.8x)")
    assert walls["dask1"] / walls["dask2"] >= GOAL_DASK_SPEEDUP
    assert walls["jobs1"] / walls["jobs2"] > 1.0  # two local workers at least beat one


if __name__ == "__main__":  # one stage of (a), in a fresh process
    print(json.dumps(run_stage(sys.argv[1], int(sys.argv[2]))))
