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
- :func:`save_checkpoint` / :func:`load_checkpoint`: safetensors, which cannot run code.

Device: ``"auto"`` takes CUDA when available. On CUDA the step time is also measured
with CUDA events; on every device the wall and process CPU times are recorded.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from shapebench.descriptors.cuda_timer import CudaTimer
from shapebench.descriptors.training_state import TrainingCheckpoint, expected_steps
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
from shapebench.geometry.cache import Cache
from shapebench.geometry.jsonable import jsonable
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

SELECT_BY = ("val_accuracy", "val_loss", "val_top50")
LR_SCHEDULES = ("constant", "cosine")


def select_device(device: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA if available, else CPU; otherwise ``torch.device(device)``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device='cuda' asked for, but CUDA is not available")
    return dev


def resolve_amp(amp: str, device: torch.device, probe: dict | None = None) -> str:
    """The autocast mode to use: ``"off"`` (float32) or ``"bf16"``.

    ``"auto"`` means bf16 only where ``probe`` (a verdict of
    :func:`shapebench.descriptors.kernels.autocast_probe` for this workload on this machine)
    found it faster and close enough to float32; without a probe, float32. bf16 autocast
    trains ~2x faster on CPUs with AMX and on recent GPUs, and can be slower elsewhere.
    """
    if amp not in ("auto", "off", "bf16"):
        raise ValueError(f"amp must be 'auto', 'off' or 'bf16', got {amp!r}")
    if amp != "auto":
        return amp
    return "bf16" if probe is not None and probe.get("use") else "off"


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
    p = step / max(total_steps, 1)
    if config.max_minutes and config.max_minutes > 0:
        p = max(p, elapsed_s / (60.0 * config.max_minutes))
    p = min(max(p, 0.0), 1.0)
    return float(config.lr) * 0.5 * (1.0 + math.cos(math.pi * p))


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
    for s in tqdm(used, desc="features", disable=not progress, leave=False):
        sel = np.flatnonzero(shape_of == s)  # sorted by vertex within the shape
        feats = multiscale_features(shapes[int(s)], recipe, norm, rows=vertex_of[sel], cache=cache,
                                    block_size=block_size, store=True)
        bank[sel] = feats.astype(np.float16)
    return bank, inverse.reshape(-1, 3).astype(np.int64)


# -- embedding and evaluation --------------------------------------------------------------
def _with_channels(x: torch.Tensor) -> torch.Tensor:
    """``(b, 64, 64) -> (b, 1, 64, 64)``; ``(b, c, 64, 64)`` unchanged."""
    return x[:, None] if x.ndim == 3 else x


def _autocast(device: torch.device, amp: str):
    enabled = amp == "bf16"
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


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
        with _autocast(device, amp):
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
        with _autocast(device, config.amp):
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
        last row; None before any step), validation metrics, elapsed seconds.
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


def _score(row: dict[str, Any], select_by: str) -> float:
    value = row.get(select_by)
    if value is None or not np.isfinite(value):
        return -math.inf
    return -value if select_by == "val_loss" else value


def device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    import platform

    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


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
        (:mod:`shapebench.descriptors.training_state`).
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
    if config.lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {config.lr_schedule!r}")
    if config.num_threads:
        torch.set_num_threads(int(config.num_threads))
    device = select_device(config.device)
    probe = None
    if config.amp == "auto":
        in_channels = 1 if bank.ndim == 3 else int(bank.shape[1])
        probe = amp_probe(in_channels, config.batch_size, device, config.channels_last)
    config = replace(config, amp=resolve_amp(config.amp, device, probe))
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    model.to(device)
    if config.channels_last:
        model.to(memory_format=torch.channels_last)
    cnn = model.cnn
    step_fn_model = torch.compile(cnn) if config.compile else cnn
    optimizer = torch.optim.SGD(model.parameters(), lr=config.lr, momentum=config.momentum,
                                weight_decay=config.weight_decay)
    bank_t = torch.from_numpy(np.ascontiguousarray(bank))
    val_bank_t = None if val_bank is None else torch.from_numpy(np.ascontiguousarray(val_bank))
    if device.type == "cuda":
        bank_t = bank_t.to(device)
        val_bank_t = None if val_bank_t is None else val_bank_t.to(device)
    n = index.shape[0]
    steps_per_epoch = max(1, math.ceil(n / config.batch_size))
    points_t = None
    if config.batch_negatives:
        groups = np.asarray(geometry[0])
        points_t = torch.from_numpy(np.ascontiguousarray(geometry[1], dtype=np.float32))
        steps_per_epoch = grouped_batches(groups, config.batch_size)

    def epoch_order() -> np.ndarray:
        if config.batch_negatives:
            return grouped_order(groups, config.batch_size, rng)
        return rng.permutation(n)

    history: list[dict[str, Any]] = []
    best_row: dict[str, Any] = {}
    best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    best_score = -math.inf
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    train_seconds = 0.0
    cuda_timer = CudaTimer(device.type == "cuda")  # GPU time of the training steps
    seen = 0
    step = 0
    running, running_n = 0.0, 0
    stop = False

    def validate(epoch: int) -> None:
        nonlocal best_score, best_state, best_row, running, running_n
        row: dict[str, Any] = {"step": step, "epoch": epoch, "triplets_seen": seen,
                               "train_loss": running / running_n if running_n else None,
                               "lr": optimizer.param_groups[0]["lr"],
                               "elapsed_s": time.perf_counter() - t0}
        running, running_n = 0.0, 0
        if val_bank_t is not None and val_index is not None and len(val_index):
            row.update(evaluate_triplets(cnn, val_bank_t, val_index, config, device))
        if val_callback is not None:
            row.update(val_callback(cnn))
        if config.select_by not in row or not np.isfinite(row.get(config.select_by, np.nan)):
            loss = row["train_loss"]  # no validation data: the training loss selects
            score = -loss if loss is not None and np.isfinite(loss) else -math.inf
        else:
            score = _score(row, config.select_by)
        history.append(row)
        logger.info("validation %s", {k: (round(v, 4) if isinstance(v, float) else v)
                                      for k, v in row.items()})
        if score > best_score:
            best_score = score
            best_row = dict(row)
            best_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}

    def save_state(epoch: int, next_batch: int, order: np.ndarray | None) -> None:
        """Where to go on from: batch ``next_batch`` of ``epoch`` (its shuffled ``order``)."""
        if checkpoint is None:
            return
        checkpoint.save(model=model, optimizer=optimizer, best_state=best_state, rng=rng,
                        meta={"step": step, "seen": seen, "epoch": epoch,
                              "next_batch": next_batch, "history": history,
                              "best_row": best_row, "best_score": best_score,
                              "elapsed_s": time.perf_counter() - t0,
                              "train_seconds": train_seconds},
                        arrays={"order": order} if order is not None else None)

    start_epoch, start_batch, order = 1, 0, None
    resumed_from = None
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:  # a killed training of the same data and parameters
        best_state = checkpoint.restore(saved, model=model, optimizer=optimizer, rng=rng)
        meta = saved["meta"]
        step, seen = int(meta["step"]), int(meta["seen"])
        history, best_row = list(meta["history"]), dict(meta["best_row"])
        best_score = float(meta["best_score"])
        t0 -= float(meta["elapsed_s"])  # the wall-clock budget counts the time already spent
        train_seconds = float(meta["train_seconds"])
        start_epoch, start_batch = int(meta["epoch"]), int(meta["next_batch"])
        if start_batch:
            order = np.asarray(saved["arrays"]["order"], dtype=np.int64)
        resumed_from = step
        logger.info("triplet_cnn: resuming the training at step %d (epoch %d)", step,
                    start_epoch)
    else:
        validate(0)  # the untrained network, for the curves
    total_steps = steps_per_epoch * config.epochs
    bar = tqdm(total=expected_steps(total_steps, config.max_minutes, step, time.perf_counter() - t0),
               initial=step, desc="training", disable=not config.progress, leave=False)
    model.train()
    for epoch in range(start_epoch, config.epochs + 1):
        first_batch = start_batch if epoch == start_epoch else 0
        if order is None:
            order = epoch_order()
        epoch_start = time.perf_counter()
        cuda_timer.start()
        for b in range(first_batch, steps_per_epoch):
            rows = order[b * config.batch_size:(b + 1) * config.batch_size]
            idx = torch.as_tensor(index[rows])
            x = _with_channels(bank_t[idx.T.reshape(-1)].to(device=device, dtype=torch.float32))
            if config.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            with _autocast(device, config.amp):
                z = step_fn_model(x)
            za, zp, zn = torch.chunk(z.float(), 3, dim=0)
            if points_t is not None:
                loss = batch_negative_loss(za, zp, zn, points_t[torch.as_tensor(rows)].to(device),
                                           config.alpha)
            else:
                loss = triplet_loss(za, zp, zn, config.alpha, config.loss_reduction)
            lr = scheduled_lr(config, step, total_steps, time.perf_counter() - t0)
            for group in optimizer.param_groups:
                group["lr"] = lr
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            batch = idx.shape[0]
            loss_value = float(loss.detach()) / (batch if config.loss_reduction == "sum" else 1)
            running += loss_value
            running_n += 1
            seen += batch
            step += 1
            bar.update(1)
            if not np.isfinite(loss_value):
                logger.warning("training loss is %s at step %d: stopping", loss_value, step)
                stop = True
                break
            if config.eval_every and step % config.eval_every == 0 and b + 1 < steps_per_epoch:
                cuda_timer.stop()
                train_seconds += time.perf_counter() - epoch_start
                validate(epoch)
                save_state(epoch, b + 1, order)
                bar.total = expected_steps(total_steps, config.max_minutes, step, time.perf_counter() - t0)
                bar.refresh()
                epoch_start = time.perf_counter()
                cuda_timer.start()
            if (time.perf_counter() - t0) / 60.0 > config.max_minutes:
                stop = True
                break
        cuda_timer.stop()
        train_seconds += time.perf_counter() - epoch_start
        validate(epoch)
        order = None
        if stop:
            break
        save_state(epoch + 1, 0, None)
    bar.close()
    if checkpoint is not None:
        checkpoint.clear()
    wall = time.perf_counter() - t0
    timings = {"device": str(device), "device_name": device_name(device),
               "wall_s": wall, "cpu_s": time.process_time() - cpu0,
               "train_step_wall_s": train_seconds, "steps": step, "triplets_seen": seen,
               "epochs_run": history[-1]["epoch"] if history else 0,
               "triplets_per_s": seen / train_seconds if train_seconds > 0 else float("nan"),
               "stopped_by": "wall-clock" if stop and wall / 60 > config.max_minutes else
                             ("nan-loss" if stop else "epochs"),
               "amp": config.amp, "channels_last": config.channels_last,
               "compile": config.compile, "torch_threads": torch.get_num_threads(),
               "amp_probe": probe, "resumed_from_step": resumed_from}
    if device.type == "cuda":
        timings["train_step_cuda_ms"] = cuda_timer.ms
        timings["triplets_per_s_cuda"] = (seen / (cuda_timer.ms / 1000.0) if cuda_timer.ms > 0
                                          else float("nan"))
    model.load_state_dict(best_state)
    model.to("cpu")
    if config.channels_last:
        model.to(memory_format=torch.contiguous_format)
    return TrainResult(best_state, history, best_row, timings)


# -- checkpoints ---------------------------------------------------------------------------
def save_checkpoint(path: str | Path, state_dict: dict[str, torch.Tensor],
                    arrays: dict[str, np.ndarray], metadata: dict[str, Any]) -> Path:
    """Write weights, extra arrays and JSON metadata to one ``.safetensors`` file."""
    from safetensors.torch import save_file

    tensors = {f"weights.{k}": v.detach().cpu().contiguous() for k, v in state_dict.items()}
    for name, value in arrays.items():
        tensors[name] = torch.from_numpy(np.ascontiguousarray(value))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata={"shapebench": json.dumps(jsonable(metadata, fallback=repr))})
    return path


def weights_digest(state_dict: dict[str, torch.Tensor], arrays: dict[str, np.ndarray],
                   extra: Any = None) -> str:
    """SHA-1 of a model's weights, its extra arrays and a JSON-able ``extra`` (the cache key)."""
    import hashlib

    digest = hashlib.sha1()
    for name, tensor in sorted(state_dict.items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    for name, value in sorted(arrays.items()):
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(value).tobytes())
    digest.update(json.dumps(extra, sort_keys=True).encode())
    return digest.hexdigest()


def read_checkpoint(path: str | Path, class_name: str, fmt: int, label: str,
                    runtime_keys: Sequence[str]) -> tuple[dict[str, torch.Tensor],
                                                          dict[str, np.ndarray], dict[str, Any],
                                                          dict[str, Any]]:
    """:func:`load_checkpoint`, checking the class and format; also the stored parameters
    without the runtime settings (``runtime_keys``), which stay the loading instance's."""
    state, arrays, meta = load_checkpoint(path)
    if meta.get("class") != class_name:
        raise ValueError(f"{path} is not a {label} checkpoint")
    if meta.get("format") != fmt:
        raise ValueError(f"{path}: checkpoint format {meta.get('format')} is not {fmt}")
    params = {k: v for k, v in dict(meta.get("params", {})).items() if k not in runtime_keys}
    return state, arrays, meta, params


def load_checkpoint(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, np.ndarray],
                                               dict[str, Any]]:
    """Read a checkpoint written by :func:`save_checkpoint` (no pickle involved)."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no triplet_cnn checkpoint at {path}")
    state, arrays = {}, {}
    try:
        with safe_open(str(path), framework="pt") as handle:
            meta = handle.metadata() or {}
            for key in handle.keys():
                tensor = handle.get_tensor(key)
                if key.startswith("weights."):
                    state[key[len("weights."):]] = tensor
                else:
                    arrays[key] = tensor.numpy()
    except Exception as exc:  # safetensors raises its own error types
        raise ValueError(f"{path} is not a readable triplet_cnn checkpoint: {exc}") from exc
    if "shapebench" not in meta:
        raise ValueError(f"{path} has no shapebench metadata: not a triplet_cnn checkpoint")
    return state, arrays, json.loads(meta["shapebench"])
