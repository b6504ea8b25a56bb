"""Training the triplet CNN (section 4.3): SGD with momentum, validation-based selection.

The pieces, each usable alone (the experiment scripts do):

- :func:`build_bank`: the 64 x 64 features of every (shape, vertex) a set of triplets
  references, computed once (cached on disk) and held as float16; triplets become
  ``(T, 3)`` indices into the bank.
- :func:`train`: epochs over shuffled triplets in batches (64), eq. 10 loss, SGD
  (lr 0.01, momentum 0.9, weight decay 5e-4), a validation pass every ``eval_every``
  steps and at the end of each epoch (triplet loss, triplet accuracy ``d+ < d-``, and
  optionally hit rates from a callback), the best state kept by ``select_by``, stopped
  by ``epochs`` or ``max_minutes`` of wall clock. Curves and timings are returned.
- :func:`embed`: descriptors of many feature images, batched.
- hit rates (the exact-vertex CMC at a few k) are :func:`shapebench.matching.cmc.hit_rates`.

The loop itself (budget, validation and selection, resumable state, progress, timings)
is the learning core's (:func:`shapebench.descriptors.learning.loop.train_loop`); this
module gives it the triplet CNN's steps, validation and criterion
(:class:`TripletTask`). The device, autocast and model-file helpers are the core's too
(:mod:`shapebench.descriptors.learning`); ``resolve_amp``, ``save_checkpoint`` and
``weights_digest`` stay importable from here.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import torch

from shapebench.descriptors.learning.convergence import Convergence
from shapebench.descriptors.learning.device import (  # noqa: F401 - resolve_amp re-exported
    autocast,
    device_name,
    resolve_amp,
    select_device,
    training_amp,
)
from shapebench.descriptors.learning.loop import Budget, TrainingTask, cosine_lr, train_loop
from shapebench.descriptors.learning.model_file import (  # noqa: F401 - re-exported
    save_checkpoint,
    weights_digest,
)
from shapebench.descriptors.learning.state import TrainingCheckpoint
from shapebench.descriptors.triplet_cnn.features import (
    FeatureNormalisation,
    FeatureRecipe,
    multiscale_features,
)
from shapebench.descriptors.triplet_cnn.network import (
    TripletNetwork,
    batch_negative_loss,
    triplet_distances,
    triplet_loss,
)
from shapebench.descriptors.triplet_cnn.triplets import TripletSet
from shapebench.geometry.bars import bar
from shapebench.geometry.cache import Cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

SELECT_BY = ("val_accuracy", "val_loss", "val_top50", "val_geo_error")
#: Lower is better for these criteria.
LOWER_IS_BETTER = ("val_loss", "val_geo_error")
#: How a fit ends: its epoch / wall-clock budget, or when the validation geodesic error
#: stopped moving (:mod:`shapebench.descriptors.learning.convergence`).
STOPS = ("budget", "converged")
LR_SCHEDULES = ("constant", "cosine")


def amp_probe(in_channels: int, batch_size: int, device: torch.device,
              channels_last: bool = True) -> dict:
    """One-time (cached) probe: is a bf16 training step of the descriptor CNN faster here?"""
    from shapebench.descriptors.kernels import autocast_probe
    from shapebench.descriptors.triplet_cnn.network import DescriptorCNN

    gen = torch.Generator().manual_seed(0)
    cnn = DescriptorCNN(in_channels=in_channels)
    x = torch.randn(3 * batch_size, in_channels, 64, 64, generator=gen)
    if channels_last:
        cnn = cnn.to(memory_format=torch.channels_last)
        x = x.contiguous(memory_format=torch.channels_last)
    name = f"triplet_cnn_c{in_channels}_b{3 * batch_size}{'_cl' if channels_last else ''}"
    return autocast_probe(name, cnn, (x,), device=str(device))


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (defaults: the paper's, where it gives them).

    ``momentum`` (0.9) and ``loss_reduction`` (batch mean) are not in the paper; see
    :func:`shapebench.descriptors.triplet_cnn.network.triplet_loss`.
    """

    lr: float = 0.01
    lr_schedule: str = "constant"  # or "cosine" (see scheduled_lr; not in the paper)
    momentum: float = 0.9
    weight_decay: float = 5e-4
    batch_size: int = 64
    alpha: float = 0.5
    loss_reduction: str = "mean"
    dropout: float = 0.0
    epochs: int = 10
    max_minutes: float = 30.0
    eval_every: int = 0  # steps between validations; 0: once per epoch only
    select_by: str = "val_accuracy"
    seed: int = 0
    device: str = "auto"
    amp: str = "auto"  # "off", "bf16" (autocast) or "auto": bf16 where a probe shows it pays
    channels_last: bool = True  # exact, and ~2-4x faster on CPU (the first stage is memory-bound)
    compile: bool = False
    num_threads: int = 0  # torch CPU threads; 0 leaves torch's setting
    progress: bool = True
    batch_negatives: bool = False  # every valid negative of the batch (batch_negative_loss)
    stop: str = "budget"  # or "converged": epochs and max_minutes (CPU) are then ceilings

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def scheduled_lr(config: TrainConfig, step: int, total_steps: int, elapsed_s: float) -> float:
    """The learning rate of the next step.

    ``"constant"`` (the paper): ``config.lr`` throughout. ``"cosine"``: ``config.lr *
    0.5 * (1 + cos(pi * p))`` where the progress ``p`` is the larger of the fraction of
    steps done and the fraction of the wall-clock budget used, so the rate reaches zero
    whichever limit ends the run.
    """
    if config.lr_schedule == "constant":
        return float(config.lr)
    return cosine_lr(config.lr, step, total_steps, elapsed_s, config.max_minutes)


def grouped_batches(groups: np.ndarray, batch_size: int) -> int:
    """Batches per epoch of :func:`grouped_order`: the full batches of every group."""
    return int(sum(c // batch_size for c in np.unique(groups, return_counts=True)[1]))


def grouped_order(groups: np.ndarray, batch_size: int, rng: np.random.Generator) -> np.ndarray:
    """One epoch's row order in which every ``batch_size`` consecutive rows share a group.

    Each group's rows are shuffled and cut into full batches (its remainder, fewer than
    ``batch_size`` random rows, sits this epoch out), and the batches are shuffled.

    Parameters
    ----------
    groups : (T,) int
        Group of each row (for :func:`batch_negative_loss`: the shape of the positive).
    batch_size : int
    rng : numpy Generator

    Returns
    -------
    (n_batches * batch_size,) int64
    """
    batches = []
    for g in np.unique(groups):
        rows = rng.permutation(np.flatnonzero(groups == g))
        n_full = rows.size // batch_size
        batches.extend(rows[:n_full * batch_size].reshape(n_full, batch_size))
    if not batches:
        raise ValueError(f"no group has a full batch of {batch_size} rows")
    return np.concatenate([batches[i] for i in rng.permutation(len(batches))]).astype(np.int64)


# -- the feature bank ----------------------------------------------------------------------
def build_bank(shapes: Sequence[Shape], triplets: TripletSet, recipe: FeatureRecipe,
               norm: FeatureNormalisation, cache: Cache | str | None | bool = None,
               progress: bool = True, block_size: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Features of every referenced (shape, vertex), and triplets as bank indices.

    Returns
    -------
    bank : (U, 64, 64) float16, or (U, 2, 64, 64) for a two-channel recipe
    index : (T, 3) int64
        ``bank[index[t, j]]`` is the feature of member ``j`` of triplet ``t``.
    """
    keys = triplets.shape.astype(np.int64) * (1 << 32) + triplets.vertex  # (T, 3)
    unique, inverse = np.unique(keys.reshape(-1), return_inverse=True)
    shape_of = unique >> 32
    vertex_of = unique & ((1 << 32) - 1)
    bank = np.empty((unique.size, *recipe.image_shape), dtype=np.float16)
    used = np.unique(shape_of)
    for s in bar(used, desc="features", enabled=progress, leave=False):
        sel = np.flatnonzero(shape_of == s)  # sorted by vertex within the shape
        feats = multiscale_features(shapes[int(s)], recipe, norm, rows=vertex_of[sel], cache=cache,
                                    block_size=block_size, store=True)
        bank[sel] = feats.astype(np.float16)
    return bank, inverse.reshape(-1, 3).astype(np.int64)


# -- embedding and evaluation --------------------------------------------------------------
def _with_channels(x: torch.Tensor) -> torch.Tensor:
    """``(b, 64, 64) -> (b, 1, 64, 64)``; ``(b, c, 64, 64)`` unchanged."""
    return x[:, None] if x.ndim == 3 else x


@torch.no_grad()
def embed(cnn: torch.nn.Module, images: np.ndarray | torch.Tensor, batch_size: int = 64,
          device: torch.device | str = "cpu", amp: str = "off", channels_last: bool = True
          ) -> np.ndarray:
    """Descriptors of feature images, ``(m, 160) float32``.

    Parameters
    ----------
    cnn : DescriptorCNN (or anything mapping (b, c, 64, 64) -> (b, d))
    images : (m, 64, 64) or (m, c, 64, 64)
    """
    device = torch.device(device)
    amp = resolve_amp(amp, device)
    was_training = cnn.training
    cnn.eval()
    if channels_last:
        cnn.to(memory_format=torch.channels_last)
    x_all = _with_channels(torch.as_tensor(images))
    outs = []
    for start in range(0, x_all.shape[0], batch_size):
        x = x_all[start:start + batch_size].to(device=device, dtype=torch.float32)
        if channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast(device, amp):
            z = cnn(x)
        outs.append(z.float().cpu())
    cnn.train(was_training)
    if channels_last:
        cnn.to(memory_format=torch.contiguous_format)
    if not outs:
        return np.zeros((0, 160), np.float32)
    return torch.cat(outs).numpy().astype(np.float32)


@torch.no_grad()
def evaluate_triplets(cnn: torch.nn.Module, bank: torch.Tensor, index: np.ndarray,
                      config: TrainConfig, device: torch.device, batch_size: int = 512
                      ) -> dict[str, float]:
    """Mean triplet loss (eq. 10 / T) and triplet accuracy (``d+ < d-``) on a bank."""
    was_training = cnn.training
    cnn.eval()
    losses, correct = [], []
    for start in range(0, index.shape[0], batch_size):
        idx = torch.as_tensor(index[start:start + batch_size])
        x = _with_channels(bank[idx.reshape(-1)].to(device=device, dtype=torch.float32))
        if config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast(device, config.amp):
            z = cnn(x).float()
        z = z.reshape(idx.shape[0], 3, -1)
        d_pos, d_neg = triplet_distances(z[:, 0], z[:, 1], z[:, 2])
        losses.append(torch.clamp(d_pos - d_neg + config.alpha, min=0).cpu())
        correct.append((d_pos < d_neg).cpu())
    cnn.train(was_training)
    if not losses:
        return {"val_loss": float("nan"), "val_accuracy": float("nan")}
    return {"val_loss": float(torch.cat(losses).mean()),
            "val_accuracy": float(torch.cat(correct).float().mean())}


# -- training ------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes
    ----------
    state_dict : dict
        Weights of the best checkpoint (by ``select_by``), on CPU.
    history : list of dict
        One row per validation: step, epoch, triplets seen, train loss (mean since the
        last row; None before any step), learning rate, elapsed seconds, validation
        metrics (:func:`shapebench.descriptors.learning.loop.train_loop`).
    best : dict
        The history row of the selected checkpoint.
    timings : dict
        Wall and CPU seconds of training, triplets per second, CUDA-event milliseconds of
        the training steps when on CUDA, device name.
    """

    state_dict: dict[str, torch.Tensor]
    history: list[dict[str, Any]]
    best: dict[str, Any]
    timings: dict[str, Any]


class TripletTask(TrainingTask):
    """The triplet CNN's part of a training: epochs of shuffled (or grouped) triplet
    batches through the bank, eq. 10 (or the batch-negative loss), validation triplets and
    an optional hit-rate callback, the criterion ``select_by``."""

    def __init__(self, cnn: torch.nn.Module, bank_t: torch.Tensor, index: np.ndarray,
                 val_bank_t: torch.Tensor | None, val_index: np.ndarray | None,
                 config: TrainConfig, device: torch.device, rng: np.random.Generator,
                 steps_per_epoch: int, groups: np.ndarray | None, points_t: torch.Tensor | None,
                 val_callback: Callable[[torch.nn.Module], dict[str, float]] | None) -> None:
        self.cnn, self.bank_t, self.index = cnn, bank_t, index
        self.val_bank_t, self.val_index = val_bank_t, val_index
        self.config, self.device, self.rng = config, device, rng
        self.steps_per_epoch, self.groups, self.points_t = steps_per_epoch, groups, points_t
        self.val_callback = val_callback
        self.step_model = torch.compile(cnn) if config.compile else cnn
        self.order: np.ndarray | None = None  # this epoch's row order
        self.seen = 0  # triplets trained on
        self.next_step = 0
        self.batch = 0

    def _epoch_order(self) -> np.ndarray:
        if self.groups is not None:
            return grouped_order(self.groups, self.config.batch_size, self.rng)
        return self.rng.permutation(self.index.shape[0])

    def loss(self, step: int) -> torch.Tensor:
        config = self.config
        b = step % self.steps_per_epoch
        if b == 0:
            self.order = self._epoch_order()
        self.next_step = step + 1
        rows = self.order[b * config.batch_size:(b + 1) * config.batch_size]
        idx = torch.as_tensor(self.index[rows])
        x = _with_channels(self.bank_t[idx.T.reshape(-1)].to(device=self.device,
                                                              dtype=torch.float32))
        if config.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast(self.device, config.amp):
            z = self.step_model(x)
        za, zp, zn = torch.chunk(z.float(), 3, dim=0)
        self.batch = idx.shape[0]
        self.seen += self.batch
        if self.points_t is not None:
            return batch_negative_loss(za, zp, zn,
                                       self.points_t[torch.as_tensor(rows)].to(self.device),
                                       config.alpha)
        return triplet_loss(za, zp, zn, config.alpha, config.loss_reduction)

    def loss_value(self, loss: torch.Tensor) -> float:
        return float(loss.detach()) / (self.batch if self.config.loss_reduction == "sum" else 1)

    def validate(self) -> dict[str, float]:
        out: dict[str, float] = {}
        if self.val_bank_t is not None and self.val_index is not None and len(self.val_index):
            out.update(evaluate_triplets(self.cnn, self.val_bank_t, self.val_index, self.config,
                                         self.device))
        if self.val_callback is not None:
            out.update(self.val_callback(self.cnn))
        return out

    def score(self, row: dict[str, Any]) -> float:
        """``select_by`` (minus ``val_loss``); without that metric, minus the training loss."""
        value = row.get(self.config.select_by)
        if value is not None and np.isfinite(value):
            return -value if self.config.select_by in LOWER_IS_BETTER else value
        loss = row["train_loss"]  # no validation data: the training loss selects
        return -loss if loss is not None and np.isfinite(loss) else -math.inf

    def row(self) -> dict[str, Any]:
        return {"triplets_seen": self.seen}

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The triplets seen, and the epoch's order when the next step is inside it."""
        mid_epoch = self.next_step % self.steps_per_epoch != 0
        return {"seen": self.seen}, ({"order": self.order} if mid_epoch else {})

    def restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        self.seen = int(meta["seen"])
        if "order" in arrays:
            self.order = np.asarray(arrays["order"], dtype=np.int64)


def train(model: TripletNetwork, bank: np.ndarray, index: np.ndarray, val_bank: np.ndarray | None,
          val_index: np.ndarray | None, config: TrainConfig,
          val_callback: Callable[[torch.nn.Module], dict[str, float]] | None = None,
          checkpoint: TrainingCheckpoint | None = None,
          geometry: tuple[np.ndarray, np.ndarray] | None = None) -> TrainResult:
    """Train ``model`` on triplets ``index`` into ``bank`` (see the module docstring).

    Parameters
    ----------
    model : TripletNetwork
        Trained in place; the returned state is the best checkpoint's.
    bank : (U, 64, 64) float16
    index : (T, 3) int64
    val_bank, val_index : validation triplets (or None: the last training loss selects)
    config : TrainConfig
    val_callback : callable, optional
        ``f(cnn) -> dict`` of extra validation metrics (e.g. ``{"val_top50": ...}``).
    checkpoint : TrainingCheckpoint, optional
        Where the training state is saved at every validation, and resumed from when a
        killed training of the same data and parameters left one
        (:mod:`shapebench.descriptors.learning.state`).
    geometry : ((T,) int, (T, 2, 3) float32), optional
        For ``config.batch_negatives``: the group of each triplet (the shape of its
        positive) and the 3-D positions of its positive and negative divided by the
        negative radius ``R`` (:func:`shapebench.descriptors.triplet_cnn.triplets.batch_geometry`).
    """
    if config.batch_negatives and geometry is None:
        raise ValueError("batch_negatives needs the triplets' geometry (groups and points)")
    if config.batch_negatives and config.loss_reduction != "mean":
        raise ValueError("batch_negatives averages its terms: use loss_reduction='mean'")
    if config.select_by not in SELECT_BY:
        raise ValueError(f"select_by must be one of {SELECT_BY}, got {config.select_by!r}")
    if config.stop not in STOPS:
        raise ValueError(f"stop must be one of {STOPS}, got {config.stop!r}")
    if config.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {config.lr_schedule!r}")
    if config.num_threads:
        torch.set_num_threads(int(config.num_threads))
    device = select_device(config.device)
    in_channels = 1 if bank.ndim == 3 else int(bank.shape[1])
    amp, probe = training_amp(config.amp, device, lambda: amp_probe(
        in_channels, config.batch_size, device, config.channels_last))
    config = replace(config, amp=amp)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model.to(device)
    if config.channels_last:
        model.to(memory_format=torch.channels_last)
    optimizer = torch.optim.SGD(model.parameters(), lr=config.lr, momentum=config.momentum,
                                weight_decay=config.weight_decay)
    bank_t = torch.from_numpy(np.ascontiguousarray(bank))
    val_bank_t = None if val_bank is None else torch.from_numpy(np.ascontiguousarray(val_bank))
    if device.type == "cuda":
        bank_t = bank_t.to(device)
        val_bank_t = None if val_bank_t is None else val_bank_t.to(device)
    steps_per_epoch = max(1, math.ceil(index.shape[0] / config.batch_size))
    groups = points_t = None
    if config.batch_negatives:
        groups = np.asarray(geometry[0])
        points_t = torch.from_numpy(np.ascontiguousarray(geometry[1], dtype=np.float32))
        steps_per_epoch = grouped_batches(groups, config.batch_size)
    task = TripletTask(model.cnn, bank_t, index, val_bank_t, val_index, config, device, rng,
                       steps_per_epoch, groups, points_t, val_callback)
    total_steps = steps_per_epoch * config.epochs
    converging = config.stop == "converged"
    budget = Budget(max_steps=total_steps, max_minutes=config.max_minutes,
                    eval_every=config.eval_every, steps_per_epoch=steps_per_epoch, name="epochs",
                    convergence=Convergence(metric="val_geo_error") if converging else None)

    def schedule(step: int, elapsed: float) -> float:
        if converging:  # constant; the plateaus of the validation curve lower it
            return float(config.lr)
        return scheduled_lr(config, step, total_steps, elapsed)

    loop = train_loop(task, model, optimizer, budget, lr=schedule,
                      rng=rng, device=device, checkpoint=checkpoint, progress=config.progress,
                      postfix=("train_loss", config.select_by), label="triplet_cnn")
    seen = task.seen
    timings = {"device": str(device), "device_name": device_name(device),
               "wall_s": loop.elapsed_s, "cpu_s": loop.cpu_s,
               "train_step_wall_s": loop.train_s, "steps": loop.steps, "triplets_seen": seen,
               "epochs_run": loop.history[-1]["epoch"],
               "triplets_per_s": seen / loop.train_s if loop.train_s > 0 else float("nan"),
               "stopped_by": loop.stopped_by,
               "amp": config.amp, "channels_last": config.channels_last,
               "compile": config.compile, "torch_threads": torch.get_num_threads(),
               "amp_probe": probe, "resumed_from_step": loop.resumed_from_step,
               "converged": loop.converged, "final_change": loop.final_change,
               "train_wall_s": loop.elapsed_s, "train_cpu_s": loop.cpu_s,  # across resumes
               "lr_decay_steps": loop.lr_decay_steps}
    if loop.cuda_ms is not None:
        timings["train_step_cuda_ms"] = loop.cuda_ms
        timings["triplets_per_s_cuda"] = (seen / (loop.cuda_ms / 1000.0) if loop.cuda_ms > 0
                                          else float("nan"))
    model.to("cpu")
    if config.channels_last:
        model.to(memory_format=torch.contiguous_format)
    return TrainResult(loop.best_state, loop.history, loop.best, timings)
