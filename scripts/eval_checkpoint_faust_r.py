"""Exact-vertex CMC of a saved ``diffusionnet`` checkpoint on FAUST_r test, next to WKS.

A stopgap until the runner can evaluate a saved checkpoint from a config (``weights =
"path"``, issues 13/14): the fit itself comes from ``shapebench run --config
bench/configs/learned_faust_r.toml``; this evaluates its ``models/<fit_id>/model`` on
``n_pairs`` ordered pairs of the test shapes (80-99) drawn with seed 0 (all 380 when
``n_pairs`` is 380), every vertex with ground truth a query, ranks over all target vertices
(``shapebench.matching.cmc.cmc_exact``, Euclidean). Prints one JSON line.

    OMP_NUM_THREADS=1 python scripts/eval_checkpoint_faust_r.py \
        runs/learned_faust_r/models/<fit_id>/model 40 --data-root ../shared/data
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    import torch

    from shapebench.datasets.base import ground_truth_pairs
    from shapebench.datasets.registry import load_dataset
    from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor
    from shapebench.descriptors.spectral import WKS
    from shapebench.matching.cmc import cmc_exact

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model")
    p.add_argument("n_pairs", type=int)
    p.add_argument("--data-root", default="../shared/data")
    args = p.parse_args()
    torch.set_num_threads(1)
    test = load_dataset("faust_r", root=args.data_root, split="paper").split("test")
    learned = DiffusionNetDescriptor(device="cpu", num_threads=1).load(args.model)
    pairs = [(a, b) for a in range(len(test)) for b in range(len(test)) if a != b]
    rng = np.random.default_rng(0)
    pick = [pairs[i] for i in sorted(rng.choice(len(pairs), args.n_pairs, replace=False))]
    need = sorted({i for pair in pick for i in pair})
    descriptors = {"diffusionnet": {i: learned.compute(test[i].shape) for i in need},
                   "wks": {i: WKS().compute(test[i].shape) for i in need}}
    out: dict = {"n_pairs": args.n_pairs, "shapes": [test[0].name, test[-1].name]}
    for name, desc in descriptors.items():
        curves = [cmc_exact(desc[a], desc[b], ground_truth_pairs(test[a], test[b]),
                            max_rank=50).cmc for a, b in pick]
        mean = np.mean(curves, axis=0)
        out[name] = {"top1": float(mean[0]), "top10": float(mean[9]), "top50": float(mean[49])}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
