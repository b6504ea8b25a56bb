"""What the benchmark runner cannot express, for docs/triplet_cnn.md: feature ablations
without a network and throughput micro-benchmarks of the triplet CNN on FAUST_r.

Training, evaluating a checkpoint and the HKS/WKS baselines are ``shapebench run`` with
the committed configurations (``learned_faust_r_tcnn_select``, ``learned_faust_r_tcnn``;
a saved model through ``weights = "path"``), not this script.

Results go to the runner's tables, in ``--out`` (default ``runs/triplet_cnn_experiments``):
ablation hit rates to ``scores.parquet`` (the runner's ``scores`` columns; ``descriptor``
is the ablation variant, ``descriptor_params`` the recipe as JSON), timings to
``timings.parquet`` (the ``timings`` columns); each call appends its rows. FAUST_r is read
from ``--data`` (default ``$SHAPEBENCH_DATA`` or ``../shared/data``); paper split: train
0-69, val 70-79, test 80-99. Spectra go to the shapebench cache (``$SHAPEBENCH_CACHE``).

Subcommands
-----------
``ablate``      Raw flattened features (no CNN) of a recipe, each ball alone, histogram
                only, covariance only, the point's own signature: hit rates on a subset
                (5 shapes, 10 pairs, 1,000 queries per pair) of val or test, with HKS and
                WKS on the same subset. ``--override JSON`` changes recipe fields.
``throughput``  Training steps per second: fp32 / channels-last / bf16 / torch.compile,
                and how far bf16 drifts from fp32.
``timing``      Cold descriptor computation of one 5K-vertex mesh, by stage.
``gpu-data``    Writes real FAUST_r features (< 60 MiB) for
                scripts/gpu_check_triplet_cnn.py.

Examples
--------
    python scripts/triplet_cnn_experiments.py ablate --recipe paper --split val
    python scripts/triplet_cnn_experiments.py --threads 1 throughput --steps 20
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
logger = logging.getLogger("triplet_cnn_experiments")


# -- data ----------------------------------------------------------------------------------
def load_faust(data: str | None):
    from shapebench.datasets.registry import load_dataset

    root = data or os.environ.get("SHAPEBENCH_DATA") or str(REPO.parent / "shared" / "data")
    return load_dataset("faust_r", root=root, split="paper", progress=False)


def subset_pairs(dataset, split: str, n_shapes: int = 5) -> list[tuple[str, str]]:
    """10 pairs among ``n_shapes`` evenly spaced shapes of a split (for costly ablations)."""
    names = list(dataset.splits[split])
    pick = [names[i] for i in np.linspace(0, len(names) - 1, n_shapes).round().astype(int)]
    return [(a, b) for i, a in enumerate(pick) for b in pick[i + 1:]]


def hit_rates_over_pairs(dataset, pairs, describe, n_queries: int | None = None, seed: int = 0,
                         ks=(1, 10, 50)) -> dict[str, float]:
    """Mean over pairs of the exact-vertex top-k hit rates.

    ``describe(name, rows)`` returns descriptors of the shape's ``rows`` (all when None).
    """
    from shapebench.datasets.base import ground_truth_pairs
    from shapebench.matching.cmc import cmc_exact

    rng = np.random.default_rng(seed)
    cache: dict[str, np.ndarray] = {}
    rates = {k: [] for k in ks}
    for a, b in pairs:
        gt = ground_truth_pairs(dataset[a], dataset[b])
        if n_queries is not None and gt.shape[0] > n_queries:
            gt = gt[np.sort(rng.choice(gt.shape[0], n_queries, replace=False))]
        for name in (a, b):
            if name not in cache:
                cache[name] = describe(name)
        result = cmc_exact(cache[a], cache[b], gt, max_rank=max(ks))
        for k in ks:
            rates[k].append(result.at(k))
    return {f"top{k}": float(np.mean(v)) for k, v in rates.items()} | {"pairs": len(pairs)}


def append_rows(args, table: str, rows: list[dict]) -> Path:
    """Append rows to ``<out>/<table>.parquet`` with the runner's columns for that table
    (:data:`shapebench.run.results.COLUMNS`), written atomically."""
    import pandas as pd

    from shapebench.run.results import COLUMNS

    unknown = {k for row in rows for k in row} - set(COLUMNS[table])
    if unknown:
        raise ValueError(f"{table}: columns {sorted(unknown)} are not the runner's")
    path = Path(args.out) / f"{table}.parquet"
    path.parent.mkdir(parents=True, exist_ok=True)
    new = pd.DataFrame(rows, columns=list(COLUMNS[table]))
    frame = pd.concat([pd.read_parquet(path), new], ignore_index=True) if path.is_file() else new
    tmp = path.with_name(f".tmp-{path.name}")
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, path)
    for row in rows:
        logger.info("%s: %s", table, {k: v for k, v in row.items() if k != "cell_id"})
    return path


def score_rows(cell_id: str, dataset: str, descriptor: str, params: dict,
               rates: dict[str, float]) -> list[dict]:
    """``scores`` rows (``cmc@k``) of one ablation variant."""
    return [{"cell_id": cell_id, "seed": 0, "dataset": dataset, "descriptor": descriptor,
             "descriptor_params": json.dumps(params, sort_keys=True, default=str),
             "matcher": "-", "metric": f"cmc@{key[3:]}", "value": float(value),
             "n": int(rates["pairs"]), "normalization": None, "geodesic_solver": None}
            for key, value in rates.items() if key.startswith("top")]


def timing_rows(cell_id: str, descriptor: str, timings: dict[str, float], device: str,
                shape: str = "") -> list[dict]:
    """``timings`` rows (stage, seconds) of a micro-benchmark: the ``*_s`` entries."""
    return [{"cell_id": cell_id, "seed": 0, "dataset": "FAUST_r", "descriptor": descriptor,
             "matcher": "-", "stage": stage, "seconds": float(value), "device": device,
             "shape": shape} for stage, value in timings.items()
            if stage.endswith("_s") and isinstance(value, (int, float))]


def _digest(payload) -> str:
    import hashlib

    return hashlib.sha1(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:10]


# -- subcommands ---------------------------------------------------------------------------
def _recipe_from_args(args):
    from shapebench.descriptors.triplet_cnn.features import get_recipe, with_overrides

    recipe = get_recipe(args.recipe)
    if args.override:
        overrides = json.loads(args.override)
        for key in ("radii",):
            if key in overrides:
                overrides[key] = tuple(overrides[key])
        if "signature" in overrides:
            overrides["signature"] = tuple(tuple(p) for p in overrides["signature"])
        recipe = with_overrides(recipe, name=f"{recipe.name}+override", **overrides)
    return recipe


def cmd_ablate(args) -> None:
    from shapebench.descriptors.spectral import HKS, WKS
    from shapebench.descriptors.triplet_cnn import features as F

    ds = load_faust(args.data)
    recipe = _recipe_from_args(args)
    train = ds.split("train")[::7][:args.norm_shapes]
    t = time.perf_counter()
    norm = F.fit_normalisation([F.shape_spectrum(r.shape, recipe) for r in train], recipe,
                               n_points=200, seed=0, shapes=[r.shape for r in train])
    fit_s = time.perf_counter() - t
    pairs = subset_pairs(ds, args.split)
    names = sorted({n for p in pairs for n in p})
    parts: dict[str, dict[str, np.ndarray]] = {}
    t = time.perf_counter()
    for name in names:
        spectrum = F.shape_spectrum(ds[name].shape, recipe)
        out = F.features_from_spectrum(spectrum, recipe, norm, parts=True, shape=ds[name].shape)
        sig = F.standardized_signature(spectrum, recipe, norm)
        n = out["image"].shape[0]
        parts[name] = {"image": out["image"].reshape(n, -1).astype(np.float16),
                       "his": out["his"].reshape(n, 4, -1).astype(np.float16),
                       "cov": (norm.cov_scale * out["cov"]).reshape(n, 4, -1).astype(np.float16),
                       "signature": sig.astype(np.float32)}
        if recipe.orientation:
            parts[name]["orientation"] = F.scaled_orientation(ds[name].shape, spectrum, recipe,
                                                              norm).astype(np.float32)
    features_s = (time.perf_counter() - t) / len(names)
    variants = {
        "raw_image": lambda p: p["image"],
        **{f"ball{i + 1}_only": (lambda p, i=i: p["image"].reshape(p["image"].shape[0], -1, 64, 64)[
            :, :, 32 * (i // 2):32 * (i // 2) + 32, 32 * (i % 2):32 * (i % 2) + 32].reshape(
            p["image"].shape[0], -1)) for i in range(4)},
        "his_only": lambda p: p["his"].reshape(p["his"].shape[0], -1),
        "cov_only": lambda p: p["cov"].reshape(p["cov"].shape[0], -1),
        "signature_only": lambda p: p["signature"],
    }
    if recipe.orientation:  # the orientation samples alone, and beside the signature
        variants["orientation_only"] = lambda p: p["orientation"]
        variants["third_channel_only"] = lambda p: p["image"].reshape(
            p["image"].shape[0], -1, 64, 64)[:, 2].reshape(p["image"].shape[0], -1)
        for weight in (0.25, 0.5, 1.0):
            variants[f"signature+{weight}*orientation"] = (
                lambda p, w=weight: np.concatenate([p["signature"], w * p["orientation"]], 1))
    params = {"recipe": recipe.to_dict(), "queries_per_pair": args.queries,
              "norm_shapes": len(train)}
    dataset = f"FAUST_r {args.split} subset"
    cell = f"ablation__{_digest([params, args.split])}"
    rows = []
    for variant, fn in variants.items():
        rates = hit_rates_over_pairs(ds, pairs, lambda n, fn=fn: np.asarray(fn(parts[n]),
                                                                             np.float32),
                                     n_queries=args.queries)
        rows += score_rows(cell, dataset, f"{recipe.name}:{variant}", params, rates)
    if args.with_baselines:
        for name, desc in [("hks", HKS()), ("wks", WKS())]:
            rates = hit_rates_over_pairs(ds, pairs, lambda n, d=desc: d.compute_cached(
                ds[n].shape), n_queries=args.queries)
            rows += score_rows(cell, dataset, name, {"params": desc.get_params()}, rates)
    append_rows(args, "scores", rows)
    append_rows(args, "timings", timing_rows(cell, recipe.name, {
        "fit_normalisation": fit_s, "features_per_shape": features_s}, "cpu"))


def cmd_throughput(args) -> None:
    import torch

    from shapebench.descriptors.triplet_cnn.network import TripletNetwork, triplet_loss

    torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(0)
    batches = [torch.rand(192, 1, 64, 64, generator=gen) for _ in range(4)]
    results = {}
    reference = None
    for name, amp, cl, comp in [("fp32", "off", False, False), ("fp32+channels_last", "off", True,
                                                                 False),
                                ("bf16+channels_last", "bf16", True, False),
                                ("fp32+channels_last+compile", "off", True, True),
                                ("bf16+channels_last+compile", "bf16", True, True)]:
        if comp and not args.compile:
            continue
        torch.manual_seed(0)
        net = TripletNetwork()
        if cl:
            net = net.to(memory_format=torch.channels_last)
        fn = torch.compile(net.cnn) if comp else net.cnn
        opt = torch.optim.SGD(net.parameters(), lr=0.01, momentum=0.9, weight_decay=5e-4)

        def step(x, cl=cl, amp=amp, fn=fn, opt=opt):
            if cl:
                x = x.contiguous(memory_format=torch.channels_last)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp == "bf16"):
                z = fn(x)
            za, zp, zn = torch.chunk(z.float(), 3)
            loss = triplet_loss(za, zp, zn)
            opt.zero_grad()
            loss.backward()
            opt.step()
            return float(loss)

        t = time.perf_counter()
        step(batches[0])  # warm-up (compilation)
        warm = time.perf_counter() - t
        losses = []
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for i in range(args.steps):
            losses.append(step(batches[i % len(batches)]))
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        with torch.no_grad():
            net.eval()
            out = fn(batches[0].contiguous(memory_format=torch.channels_last) if cl
                     else batches[0])
        if reference is None:
            reference = (losses, out.float())
        drift = float((out.float() - reference[1]).norm() / reference[1].norm())
        results[name] = {"triplets_per_s_wall": 64 * args.steps / wall,
                         "triplets_per_s_cpu": 64 * args.steps / cpu * args.threads,
                         "warmup_s": warm, "final_loss": losses[-1],
                         "ref_final_loss": reference[0][-1],
                         "output_rel_diff_vs_fp32_after_training": drift}
        logger.info("throughput %s: %s", name, results[name])
        append_rows(args, "timings", timing_rows(
            f"throughput__{_digest([name, args.threads, args.steps])}", f"triplet_cnn {name}",
            {"step_wall_s": wall / args.steps, "step_cpu_s": cpu / args.steps,
             "warmup_s": warm}, f"cpu ({args.threads} threads)"))


def cmd_timing(args) -> None:
    import torch

    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor
    from shapebench.descriptors.triplet_cnn import features as F
    from shapebench.descriptors.triplet_cnn.network import DescriptorCNN
    from shapebench.geometry.cache import Cache

    torch.set_num_threads(args.threads)
    ds = load_faust(args.data)
    shape = ds[args.shape].shape
    for recipe_name in ("paper", "improved"):
        recipe = F.get_recipe(recipe_name)
        desc = TripletCNNDescriptor(recipe=recipe_name, num_threads=args.threads)
        if args.checkpoint:
            desc.load(args.checkpoint.replace("{recipe}", recipe_name))
        else:  # timing does not depend on the weights: a fresh network, norm from 1 shape
            desc.model_ = DescriptorCNN(in_channels=recipe.n_channels).eval()
            desc.norm_ = F.fit_normalisation([F.shape_spectrum(ds["tr_reg_000"].shape, recipe)],
                                             recipe, n_points=50)
            desc.recipe_ = recipe.to_dict()
            desc.history_, desc.train_info_ = [], {}
        timings = desc.time_compute(shape, cache=Cache(None))  # cold: no cached spectrum
        append_rows(args, "timings", timing_rows(
            f"timing__{_digest([recipe_name, args.shape, args.threads])}",
            f"triplet_cnn {recipe_name}", timings, str(timings.get("device", "cpu")),
            args.shape))


def cmd_gpu_data(args) -> None:
    """Features of 800 template points on 6 train and 2 val shapes, float16 (~52 MB)."""
    from shapebench.descriptors.triplet_cnn import features as F

    ds = load_faust(args.data)
    recipe = F.get_recipe(args.recipe)
    train = ds.split("train")[::10][:6]
    val = ds.split("val")[:2]
    norm = F.fit_normalisation([F.shape_spectrum(r.shape, recipe) for r in train], recipe,
                               n_points=200)
    rng = np.random.default_rng(0)
    common = np.flatnonzero(np.all([r.template_to_vertex >= 0 for r in train + val], axis=0))
    template = np.sort(rng.choice(common, size=args.points, replace=False))
    out = {}
    for tag, records in (("train", train), ("val", val)):
        feats = [F.multiscale_features(r.shape, recipe, norm, rows=r.template_to_vertex[template])
                 for r in records]
        out[f"{tag}_features"] = np.stack(feats).astype(np.float16)  # (shapes, points, 64, 64)
    out["template_points"] = template
    path = Path(args.npz)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out, recipe=np.frombuffer(json.dumps(recipe.to_dict()).encode(),
                                                          dtype=np.uint8))
    logger.info("gpu-data: %s (%d bytes; train %s, val %s)", path, path.stat().st_size,
                [r.name for r in train], [r.name for r in val])


# -- main ----------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--out", default="runs/triplet_cnn_experiments",
                        help="folder of the scores/timings tables")
    parser.add_argument("--threads", type=int, default=1)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("ablate")
    p.add_argument("--recipe", default="paper")
    p.add_argument("--override", default=None, help="JSON dict of recipe fields")
    p.add_argument("--split", default="val")
    p.add_argument("--queries", type=int, default=1000)
    p.add_argument("--norm-shapes", type=int, default=10)
    p.add_argument("--with-baselines", action="store_true")
    p.set_defaults(func=cmd_ablate)
    p = sub.add_parser("throughput")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--compile", action="store_true")
    p.set_defaults(func=cmd_throughput)
    p = sub.add_parser("timing")
    p.add_argument("--shape", default="tr_reg_080")
    p.add_argument("--checkpoint", default=None, help="path, '{recipe}' replaced by the recipe")
    p.set_defaults(func=cmd_timing)
    p = sub.add_parser("gpu-data")
    p.add_argument("--recipe", default="improved")
    p.add_argument("--points", type=int, default=800)
    p.add_argument("--npz", default=".gpu_data/faust_r_triplet_cnn.npz")
    p.set_defaults(func=cmd_gpu_data)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
