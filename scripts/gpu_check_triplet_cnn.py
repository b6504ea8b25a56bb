"""GPU check of the triplet CNN on real FAUST_r features (for a lent CUDA machine).

Input: the ``.npz`` written by ``python scripts/triplet_cnn_experiments.py gpu-data``
(float16 64 x 64 features of 800 template points on 6 FAUST_r train and 2 val shapes).
Triplets are across-shape ones (strategy 1 of the paper): anchor = point k on shape A,
positive = point k on shape B, negative = another point k' on B.

It reports, with CUDA events (and wall clock):

1. training throughput (triplets/s) of :func:`shapebench.descriptors.triplet_cnn.training.train`
   for fp32, bf16 autocast, channels-last and ``torch.compile``, at the paper's batch of
   64 and at 1,024;
2. a short training run (paper settings, fp32) with its validation curve (triplet
   accuracy and top-1/10 hit rate among the 800 validation points);
3. inference time for the descriptors of 5,000 feature images (one FAUST_r mesh).

Usage (on the GPU machine, from the repository root)::

    python scripts/gpu_check_triplet_cnn.py --data .gpu_data/faust_r_triplet_cnn.npz

Writes ``$OUT/gpu_check_triplet_cnn.json`` when ``$OUT`` is set. Needs CUDA.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def across_triplets(n_shapes: int, n_points: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` indices into the flattened ``(n_shapes * n_points)`` bank."""
    a = rng.integers(0, n_shapes, n)
    b = (a + rng.integers(1, n_shapes, n)) % n_shapes  # another shape
    k = rng.integers(0, n_points, n)
    k_neg = (k + rng.integers(1, n_points, n)) % n_points  # another point
    return np.stack([a * n_points + k, b * n_points + k, b * n_points + k_neg], axis=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=".gpu_data/faust_r_triplet_cnn.npz")
    parser.add_argument("--triplets", type=int, default=200_000)
    parser.add_argument("--bench-steps", type=int, default=300)
    parser.add_argument("--epochs", type=int, default=3)
    args = parser.parse_args(argv)

    import torch

    from shapebench.descriptors.cuda_timer import CudaTimer
    from shapebench.descriptors.triplet_cnn.network import TripletNetwork, triplet_loss
    from shapebench.descriptors.triplet_cnn.training import TrainConfig, embed, train
    from shapebench.matching.cmc import hit_rates

    if not torch.cuda.is_available():
        print("CUDA is not available: this check is for a GPU machine", file=sys.stderr)
        return 2
    device = torch.device("cuda")
    data = np.load(args.data)
    train_feats = data["train_features"]  # (S, P, 64, 64) float16
    val_feats = data["val_features"]
    S, P = train_feats.shape[:2]
    channels = 1 if train_feats.ndim == 4 else train_feats.shape[2]
    rng = np.random.default_rng(0)
    bank = train_feats.reshape(S * P, *train_feats.shape[2:])
    index = across_triplets(S, P, args.triplets, rng)
    val_bank = val_feats.reshape(-1, *val_feats.shape[2:])
    val_index = across_triplets(val_feats.shape[0], val_feats.shape[1], 20_000, rng)
    report: dict = {"device": torch.cuda.get_device_name(0), "torch": torch.__version__,
                    "bank": list(bank.shape), "triplets": int(index.shape[0])}

    # 1. raw step throughput, CUDA events
    bank_gpu = torch.from_numpy(bank).to(device)
    bench = {}
    for batch in (64, 1024):
        for name, amp, cl, comp in [("fp32", False, False, False),
                                    ("fp32+channels_last", False, True, False),
                                    ("bf16", True, False, False),
                                    ("bf16+channels_last", True, True, False),
                                    ("fp32+compile", False, False, True),
                                    ("bf16+channels_last+compile", True, True, True)]:
            torch.manual_seed(0)
            net = TripletNetwork(in_channels=channels).to(device)
            if cl:
                net = net.to(memory_format=torch.channels_last)
            fn = torch.compile(net.cnn) if comp else net.cnn
            opt = torch.optim.SGD(net.parameters(), lr=0.01, momentum=0.9, weight_decay=5e-4)
            idx_all = torch.from_numpy(index[: batch * args.bench_steps]).to(device)

            def step(i, fn=fn, opt=opt, idx_all=idx_all, batch=batch, amp=amp, cl=cl):
                idx = idx_all[i * batch:(i + 1) * batch]
                x = bank_gpu[idx.T.reshape(-1)].float()
                x = x[:, None] if x.ndim == 3 else x
                if cl:
                    x = x.contiguous(memory_format=torch.channels_last)
                with torch.autocast("cuda", dtype=torch.bfloat16, enabled=amp):
                    z = fn(x)
                za, zp, zn = torch.chunk(z.float(), 3)
                loss = triplet_loss(za, zp, zn)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            t = time.perf_counter()
            for i in range(5):
                step(i)  # warm-up / compile
            torch.cuda.synchronize()
            warm = time.perf_counter() - t
            timer = CudaTimer()
            n_steps = args.bench_steps - 5
            wall = time.perf_counter()
            timer.start()
            for i in range(5, args.bench_steps):
                step(i)
            ms = timer.stop()
            wall = time.perf_counter() - wall
            bench[f"{name}@{batch}"] = {"triplets_per_s_cuda": batch * n_steps / (ms / 1000),
                                        "ms_per_step_cuda": ms / n_steps,
                                        "triplets_per_s_wall": batch * n_steps / wall,
                                        "warmup_s": warm}
            print(name, batch, bench[f"{name}@{batch}"], flush=True)
    report["step_benchmark"] = bench

    # 2. a short training run through the library's trainer (paper settings)
    val_points = [val_feats[i] for i in range(val_feats.shape[0])]

    def callback(cnn):
        da, db = (embed(cnn, v, device=device) for v in val_points)
        pairs = np.stack([np.arange(P), np.arange(P)], axis=1)
        rates = hit_rates(da, db, pairs, ks=(1, 10))
        return {f"val_points_{k}": v for k, v in rates.items() if k != "n"}

    config = TrainConfig(epochs=args.epochs, max_minutes=5.0, device="cuda",
                         select_by="val_accuracy", progress=False)
    torch.manual_seed(0)
    result = train(TripletNetwork(in_channels=channels), bank, index, val_bank, val_index, config,
                   callback)
    report["train"] = {"timings": result.timings, "history": result.history, "best": result.best}
    print("train", json.dumps(result.timings), flush=True)

    # 3. inference for 5,000 feature images (one mesh), fp32, CUDA events
    net = TripletNetwork(in_channels=channels).cnn.to(device).eval()
    images = np.concatenate([val_bank] * int(np.ceil(5000 / val_bank.shape[0])))[:5000]
    embed(net, images, device=device)  # warm-up
    timer = CudaTimer()
    wall = time.perf_counter()
    timer.start()
    embed(net, images, device=device, batch_size=1024)
    report["inference_5000"] = {"cuda_ms": timer.stop(), "wall_s": time.perf_counter() - wall}
    print("inference", report["inference_5000"], flush=True)

    out_dir = os.environ.get("OUT")
    if out_dir:
        path = Path(out_dir) / "gpu_check_triplet_cnn.json"
        path.write_text(json.dumps(report, indent=1, default=str))
        print("wrote", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
