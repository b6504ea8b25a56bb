"""Experiments behind docs/triplet_cnn.md: the triplet_cnn descriptor on FAUST_r.

Every subcommand appends one JSON line per result to ``runs/triplet_cnn/results.jsonl``
(``--results`` to change), so the numbers in the notes can be traced and re-run.
FAUST_r is read from ``--data`` (default ``$SHAPEBENCH_DATA`` or ``../shared/data``);
paper split: train 0-69, val 70-79, test 80-99. Spectra, baseline descriptors and
training features go to the shapebench cache (``$SHAPEBENCH_CACHE``).

Subcommands
-----------
``baselines``   HKS and WKS hit rates (exact-vertex CMC, top 1/10/50) on val and test.
``ablate``      Raw flattened features (no CNN) of a recipe, each ball alone, histogram
                only, covariance only, the point's own signature: hit rates on a subset
                (5 shapes, 10 pairs, 1,000 queries per pair) of val or test, with HKS and
                WKS on the same subset. ``--override JSON`` changes recipe fields.
``train``       Fit on the train split (validation: the val split), save a checkpoint,
                evaluate on val and test.
``evaluate``    Hit rates of a saved checkpoint on val and test.
``throughput``  Training steps per second: fp32 / channels-last / bf16 / torch.compile,
                and how far bf16 drifts from fp32.
``timing``      Cold descriptor computation of one 5K-vertex mesh, by stage.
``gpu-data``    Writes real FAUST_r features (< 60 MiB) for
                scripts/gpu_check_triplet_cnn.py.
``report``      Markdown tables of the latest results (what docs/triplet_cnn.md shows).

Examples
--------
    python scripts/triplet_cnn_experiments.py baselines
    python scripts/triplet_cnn_experiments.py ablate --recipe paper --split val
    python scripts/triplet_cnn_experiments.py train --recipe paper --minutes 15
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


def eval_pairs(dataset, split: str) -> list[tuple[str, str]]:
    """Unordered pairs (a < b) of a split: 45 for val, 190 for test."""
    names = list(dataset.splits[split])
    return [(a, b) for i, a in enumerate(names) for b in names[i + 1:]]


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


def record(args, row: dict) -> None:
    row = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), **row}
    path = Path(args.results)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        handle.write(json.dumps(row, default=str) + "\n")
    print(json.dumps(row, default=str), flush=True)


# -- subcommands ---------------------------------------------------------------------------
def cmd_baselines(args) -> None:
    from shapebench.descriptors.spectral import HKS, WKS

    ds = load_faust(args.data)
    for name, desc in [("hks", HKS()), ("wks", WKS()), ("hks_paper", HKS(recipe="chen2018"))]:
        for split in args.splits:
            t = time.perf_counter()
            rates = hit_rates_over_pairs(ds, eval_pairs(ds, split),
                                         lambda n, d=desc: d.compute_cached(ds[n].shape))
            record(args, {"what": "baseline", "descriptor": name, "params": desc.get_params(),
                          "split": split, **rates, "seconds": time.perf_counter() - t})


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
                               n_points=200, seed=0)
    fit_s = time.perf_counter() - t
    pairs = subset_pairs(ds, args.split)
    names = sorted({n for p in pairs for n in p})
    parts: dict[str, dict[str, np.ndarray]] = {}
    t = time.perf_counter()
    for name in names:
        spectrum = F.shape_spectrum(ds[name].shape, recipe)
        out = F.features_from_spectrum(spectrum, recipe, norm, parts=True)
        sig = F.standardized_signature(spectrum, recipe, norm)
        n = out["image"].shape[0]
        parts[name] = {"image": out["image"].reshape(n, -1).astype(np.float16),
                       "his": out["his"].reshape(n, 4, -1).astype(np.float16),
                       "cov": (norm.cov_scale * out["cov"]).reshape(n, 4, -1).astype(np.float16),
                       "signature": sig.astype(np.float32)}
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
    base = {"what": "ablation", "recipe": recipe.to_dict(), "split": args.split,
            "pairs": len(pairs), "queries_per_pair": args.queries,
            "norm_shapes": len(train), "fit_norm_s": fit_s, "features_s_per_shape": features_s}
    for variant, fn in variants.items():
        rates = hit_rates_over_pairs(ds, pairs, lambda n, fn=fn: np.asarray(fn(parts[n]),
                                                                             np.float32),
                                     n_queries=args.queries)
        record(args, {**base, "variant": variant, **rates})
    if args.with_baselines:
        for name, desc in [("hks", HKS()), ("wks", WKS())]:
            rates = hit_rates_over_pairs(ds, pairs, lambda n, d=desc: d.compute_cached(
                ds[n].shape), n_queries=args.queries)
            record(args, {**base, "variant": f"baseline_{name}", **rates})


def evaluate_descriptor(args, ds, desc, label: str, extra: dict | None = None) -> None:
    for split in args.splits:
        t = time.perf_counter()
        rates = hit_rates_over_pairs(ds, eval_pairs(ds, split),
                                     lambda n: desc.compute_cached(ds[n].shape))
        record(args, {"what": "evaluate", "descriptor": "triplet_cnn", "label": label,
                      "split": split, **rates, "seconds": time.perf_counter() - t,
                      **(extra or {})})


def cmd_train(args) -> None:
    import torch

    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    torch.set_num_threads(args.threads)
    ds = load_faust(args.data)
    recipe = _recipe_from_args(args)
    params = dict(recipe=recipe.to_dict() if args.override else args.recipe,
                  n_triplets=args.n_triplets, n_val_triplets=args.n_val_triplets,
                  epochs=args.epochs, max_minutes=args.minutes, amp=args.amp,
                  select_by=args.select_by, eval_every=args.eval_every, seed=args.seed,
                  num_threads=args.threads, across_fraction=args.across_fraction,
                  lr=args.lr, lr_schedule=args.lr_schedule, dropout=args.dropout,
                  across_negatives=args.across_negatives,
                  l2_normalize=args.l2_normalize)
    desc = TripletCNNDescriptor(**params)
    train, val = ds.split("train"), ds.split("val")
    if args.train_shapes:
        train = train[:args.train_shapes]
    t = time.perf_counter()
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in val], [r.template_to_vertex for r in val])
    fit_s = time.perf_counter() - t
    out = Path(args.out or f"runs/triplet_cnn/{args.label or recipe.name}.safetensors")
    desc.save(out)
    info = {"label": args.label or recipe.name, "checkpoint": str(out), "fit_s": fit_s,
            "params": {k: v for k, v in desc.get_params().items() if k != "recipe"},
            "recipe": desc.recipe_, "history": desc.history_, "train_info": desc.train_info_}
    record(args, {"what": "train", **info})
    evaluate_descriptor(args, ds, desc, args.label or recipe.name,
                        {"checkpoint": str(out), "best": desc.train_info_["best"]})


def cmd_evaluate(args) -> None:
    import torch

    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    torch.set_num_threads(args.threads)
    ds = load_faust(args.data)
    desc = TripletCNNDescriptor(num_threads=args.threads).load(args.checkpoint)
    evaluate_descriptor(args, ds, desc, args.label or Path(args.checkpoint).stem,
                        {"checkpoint": args.checkpoint})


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
        record(args, {"what": "throughput", "config": name, "threads": args.threads,
                      "steps": args.steps, **results[name]})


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
            desc.model_ = DescriptorCNN().eval()
            desc.norm_ = F.fit_normalisation([F.shape_spectrum(ds["tr_reg_000"].shape, recipe)],
                                             recipe, n_points=50)
            desc.recipe_ = recipe.to_dict()
            desc.history_, desc.train_info_ = [], {}
        timings = desc.time_compute(shape, cache=Cache(None))  # cold: no cached spectrum
        record(args, {"what": "timing", "recipe": recipe_name, "shape": args.shape,
                      "threads": args.threads, **timings})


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
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out, recipe=np.frombuffer(json.dumps(recipe.to_dict()).encode(),
                                                          dtype=np.uint8))
    record(args, {"what": "gpu-data", "path": str(path), "bytes": path.stat().st_size,
                  "train_shapes": [r.name for r in train], "val_shapes": [r.name for r in val]})


def cmd_report(args) -> None:
    """Markdown tables of the latest result of each kind (for docs/triplet_cnn.md)."""
    rows = [json.loads(line) for line in Path(args.results).read_text().splitlines() if line]
    latest: dict[tuple, dict] = {}
    for row in rows:
        if row["what"] == "baseline":
            key = ("main", row["descriptor"], row["split"])
        elif row["what"] == "evaluate":
            key = ("main", f"triplet_cnn:{row['label']}", row["split"])
        elif row["what"] == "ablation":
            key = ("ablation", row["recipe"]["name"], json.dumps(row["recipe"], sort_keys=True),
                   row["split"], row["variant"])
        else:
            key = (row["what"], str(row.get("config", row.get("recipe", row.get("label", "")))),
                   str(row.get("threads", "")))
        latest[key] = row
    fmt = lambda v: f"{100 * v:.1f}"  # noqa: E731
    print("| descriptor | split | pairs | top-1 | top-10 | top-50 |\n|---|---|---|---|---|---|")
    for key, row in sorted(latest.items()):
        if key[0] == "main":
            print(f"| {key[1]} | {key[2]} | {row['pairs']} | {fmt(row['top1'])} | "
                  f"{fmt(row['top10'])} | {fmt(row['top50'])} |")
    print("\n| recipe | split | variant | top-1 | top-10 | top-50 |\n|---|---|---|---|---|---|")
    for key, row in latest.items():
        if key[0] == "ablation":
            r = row["recipe"]
            desc = (f"{r['name']} (radii {r['radii']} {r['radius_mode']}, "
                    f"{'+'.join(f'{k}{n}' for k, n in r['signature'])}, {r['bin_edges']}"
                    f"{', soft' if r.get('soft_bins') else ''}, cov {r.get('cov_center', 'region')})")
            print(f"| {desc} | {row['split']} | {row['variant']} | {fmt(row['top1'])} | "
                  f"{fmt(row['top10'])} | {fmt(row['top50'])} |")
    for key, row in latest.items():
        if key[0] in ("throughput", "timing", "gpu-data"):
            print(json.dumps({k: v for k, v in row.items() if k != "time"}, default=str))


# -- main ----------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=None)
    parser.add_argument("--results", default="runs/triplet_cnn/results.jsonl")
    parser.add_argument("--threads", type=int, default=1)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("baselines")
    p.add_argument("--splits", nargs="+", default=["val", "test"])
    p.set_defaults(func=cmd_baselines)
    p = sub.add_parser("ablate")
    p.add_argument("--recipe", default="paper")
    p.add_argument("--override", default=None, help="JSON dict of recipe fields")
    p.add_argument("--split", default="val")
    p.add_argument("--queries", type=int, default=1000)
    p.add_argument("--norm-shapes", type=int, default=10)
    p.add_argument("--with-baselines", action="store_true")
    p.set_defaults(func=cmd_ablate)
    p = sub.add_parser("train")
    p.add_argument("--recipe", default="paper")
    p.add_argument("--override", default=None)
    p.add_argument("--label", default=None)
    p.add_argument("--out", default=None)
    p.add_argument("--n-triplets", type=int, default=181_000)
    p.add_argument("--n-val-triplets", type=int, default=3000)
    p.add_argument("--across-fraction", type=float, default=0.5)
    p.add_argument("--across-negatives", default=None, help="default: the recipe's")
    p.add_argument("--l2-normalize", type=lambda v: v.lower() in ("1", "true", "yes"),
                   default=None, help="default: the recipe's")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--minutes", type=float, default=15.0)
    p.add_argument("--amp", default="off")
    p.add_argument("--lr", type=float, default=None, help="default: the recipe's")
    p.add_argument("--lr-schedule", default=None, help="constant or cosine; default: the recipe's")
    p.add_argument("--dropout", type=float, default=0.0)
    p.add_argument("--select-by", default="val_top50")
    p.add_argument("--eval-every", type=int, default=200)
    p.add_argument("--train-shapes", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splits", nargs="+", default=["val", "test"])
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("evaluate")
    p.add_argument("checkpoint")
    p.add_argument("--label", default=None)
    p.add_argument("--splits", nargs="+", default=["val", "test"])
    p.set_defaults(func=cmd_evaluate)
    p = sub.add_parser("throughput")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--compile", action="store_true")
    p.set_defaults(func=cmd_throughput)
    p = sub.add_parser("timing")
    p.add_argument("--shape", default="tr_reg_080")
    p.add_argument("--checkpoint", default=None, help="path, '{recipe}' replaced by the recipe")
    p.set_defaults(func=cmd_timing)
    p = sub.add_parser("report")
    p.set_defaults(func=cmd_report)
    p = sub.add_parser("gpu-data")
    p.add_argument("--recipe", default="improved")
    p.add_argument("--points", type=int, default=800)
    p.add_argument("--out", default=".gpu_data/faust_r_triplet_cnn.npz")
    p.set_defaults(func=cmd_gpu_data)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
