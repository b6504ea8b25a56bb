"""The training loop of every learned descriptor.

A descriptor describes its training as a :class:`TrainingTask` (the loss of one step, its
validation metrics, how good a validation row is) and hands it to :func:`train_loop`
with the model, the optimiser and a :class:`Budget`. The loop, in order:

1. resumes from the saved training state of a killed fit of the same data and
   parameters (:class:`~shapebench.descriptors.learning.state.TrainingCheckpoint`), or
   validates the untrained network (the first row of the curves, the weights to beat);
2. runs steps until the step budget is spent, the wall clock passes ``max_minutes``
   (checked before each step, and counting the time of earlier, killed runs), or, for a
   budget with a :class:`~shapebench.descriptors.learning.convergence.Convergence` rule,
   the validation curve has stopped moving after its last learning-rate decay. A step
   sets the learning rate (``lr(step, elapsed_s)``), takes the task's loss, stops the
   run on a non-finite loss (no step is taken with it), and takes an optimiser step;
3. validates every ``eval_every`` steps, at every epoch end when the budget has epochs,
   and once more at the end: a history row (:func:`train_loop` lists its fields) and, when
   the task's score beats the best so far, a copy of the weights; after each
   validation the training state is saved;
4. ends with the best weights in the model and the state deleted.

The tqdm bar's total is :func:`~shapebench.descriptors.learning.state.expected_steps`
(the step budget, or where the clock will stop the run at the pace so far), so its
estimate is the real one; a run that stops on convergence has no known total (the bar
counts steps and shows their rate). The training time excludes validations; on CUDA the steps are
also timed with CUDA events.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from shapebench.descriptors.cuda_timer import CudaTimer
from shapebench.descriptors.learning.convergence import Convergence, plateaued, relative_change
from shapebench.descriptors.learning.state import TrainingCheckpoint, expected_steps
from shapebench.geometry.bars import bar as progress_bar

logger = logging.getLogger(__name__)


def cosine_lr(lr: float, step: int, max_steps: int, elapsed_s: float,
              max_minutes: float | None) -> float:
    """``lr * 0.5 * (1 + cos(pi * p))``, where the progress ``p`` is the larger of the
    fraction of steps done and the fraction of the wall-clock budget used (ignored when
    ``max_minutes`` is 0 or None), so that the rate reaches zero whichever limit ends
    the run."""
    p = step / max(max_steps, 1)
    if max_minutes and max_minutes > 0:
        p = max(p, elapsed_s / (60.0 * max_minutes))
    p = min(max(p, 0.0), 1.0)
    return float(lr) * 0.5 * (1.0 + math.cos(math.pi * p))


@dataclass(frozen=True)
class Budget:
    """How long a training runs and how often it is validated.

    Attributes
    ----------
    max_steps : int
        Optimiser steps in all (``epochs * steps_per_epoch`` for an epoch budget).
    max_minutes : float
        Wall-clock limit of the whole training, across resumes.
    eval_every : int
        Steps between validations (0: only at epoch ends and at the end).
    steps_per_epoch : int or None
        With epochs: a validation at every epoch end, and rows carry their ``epoch``.
    name : str
        What ``stopped_by`` says when the step budget ends the run (``"steps"``,
        ``"epochs"``).
    convergence : Convergence or None
        Stop when the validation curve has stopped moving (``max_steps`` and
        ``max_minutes`` are then ceilings: a run stopped by them has not converged).
        ``max_minutes`` then counts the CPU minutes of the training process, across
        resumes (with one thread, the wall minutes of a quiet machine), so that the load
        of a shared machine never ends a fit early.
    """

    max_steps: int
    max_minutes: float
    eval_every: int = 0
    steps_per_epoch: int | None = None
    name: str = "steps"
    convergence: Convergence | None = None

    def validates_at(self, step: int) -> bool:
        """Whether the loop validates once ``step`` steps are done."""
        return bool((self.eval_every and step % self.eval_every == 0)
                    or (self.steps_per_epoch and step % self.steps_per_epoch == 0))

    def epoch_of(self, step: int) -> int:
        """The (1-based) epoch that step ``step`` ends or lies in; 0 before any step."""
        return -(-step // self.steps_per_epoch) if self.steps_per_epoch else 0


class TrainingTask:
    """What a learned descriptor gives :func:`train_loop`: override :meth:`loss`,
    :meth:`validate` and :meth:`score`; the others have defaults."""

    def loss(self, step: int) -> torch.Tensor:
        """The loss of step ``step`` (0-based): draw its batch, run the network."""
        raise NotImplementedError

    def loss_value(self, loss: torch.Tensor) -> float:
        """The number the curves record for a step's loss."""
        return float(loss.detach())

    def validate(self) -> dict[str, float]:
        """Validation metrics of the model as it is now (``val_*``)."""
        raise NotImplementedError

    def score(self, row: dict[str, Any]) -> float:
        """How good a history row is (higher is better): the checkpoint criterion."""
        raise NotImplementedError

    def row(self) -> dict[str, Any]:
        """Extra fields of a history row (counters of the task's own)."""
        return {}

    def state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """What the task must save to resume: JSON-able metadata and arrays."""
        return {}, {}

    def restore(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
        """Take back what :meth:`state` saved."""


@dataclass
class LoopResult:
    """What :func:`train_loop` returns (the model holds the best weights).

    Attributes
    ----------
    history : list of dict
        One row per validation (see :func:`train_loop`).
    best : dict
        The row of the kept weights.
    best_state : dict
        Those weights, on CPU.
    steps : int
    elapsed_s, cpu_s : float
        Wall and CPU seconds of the whole training (across resumes).
    train_s : float
        Wall seconds of the steps (validations left out), across resumes.
    cuda_ms : float or None
        CUDA-event milliseconds of the steps in this run (None off CUDA).
    stopped_by : str
        ``Budget.name``, ``"wall-clock"``, ``"nan-loss"``, ``"converged"`` or
        ``"cpu-time"`` (the CPU ceiling of a converging run).
    resumed_from_step : int or None
    converged : bool or None
        Whether the convergence rule stopped the run (None without a rule).
    final_change : float or None
        Relative improvement of the best value of the convergence metric over the last
        ``window`` of the steps (None without a rule or rows before the window).
    lr_decay_steps : list of int
        Steps at which a plateau lowered the learning rate.
    """

    history: list[dict[str, Any]]
    best: dict[str, Any]
    best_state: dict[str, torch.Tensor]
    steps: int
    elapsed_s: float
    cpu_s: float
    train_s: float
    cuda_ms: float | None
    stopped_by: str
    resumed_from_step: int | None
    converged: bool | None = None
    final_change: float | None = None
    lr_decay_steps: list[int] | None = None


def _load() -> float | None:
    """The machine's one-minute load average (None where the OS has none)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def _cpu_copy(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def _rounded(row: dict[str, Any], keys: Sequence[str] | None = None) -> dict[str, Any]:
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()
            if keys is None or k in keys}


def train_loop(task: TrainingTask, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
               budget: Budget, *, lr: Callable[[int, float], float], rng: np.random.Generator,
               device: torch.device, checkpoint: TrainingCheckpoint | None = None,
               progress: bool = True, desc: str = "training",
               postfix: Sequence[str] = ("train_loss",), label: str = "training",
               on_validation: Callable[[dict[str, Any]], None] | None = None) -> LoopResult:
    """Train ``model`` in place with ``task``'s loss (see the module docstring).

    Parameters
    ----------
    task : TrainingTask
    model : torch.nn.Module
        Its parameters are the optimiser's; it ends with the best weights.
    optimizer : torch.optim.Optimizer
    budget : Budget
    lr : callable
        ``lr(step, elapsed_s)``: the learning rate of step ``step``.
    rng : numpy Generator
        The task's generator (saved and restored with the state, with torch's).
    device : torch.device
    checkpoint : TrainingCheckpoint, optional
        Where the state is saved at each validation and resumed from.
    progress, desc, postfix : the tqdm bar, its title and the row fields it shows.
    label : str
        Name in the log lines.
    on_validation : callable, optional
        Called with every new history row.

    Notes
    -----
    A history row holds ``step``, ``epoch`` (with epochs), the task's :meth:`~TrainingTask.row`
    fields, ``train_loss`` (mean since the previous row; None before any step), ``lr`` (of
    the last step), ``elapsed_s``, ``load_1m`` (the machine's load average: how quiet the
    run was) and the task's validation metrics.
    """
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    history: list[dict[str, Any]] = []
    best_row: dict[str, Any] | None = None
    best_score = -math.inf
    best_state = _cpu_copy(model)
    step, train_s, resumed_from = 0, 0.0, None
    rule = budget.convergence
    decay_steps: list[int] = []  # plateaus that lowered the learning rate
    converged = False
    losses: list[float] = []
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:  # a killed training of the same data and parameters
        best_state = checkpoint.restore(saved, model=model, optimizer=optimizer, rng=rng)
        meta = saved["meta"]
        step, history, best_row = int(meta["step"]), list(meta["history"]), meta["best_row"]
        best_score = float(meta["best_score"])
        t0 -= float(meta["elapsed_s"])  # the budget counts the time already spent
        cpu0 -= float(meta.get("cpu_s", meta["elapsed_s"]))  # an older state: its wall time
        train_s = float(meta["train_s"])
        decay_steps = [int(x) for x in meta.get("lr_decay_steps", [])]
        task.restore(meta["task"], saved["arrays"])
        resumed_from = step
        logger.info("%s: resuming the training at step %d (%.0f s already spent)", label, step,
                    meta["elapsed_s"])

    def bar_total() -> int | None:
        if rule is not None:
            return None  # stops on convergence: no known total
        return expected_steps(budget.max_steps, budget.max_minutes, step, time.perf_counter() - t0)

    def lr_scale() -> float:
        return rule.decay_factor ** len(decay_steps) if rule is not None else 1.0

    def test_plateau() -> None:
        """Lower the learning rate, or end the run, when the curve stopped moving."""
        nonlocal converged
        if rule is None or converged:
            return
        rows = [r for r in history if r.get(rule.metric) is not None]
        if not rows:
            return
        if plateaued([r["step"] for r in rows], [r[rule.metric] for r in rows], rule,
                     since_step=decay_steps[-1] if decay_steps else 0):
            if len(decay_steps) < rule.lr_decays:
                decay_steps.append(step)
                logger.info("%s: %s stopped moving at step %d: learning rate x%g", label,
                            rule.metric, step, rule.decay_factor)
            else:
                converged = True
                logger.info("%s: %s stopped moving at step %d after %d decays: converged",
                            label, rule.metric, step, len(decay_steps))

    bar = progress_bar(total=bar_total(), initial=step, desc=desc, enabled=progress, leave=False)

    def validate() -> None:
        nonlocal best_row, best_score, best_state
        row: dict[str, Any] = {"step": step}
        if budget.steps_per_epoch:
            row["epoch"] = budget.epoch_of(step)
        row.update(task.row())
        row.update({"train_loss": float(np.mean(losses)) if losses else None,
                    "lr": optimizer.param_groups[0]["lr"],
                    "elapsed_s": time.perf_counter() - t0, "load_1m": _load()})
        losses.clear()
        row.update(task.validate())
        score = task.score(row)
        history.append(row)
        if best_row is None or score > best_score:
            best_row, best_score, best_state = dict(row), score, _cpu_copy(model)
        logger.info("%s validation: %s", label, _rounded(row))
        test_plateau()
        bar.set_postfix(_rounded(row, postfix))
        bar.total = bar_total()
        bar.refresh()
        if checkpoint is not None and not converged:
            task_meta, task_arrays = task.state()
            checkpoint.save(model=model, optimizer=optimizer, best_state=best_state, rng=rng,
                            meta={"step": step, "history": history, "best_row": best_row,
                                  "best_score": best_score, "train_s": train_s,
                                  "elapsed_s": time.perf_counter() - t0,
                                  "cpu_s": time.process_time() - cpu0, "task": task_meta,
                                  "lr_decay_steps": decay_steps},
                            arrays=task_arrays)
        if on_validation is not None:
            on_validation(row)

    if saved is None:
        validate()  # the untrained network: the first row, the weights to beat
    model.train()
    cuda_timer = CudaTimer(device.type == "cuda")  # GPU time of the steps
    stopped_by = budget.name
    stretch = time.perf_counter()  # the steps since the last validation
    cuda_timer.start()

    def pause() -> None:  # the end of a stretch of steps
        nonlocal train_s
        cuda_timer.stop()
        train_s += time.perf_counter() - stretch

    while step < budget.max_steps and not converged:
        elapsed = time.perf_counter() - t0
        if rule is not None and time.process_time() - cpu0 > 60.0 * budget.max_minutes:
            stopped_by = "cpu-time"  # the ceiling of a converging run: not converged
            break
        if rule is None and elapsed > 60.0 * budget.max_minutes:
            stopped_by = "wall-clock"
            break
        for group in optimizer.param_groups:
            group["lr"] = lr(step, elapsed) * lr_scale()
        loss = task.loss(step)
        value = task.loss_value(loss)
        if not np.isfinite(value):
            stopped_by = "nan-loss"
            logger.warning("%s: the loss is %s at step %d: stopping", label, value, step)
            break
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        losses.append(value)
        step += 1
        bar.update(1)
        if budget.validates_at(step):
            pause()
            validate()
            stretch = time.perf_counter()
            cuda_timer.start()
    pause()
    if history[-1]["step"] != step:
        validate()
    if converged:
        stopped_by = "converged"
    bar.close()
    if checkpoint is not None:
        checkpoint.clear()
    model.load_state_dict(best_state)
    final_change = None
    if rule is not None:
        rows = [r for r in history if r.get(rule.metric) is not None]
        final_change = relative_change([r["step"] for r in rows], [r[rule.metric] for r in rows],
                                       rule.window, rule.lower_is_better)
    return LoopResult(history=history, best=best_row, best_state=best_state, steps=step,
                      elapsed_s=time.perf_counter() - t0, cpu_s=time.process_time() - cpu0,
                      train_s=train_s, cuda_ms=cuda_timer.ms if cuda_timer.enabled else None,
                      stopped_by=stopped_by, resumed_from_step=resumed_from,
                      converged=converged if rule is not None else None,
                      final_change=final_change, lr_decay_steps=decay_steps)
