"""Train and evaluate both learned descriptors on a GPU machine, through the runner.

A short budget of the triplet CNN (registered ``oriented`` recipe) and DiffusionNet on
FAUST_r (train shapes 0-69, validation 70-79, test pairs among 80-99), nearest
neighbours and ``fmap+zoomout``, run by :func:`shapebench.runner.run_benchmark` like any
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
    from shapebench.testing import bumpy_ellipsoid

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
    from shapebench.geometry.io import read_mesh  # noqa: F401  (the project's readers)
    from shapebench.geometry.spectrum import compute_spectrum
    from shapebench.parallel import limit_threads

    limit_threads(1)
    shape, ks = task
    t0 = time.perf_counter()
    for k in ks:
        compute_spectrum(shape, k=k)
    return time.perf_counter() - t0


def warm_spectra(config: dict, jobs: int) -> dict:
    """Compute every shape's spectra on ``jobs`` processes into the cache; seconds taken."""
    from concurrent.futures import ProcessPoolExecutor

    from shapebench.config import config_from_dict
    from shapebench.pair import load_dataset_spec

    spec = config_from_dict(config).datasets[0]
    dataset = load_dataset_spec(spec)
    ks = tuple(k for k in SPECTRUM_KS if k < min(r.shape.n_vertices for r in dataset.records))
    t0 = time.perf_counter()
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        cpu = sum(pool.map(_spectra_of, [(r.shape, ks) for r in dataset.records]))
    return {"shapes": len(dataset.records), "ks": list(ks), "jobs": jobs,
            "wall_s": round(time.perf_counter() - t0, 2), "sum_of_task_s": round(cpu, 2)}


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

    from shapebench.config import config_from_dict
    from shapebench.runner import run_benchmark

    config = configuration(args.device, args.dry_run, args.minutes, args.n_pairs,
                           dry_data=args.out / "dry_run_data")
    if args.data_root and not args.dry_run:
        config["datasets"][0]["root"] = args.data_root
    t0 = time.perf_counter()
    warm = warm_spectra(config, max(1, args.jobs)) if not args.dry_run else None
    results = run_benchmark(config_from_dict(config), args.out, jobs=1, progress="cells")
    summary = {"config": config, "warm_spectra": warm, "wall_s": round(time.perf_counter() - t0, 2),
               "failed_cells": results.meta.get("failed_cells", []),
               **summarise(results, device_label)}
    (args.out / "gpu_run.json").write_text(json.dumps(summary, indent=2, default=str))
    out_env = os.environ.get("OUT")
    if out_env:
        for name in ("gpu_run.json", "timings.parquet", "scores.parquet"):
            if (args.out / name).is_file():
                shutil.copy(args.out / name, Path(out_env) / name)
    sys.stdout.write(json.dumps({k: summary[k] for k in ("device", "wall_s", "cuda_rows",
                                                         "failed_cells")}) + "\n")
    return 1 if summary["failed_cells"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
