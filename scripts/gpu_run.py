"""Train and evaluate both learned descriptors on a GPU machine, through the runner.

A short budget of the triplet CNN (registered ``oriented`` recipe) and DiffusionNet on
FAUST_r (train shapes 0-69, validation 70-79, test pairs among 80-99), nearest
neighbours and ``fmap+zoomout``, run by :func:`shapebench.run.runner.run_benchmark` like any
configuration: the run's ``timings`` table holds, beside the CPU wall clock, the CUDA-event
time of every GPU stage (``descriptor_compute`` on ``cuda:<GPU>``) and of the fits'
training steps (``descriptor_fit`` on ``cuda:<GPU>``, from ``fit.json``).

On a GPU machine whose image lacks the native dependencies (potpourri3d,
robust-laplacian) and has no network, first install the wheelhouse that
``scripts/build_wheelhouse.py`` built here (it also holds shapebench's own wheel)::

    python scripts/gpu_run.py --wheelhouse .whl --data-root shared/data --out runs/gpu

pymeshlab is not needed (its wheel alone is larger than the wheelhouse may be): meshes are
read by the project's own readers, and the script refuses to import pymeshlab, so a path
that needed it fails here rather than on the GPU machine.

Before the run, the spectra every stage needs are computed in parallel on all CPU cores
(one process per core, one thread each) into the content-keyed cache, so that the fits,
which compute them one shape at a time, find them there.

Then the matching core alone (:func:`matching_timings`): the fused nearest-neighbour
kernel on ZoomOut's schedule (5,000 x 5,000 rows, k = 30 -> 140 by 5) and one
``fmap+zoomout`` pair (FAUST_r 086 -> 089 from ``--data-root``; the dry run's first two
shapes otherwise), each on the CPU (numpy, one thread) and on the device (torch), with the
ratio and the agreement of the two maps, under ``matching`` in ``gpu_run.json``. The dry
run times the torch path on the CPU (the CUDA path's arithmetic).

``--device cpu --dry-run`` runs the same script with tiny budgets on a small dataset it
writes as OFF and ``.vts`` files in FAUST_r's layout (:func:`write_dry_run_data`), read
back by the project's readers (seconds; a test of the default suite). It writes
``gpu_run.json`` (the timings by stage and device, the scores, the machine) to ``--out``
and, when ``$OUT`` is set, copies it and the run's ``timings.parquet`` and
``scores.parquet`` there.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

logger = logging.getLogger("gpu_run")

#: Spectrum sizes the configuration's components ask for (WKS and the matchers 200, the
#: triplet CNN's features ``k_eigs`` 200, DiffusionNet ``k_eig``).
SPECTRUM_KS = (200, 128)


def install_wheelhouse(folder: Path, target: Path) -> None:
    """``pip install`` every wheel of ``folder`` into ``target`` (no index, no deps) and put
    ``target`` first on ``sys.path``."""
    wheels = sorted(str(p) for p in folder.glob("*.whl"))
    if not wheels:
        raise SystemExit(f"{folder}: no wheels (build them with scripts/build_wheelhouse.py)")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps",
                    "--no-compile", "--no-cache-dir", "--upgrade", "--target", str(target),
                    *wheels], check=True)
    sys.path.insert(0, str(target))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])


def forbid_pymeshlab() -> None:
    """Make ``import pymeshlab`` fail: the GPU path must run without it."""
    sys.modules["pymeshlab"] = None  # type: ignore[assignment]


def write_dry_run_data(folder: Path, n_shapes: int = 7, subdivisions: int = 2) -> dict:
    """A small dataset on disk for the dry run, read back by the project's own readers.

    ``n_shapes`` smooth, non-rigid deformations of a bumpy ellipsoid (162 vertices; no
    pymeshlab, no network), each with its vertices shuffled, as OFF files with 1-based
    ``.vts`` ground truth (``corres/``): the layout of FAUST_r. Returns the ``folder``
    dataset's options (train 4 shapes, val 1, test the rest).
    """
    import numpy as np

    from shapebench.geometry.io import write_mesh
    from shapebench.geometry.shape import Shape
    from shapebench.kinds.testing import bumpy_ellipsoid

    base = bumpy_ellipsoid(subdivisions)
    rng = np.random.default_rng(0)
    (folder / "corres").mkdir(parents=True, exist_ok=True)
    names = [f"shape_{i:03d}" for i in range(n_shapes)]
    for name in names:
        v = base.vertices * (1.0 + 0.08 * np.sin(rng.uniform(1, 3) * base.vertices[:, [1, 2, 0]]))
        perm = rng.permutation(base.n_vertices)  # vertex j of this mesh is base vertex perm[j]
        inverse = np.argsort(perm)
        write_mesh(folder / f"{name}.off", Shape(v[perm], inverse[base.faces], name=name))
        (folder / "corres" / f"{name}.vts").write_text("".join(f"{i + 1}\n" for i in inverse))
    return {"splits": {"train": names[:4], "val": names[4:5], "test": names[5:]},
            "pairs_file": ""}


def configuration(device: str, dry_run: bool, minutes: float, n_pairs: int,
                  dry_data: Path | None = None) -> dict:
    """The run's configuration: FAUST_r with short fits, or the dry run's data with tiny ones."""
    if dry_run:
        dataset = {"name": "folder", "label": "dry_run", "root": str(dry_data),
                   "options": write_dry_run_data(dry_data), "pairs": "sampled", "n_pairs": 1}
        tcnn = {"recipe": "oriented", "n_triplets": 64, "n_feature_points": 24,
                "n_val_triplets": 32, "epochs": 1, "max_minutes": 0.05, "eval_every": 1,
                "batch_size": 32, "amp": "off", "device": device, "progress": False}
        dn = {"width": 16, "n_blocks": 1, "out_dim": 16, "k_eig": 32, "n_wks": 16,
              "max_steps": 4, "eval_every": 2, "n_val_shapes": 1, "n_feature_points": 64,
              "batch_triplets": 64, "n_contrastive": 64, "amp": "off", "device": device,
              "progress": False}
        matchers = [{"name": "nn"}]
        max_queries = 40
    else:
        dataset = {"name": "faust_r", "label": "FAUST_r", "options": {"split": "paper"},
                   "pairs": "sampled", "n_pairs": n_pairs}
        tcnn = {"recipe": "oriented", "max_minutes": minutes, "device": device, "progress": False}
        dn = {"k_eig": 128, "max_minutes": minutes, "max_steps": 100_000, "eval_every": 100,
              "device": device, "progress": False}
        matchers = [{"name": "nn"}, {"name": "fmap+zoomout"}]
        max_queries = 1000
    return {"name": "gpu_run" + ("_dry" if dry_run else ""), "seed": 0,
            "metrics": ["cmc", "geodesic_error"], "max_queries": max_queries,
            "geodesic_method": "heat", "datasets": [dataset],
            "descriptors": [{"name": "triplet_cnn", "params": tcnn},
                            {"name": "diffusionnet", "params": dn}],
            "matchers": matchers, "report": False}


def _spectra_of(task: tuple) -> float:
    from shapebench.core.parallel import limit_threads
    from shapebench.geometry.io import read_mesh  # noqa: F401  (the project's readers)
    from shapebench.geometry.spectrum import compute_spectrum

    limit_threads(1)
    shape, ks = task
    t0 = time.perf_counter()
    for k in ks:
        compute_spectrum(shape, k=k)
    return time.perf_counter() - t0


def warm_spectra(config: dict, jobs: int) -> dict:
    """Compute every shape's spectra on ``jobs`` processes into the cache; seconds taken."""
    from concurrent.futures import ProcessPoolExecutor

    from shapebench.evaluation.config import config_from_dict
    from shapebench.evaluation.pair import load_dataset_spec

    spec = config_from_dict(config).datasets[0]
    dataset = load_dataset_spec(spec)
    ks = tuple(k for k in SPECTRUM_KS if k < min(r.shape.n_vertices for r in dataset.records))
    t0 = time.perf_counter()
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        cpu = sum(pool.map(_spectra_of, [(r.shape, ks) for r in dataset.records]))
    return {"shapes": len(dataset.records), "ks": list(ks), "jobs": jobs,
            "wall_s": round(time.perf_counter() - t0, 2), "sum_of_task_s": round(cpu, 2)}


def _cpu_seconds(work) -> tuple[float, object]:
    t0 = time.process_time()
    out = work()
    return time.process_time() - t0, out


def _wall_seconds(work) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = work()
    return time.perf_counter() - t0, out


def matching_timings(device: str, pair_files: tuple[Path, Path], n_rows: int = 5000) -> dict:
    """The NN kernel and one fmap+zoomout pair, CPU (numpy, one thread) against ``device``
    (torch: CUDA, or the CPU for the dry run), best of 2 (module notes)."""
    import numpy as np
    from threadpoolctl import threadpool_limits

    from shapebench.descriptors import make_descriptor
    from shapebench.geometry.io import read_mesh
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.matching.base import MatchInput
    from shapebench.matching.nn_kernels import nearest_indices, nearest_indices_torch_cpu
    from shapebench.matching.registry import make_matcher

    rng = np.random.default_rng(0)
    schedule = list(range(30, 141, 5))
    arrays = [(rng.standard_normal((n_rows, k)).astype(np.float32),
               rng.standard_normal((n_rows, k)).astype(np.float32)) for k in schedule]
    out: dict = {"device": device, "kernel_schedule": f"{n_rows} x {n_rows}, k = 30..140 by 5"}
    with threadpool_limits(1):
        cpu, ref = min((_cpu_seconds(lambda: [nearest_indices(x, y) for x, y in arrays])
                        for _ in range(2)), key=lambda r: r[0])
    on_device = (lambda: [nearest_indices(x, y, device="cuda") for x, y in arrays]) \
        if device == "cuda" else (lambda: [nearest_indices_torch_cpu(x, y) for x, y in arrays])
    on_device()  # warm-up (CUDA context, kernels)
    dev, got = min((_wall_seconds(on_device) for _ in range(2)), key=lambda r: r[0])
    out["kernel"] = {"cpu_s": round(cpu, 4), "device_s": round(dev, 4),
                     "cpu_over_device": round(cpu / dev, 2) if dev > 0 else None,
                     "agreement": float(np.mean([np.mean(a == b) for a, b in zip(ref, got, strict=True)]))}
    shapes = [read_mesh(path) for path in pair_files]
    spectra = [compute_spectrum(shape, k=200 if shape.n_vertices > 400 else 60) for shape in shapes]
    wks = make_descriptor("wks")
    sides = [MatchInput(shape, wks.compute_from_spectrum(spec), (lambda spec=spec: spec))
             for shape, spec in zip(shapes, spectra, strict=True)]
    k_end = min(140, spectra[0].k, spectra[1].k)
    params = {"zoomout.k_end": k_end}
    cpu_matcher = make_matcher("fmap+zoomout", **params)
    with threadpool_limits(1):
        cpu, ref = min((_cpu_seconds(lambda: cpu_matcher.match(*sides)) for _ in range(2)),
                       key=lambda r: r[0])
    row = {"pair": [p.stem for p in pair_files], "n_vertices": [s.n_vertices for s in shapes],
           "cpu_s": round(cpu, 4)}
    if device == "cuda":
        gpu_matcher = make_matcher("fmap+zoomout", **params, **{"fmap.device": "cuda",
                                                                 "zoomout.device": "cuda"})
        gpu_matcher.match(*sides)
        dev, got = min((_wall_seconds(lambda: gpu_matcher.match(*sides)) for _ in range(2)),
                       key=lambda r: r[0])
        row.update({"device_s": round(dev, 4), "cpu_over_device": round(cpu / dev, 2),
                    "agreement": float(np.mean(ref.target == got.target))})
    out["fmap+zoomout"] = row
    return out


def summarise(results, device_label: str) -> dict:
    """Seconds by stage and device (CUDA events where a GPU ran) and the scores."""
    timings = results.timings
    by_stage = {}
    if len(timings):
        table = timings.groupby(["descriptor", "stage", "device"])["seconds"].sum().round(3)
        for (descriptor, stage, device), seconds in table.items():
            by_stage.setdefault(descriptor, {}).setdefault(stage, {})[device] = float(seconds)
    scores = results.scores
    keep = scores[scores["metric"].isin(["cmc@1", "correct@0.25", "mean_error"])]
    return {"device": device_label, "timings": by_stage,
            "scores": keep[["dataset", "descriptor", "matcher", "metric", "normalization",
                            "value"]].to_dict(orient="records"),
            "cuda_rows": int(timings["device"].astype(str).str.startswith("cuda").sum())
            if len(timings) else 0}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda", choices=("cuda", "cpu"))
    parser.add_argument("--dry-run", action="store_true",
                        help="synthetic data, tiny budgets: checks the script end to end")
    parser.add_argument("--wheelhouse", type=Path, help="install these wheels first")
    parser.add_argument("--site", type=Path, default=Path("/tmp/shapebench-site"),
                        help="where --wheelhouse installs")
    parser.add_argument("--data-root", help="root of the real data (FAUST_r)")
    parser.add_argument("--out", type=Path, default=Path("runs/gpu_run"))
    parser.add_argument("--minutes", type=float, default=3.0, help="training budget per fit")
    parser.add_argument("--n-pairs", type=int, default=20, help="FAUST_r test pairs")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                        help="processes for the spectra computed before the run")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    if args.wheelhouse:
        install_wheelhouse(args.wheelhouse, args.site)
    forbid_pymeshlab()
    import torch

    if args.device == "cuda" and not torch.cuda.is_available():
        sys.stderr.write("gpu_run: --device cuda but torch sees no GPU\n")
        return 2
    device_label = torch.cuda.get_device_name(0) if args.device == "cuda" else "cpu"

    from shapebench.evaluation.config import config_from_dict
    from shapebench.run.runner import run_benchmark

    config = configuration(args.device, args.dry_run, args.minutes, args.n_pairs,
                           dry_data=args.out / "dry_run_data")
    if args.data_root and not args.dry_run:
        config["datasets"][0]["root"] = args.data_root
    t0 = time.perf_counter()
    warm = warm_spectra(config, max(1, args.jobs)) if not args.dry_run else None
    results = run_benchmark(config_from_dict(config), args.out, jobs=1, progress="cells")
    if args.dry_run:
        names = sorted((args.out / "dry_run_data").glob("*.off"))[:2]
    else:
        folder = Path(args.data_root or "shared/data") / "SGA18" / "FAUST" / "vtx_5k"
        names = [folder / "tr_reg_086.off", folder / "tr_reg_089.off"]
    matching = matching_timings(args.device, tuple(names), 500 if args.dry_run else 5000)
    summary = {"config": config, "warm_spectra": warm, "wall_s": round(time.perf_counter() - t0, 2),
               "failed_cells": results.meta.get("failed_cells", []), "matching": matching,
               **summarise(results, device_label)}
    (args.out / "gpu_run.json").write_text(json.dumps(summary, indent=2, default=str))
    out_env = os.environ.get("OUT")
    if out_env:
        for name in ("gpu_run.json", "timings.parquet", "scores.parquet"):
            if (args.out / name).is_file():
                shutil.copy(args.out / name, Path(out_env) / name)
    sys.stdout.write(json.dumps({k: summary[k] for k in ("device", "wall_s", "cuda_rows",
                                                         "failed_cells", "matching")}) + "\n")
    return 1 if summary["failed_cells"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
