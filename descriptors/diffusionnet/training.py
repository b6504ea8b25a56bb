"""Training DiffusionNet descriptors: the paper's triplet loss or a dense contrastive loss.

Both recipes see whole surfaces: a step runs the network on one shape (within-shape
triplets) or two shapes (across-shape triplets, contrastive pairs) and takes the loss on
the vertices involved.

* ``loss="triplet"``: eq. 10 of Chen, Wang & Qin 2018 (``max(0, d+ - d- + alpha)``,
  Euclidean, :func:`shapebench.descriptors.triplet_cnn.network.triplet_loss`) on triplets
  of both of the paper's strategies
  (:func:`shapebench.descriptors.triplet_cnn.triplets.sample_triplets`). Triplets are
  grouped by (anchor shape, positive shape); a step draws one group and up to
  ``batch_triplets`` of its triplets.
* ``loss="contrastive"``: for a random pair of training shapes, every template vertex with
  ground truth on both is a positive pair; each vertex of A must pick its partner among
  all those vertices of B (InfoNCE over cosine similarity with temperature ``tau``,
  symmetric). ``n_contrastive`` caps the vertices per step (``None``: all).

Validation: exact-vertex hit rates (top-1/10/50) between the validation shapes' ground-
truth pairs (:func:`shapebench.matching.cmc.mean_hit_rates`); the best
checkpoint by validation top-50 is kept.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from shapebench.datasets.base import template_pairs
from shapebench.descriptors.cuda_timer import CudaTimer
from shapebench.descriptors.diffusionnet.network import DiffusionNet, ShapeTensors
from shapebench.descriptors.training_state import TrainingCheckpoint, expected_steps
from shapebench.descriptors.triplet_cnn.network import triplet_loss
from shapebench.matching.cmc import mean_hit_rates

logger = logging.getLogger(__name__)

LOSSES = ("contrastive", "triplet")


@dataclass
class Prepared:
    """One training or validation shape: its operators as tensors and its input features."""

    tensors: ShapeTensors
    features: torch.Tensor  # (n, in_dim) float32, before any augmentation
    template_to_vertex: np.ndarray | None
    vertices: torch.Tensor | None = None  # (n, 3), for the xyz input with random rotations


#: Checkpoint criteria: the validation CMC at ranks 1, 10 and 50 averaged, or top-50 alone.
SELECT_BY = ("val_cmc", "val_top50")


def check_select_by(select_by: str) -> None:
    """Raise ``ValueError`` unless ``select_by`` names a checkpoint criterion."""
    if select_by not in SELECT_BY:
        raise ValueError(f"select_by must be one of {SELECT_BY}, got {select_by!r}")


@dataclass(frozen=True)
class FitConfig:
    loss: str = "contrastive"
    lr: float = 1e-3
    weight_decay: float = 0.0
    max_steps: int = 4000
    max_minutes: float = 25.0
    batch_triplets: int = 4096
    alpha: float = 0.5
    n_contrastive: int | None = 2048
    tau: float = 0.07
    eval_every: int = 200
    seed: int = 0
    amp: str = "off"
    random_rotations: bool = False
    progress: bool = True
    select_by: str = "val_cmc"

    def __post_init__(self) -> None:
        check_select_by(self.select_by)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def validation_score(row: dict[str, Any], select_by: str = "val_cmc") -> float:
    """How good a validation row is (higher is better), for the checkpoint choice.

    ``"val_cmc"``: the mean of the exact-vertex hit rates at ranks 1, 10 and 50 (top-50
    alone saturates near 98 % on FAUST_r after a few hundred steps, where top-1 and top-10
    still rise); ``"val_top50"``: top-50 only. Without validation pairs: minus the
    training loss (``-inf`` for a non-finite loss).
    """
    check_select_by(select_by)
    if "val_top50" in row:
        if select_by == "val_top50":
            return float(row["val_top50"])
        return float(np.mean([row["val_top1"], row["val_top10"], row["val_top50"]]))
    loss = row["train_loss"]
    return -float(loss) if np.isfinite(loss) else -np.inf


def random_rotation(rng: np.random.Generator) -> torch.Tensor:
    """A uniformly random 3-D rotation (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return torch.from_numpy(q.astype(np.float32))


def contrastive_loss(za: torch.Tensor, zb: torch.Tensor, tau: float) -> torch.Tensor:
    """Symmetric InfoNCE: row ``i`` of ``za`` matches row ``i`` of ``zb`` (cosine / ``tau``)."""
    za = torch.nn.functional.normalize(za.float(), dim=1)
    zb = torch.nn.functional.normalize(zb.float(), dim=1)
    logits = za @ zb.T / tau
    target = torch.arange(za.shape[0], device=za.device)
    return 0.5 * (torch.nn.functional.cross_entropy(logits, target)
                  + torch.nn.functional.cross_entropy(logits.T, target))


def _autocast(device: torch.device, amp: str):
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp == "bf16")


def forward(model: DiffusionNet, item: Prepared, rotation: torch.Tensor | None = None,
            amp: str = "off") -> torch.Tensor:
    """Descriptors of one prepared shape (``rotation`` applies to the xyz input only)."""
    x = item.features
    if rotation is not None:
        x = x @ rotation.T.to(x.device)
    with _autocast(x.device, amp):
        out = model(x, item.tensors)
    return out.float()


def validate(model: DiffusionNet, val: Sequence[Prepared], pairs: list[tuple[int, int, np.ndarray]]
             ) -> dict[str, float]:
    """Mean exact-vertex hit rates over the validation pairs (float32, eval mode)."""
    was = model.training
    model.eval()
    with torch.no_grad():
        desc = [forward(model, item).cpu().numpy() for item in val]
    model.train(was)
    return mean_hit_rates(desc, pairs)


def _lr(config: FitConfig, step: int, elapsed_s: float) -> float:
    """Cosine decay over whichever budget (steps or minutes) runs out first."""
    progress = max(step / max(config.max_steps, 1), elapsed_s / max(60.0 * config.max_minutes, 1e-9))
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def train_diffusionnet(model: DiffusionNet, train: Sequence[Prepared], val: Sequence[Prepared],
                       config: FitConfig, triplet_groups: dict[tuple[int, int], np.ndarray] | None
                       = None, triplet_vertices: np.ndarray | None = None,
                       device: torch.device | str = "cpu",
                       on_validation: Callable[[dict[str, Any]], None] | None = None,
                       checkpoint: TrainingCheckpoint | None = None
                       ) -> dict[str, Any]:
    """Train ``model`` in place; it ends with the best checkpoint's weights.

    Parameters
    ----------
    model : DiffusionNet
    train, val : prepared shapes (validation needs >= 2 shapes with ground truth)
    config : FitConfig
    triplet_groups : dict (anchor shape, positive shape) -> triplet indices, for ``"triplet"``
    triplet_vertices : (T, 3) int64, vertices of anchor, positive, negative
    device : torch device

    Returns
    -------
    dict with ``history`` (rows: step, lr, train_loss, seconds, val_top1/10/50), ``best``
    (the selected row), ``steps``, ``seconds``, ``stopped_by``.
    """
    if config.loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {config.loss!r}")
    device = torch.device(device)
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    model.to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr,
                                 weight_decay=config.weight_decay)
    with_gt = [i for i, item in enumerate(train) if item.template_to_vertex is not None]
    train_pairs = [(a, b) for a in with_gt for b in with_gt if a != b and template_pairs(
        train[a].template_to_vertex, train[b].template_to_vertex).shape[0] > 0]
    if config.loss == "contrastive" and not train_pairs:
        raise ValueError("the contrastive loss needs two training shapes with common ground "
                         "truth (template_to_vertex)")
    if config.loss == "triplet" and not triplet_groups:
        raise ValueError("the triplet loss needs triplets (none were sampled)")
    group_keys = sorted(triplet_groups) if triplet_groups else []
    group_sizes = np.array([triplet_groups[k].size for k in group_keys], dtype=np.float64)
    val_pairs = []
    for a in range(len(val)):
        for b in range(len(val)):
            if a != b and val[a].template_to_vertex is not None and \
                    val[b].template_to_vertex is not None:
                pairs = template_pairs(val[a].template_to_vertex, val[b].template_to_vertex)
                if pairs.shape[0]:  # shapes of different classes share no ground truth
                    val_pairs.append((a, b, pairs))
    history: list[dict[str, Any]] = []
    best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    best_row: dict[str, Any] | None = None
    t0 = time.perf_counter()
    losses: list[float] = []
    step = 0
    stopped_by = "steps"
    resumed_from = None
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:  # a killed fit of the same data and parameters: go on from it
        best_state = checkpoint.restore(saved, model=model, optimizer=optimizer, rng=rng)
        meta = saved["meta"]
        step, history, best_row = int(meta["step"]), list(meta["history"]), meta["best_row"]
        t0 -= float(meta["seconds"])  # the budget counts the time already spent
        resumed_from = step
        logger.info("diffusionnet: resuming the training at step %d (%.0f s already spent)",
                    step, meta["seconds"])
    def bar_total() -> int:
        return expected_steps(config.max_steps, config.max_minutes, step, time.perf_counter() - t0)

    bar = tqdm(total=bar_total(), initial=step,
               desc=f"diffusionnet training ({config.loss})", disable=not config.progress,
               leave=False)

    def evaluate() -> None:
        nonlocal best_state, best_row
        row: dict[str, Any] = {"step": step, "lr": _lr(config, step, time.perf_counter() - t0),
                               "train_loss": float(np.mean(losses)) if losses else float("nan"),
                               "seconds": time.perf_counter() - t0}
        if val_pairs:
            row.update(validate(model, val, val_pairs))
        losses.clear()
        history.append(row)
        if best_row is None or (validation_score(row, config.select_by)
                                > validation_score(best_row, config.select_by)):
            best_row = dict(row)
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        logger.info("diffusionnet validation: %s", {k: round(v, 4) if isinstance(v, float) else v
                                                     for k, v in row.items()})
        bar.set_postfix({k: round(v, 4) for k, v in row.items() if k.startswith("val_top50")
                         or k == "train_loss"})
        bar.total = bar_total()
        bar.refresh()
        if checkpoint is not None:
            checkpoint.save(model=model, optimizer=optimizer, best_state=best_state, rng=rng,
                            meta={"step": step, "history": history, "best_row": best_row,
                                  "seconds": time.perf_counter() - t0})
        if on_validation is not None:
            on_validation(row)

    if saved is None:
        evaluate()  # the untrained network: the checkpoint to beat
    cuda_timer = CudaTimer(device.type == "cuda")  # GPU time of the training steps
    cuda_timer.start()
    while step < config.max_steps:
        elapsed = time.perf_counter() - t0
        if elapsed > 60.0 * config.max_minutes:
            stopped_by = "wall-clock"
            break
        for group in optimizer.param_groups:
            group["lr"] = _lr(config, step, elapsed)
        if config.loss == "contrastive":
            a, b = train_pairs[rng.integers(len(train_pairs))]
            pairs = template_pairs(train[a].template_to_vertex, train[b].template_to_vertex)
            if config.n_contrastive and pairs.shape[0] > config.n_contrastive:
                pairs = pairs[rng.choice(pairs.shape[0], config.n_contrastive, replace=False)]
            rot = [random_rotation(rng) if config.random_rotations else None for _ in range(2)]
            za = forward(model, train[a], rot[0], config.amp)
            zb = forward(model, train[b], rot[1], config.amp)
            pa = torch.from_numpy(pairs[:, 0]).to(device)
            pb = torch.from_numpy(pairs[:, 1]).to(device)
            loss = contrastive_loss(za[pa], zb[pb], config.tau)
        else:
            key = group_keys[rng.choice(len(group_keys), p=group_sizes / group_sizes.sum())]
            members = triplet_groups[key]
            if members.size > config.batch_triplets:
                members = rng.choice(members, config.batch_triplets, replace=False)
            tv = torch.from_numpy(triplet_vertices[members]).to(device)
            sa, sp = key
            za = forward(model, train[sa], random_rotation(rng) if config.random_rotations
                         else None, config.amp)
            zp = za if sp == sa else forward(model, train[sp], random_rotation(rng)
                                             if config.random_rotations else None, config.amp)
            loss = triplet_loss(za[tv[:, 0]], zp[tv[:, 1]], zp[tv[:, 2]], alpha=config.alpha)
        if not torch.isfinite(loss):
            stopped_by = "nan-loss"
            logger.warning("diffusionnet: non-finite loss at step %d; stopping", step)
            break
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(float(loss.detach()))
        step += 1
        bar.update(1)
        if config.eval_every and step % config.eval_every == 0:
            cuda_timer.stop()
            evaluate()
            cuda_timer.start()
    cuda_timer.stop()
    if not history or history[-1]["step"] != step:
        evaluate()
    bar.close()
    model.load_state_dict(best_state)
    model.to("cpu").eval()
    if checkpoint is not None:
        checkpoint.clear()
    return {"history": history, "best": best_row, "steps": step,
            "seconds": time.perf_counter() - t0, "stopped_by": stopped_by,
            "resumed_from_step": resumed_from,
            "train_step_cuda_ms": cuda_timer.ms if cuda_timer.enabled else None}
