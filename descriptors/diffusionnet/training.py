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
truth pairs (:func:`shapebench.matching.cmc.mean_hit_rates`); the best checkpoint by
``select_by`` (:func:`validation_score`) is kept. The loop (budget, validation and
selection, resumable state, progress, timings, the cosine decay of the learning rate over
the budget) is the learning core's (:func:`shapebench.descriptors.learning.loop.train_loop`);
:class:`DiffusionNetTask` is what DiffusionNet gives it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from shapebench.datasets.base import template_pairs
from shapebench.descriptors.diffusionnet.network import DiffusionNet, ShapeTensors
from shapebench.descriptors.learning.convergence import Convergence
from shapebench.descriptors.learning.device import autocast
from shapebench.descriptors.learning.loop import (
    Budget,
    LoopResult,
    TrainingTask,
    cosine_lr,
    train_loop,
)
from shapebench.descriptors.learning.state import TrainingCheckpoint
from shapebench.descriptors.learning.validation import GeodesicValidation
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


#: Checkpoint criteria: the validation CMC at ranks 1, 10 and 50 averaged, top-50 alone, or
#: the geodesic error of the validation maps (:mod:`shapebench.descriptors.learning.validation`).
SELECT_BY = ("val_cmc", "val_top50", "val_geo_error")
#: How a fit ends: its step / wall-clock budget (cosine learning rate over it), or when
#: its validation geodesic error stopped moving (:mod:`~shapebench.descriptors.learning.convergence`).
STOPS = ("budget", "converged")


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
    rotation_axis: str | None = None
    rotation_degrees: float | None = None
    scale_jitter: float = 0.0
    noise_std: float = 0.0
    progress: bool = True
    select_by: str = "val_cmc"
    stop: str = "budget"

    def __post_init__(self) -> None:
        check_select_by(self.select_by)
        if self.stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {self.stop!r}")
        check_augmentation(self.rotation_axis, self.rotation_degrees, self.scale_jitter,
                           self.noise_std)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def validation_score(row: dict[str, Any], select_by: str = "val_cmc") -> float:
    """How good a validation row is (higher is better), for the checkpoint choice.

    ``"val_cmc"``: the mean of the exact-vertex hit rates at ranks 1, 10 and 50 (top-50
    alone saturates near 98 % on FAUST_r after a few hundred steps, where top-1 and top-10
    still rise); ``"val_top50"``: top-50 only; ``"val_geo_error"``: minus the geodesic
    error of the validation maps. Without validation pairs: minus the training loss
    (``-inf`` for a non-finite loss, or none yet).
    """
    check_select_by(select_by)
    if select_by == "val_geo_error" and row.get("val_geo_error") is not None:
        return -float(row["val_geo_error"])
    if "val_top50" in row:
        if select_by == "val_top50":
            return float(row["val_top50"])
        return float(np.mean([row["val_top1"], row["val_top10"], row["val_top50"]]))
    loss = row["train_loss"]
    return -float(loss) if loss is not None and np.isfinite(loss) else -np.inf


AXES = {"x": 0, "y": 1, "z": 2}


def check_augmentation(axis: str | None, degrees: float | None, scale_jitter: float,
                       noise_std: float) -> None:
    """Raise ``ValueError`` for augmentation settings :func:`augmentation` cannot draw."""
    if degrees is not None:
        if axis is None:
            raise ValueError("rotation_degrees needs a rotation_axis (the angle is about it)")
        if not 0.0 <= float(degrees) <= 180.0:
            raise ValueError(f"rotation_degrees must be in [0, 180], got {degrees}")
    if not 0.0 <= float(scale_jitter) < 1.0:
        raise ValueError(f"scale_jitter must be in [0, 1), got {scale_jitter}")
    if float(noise_std) < 0.0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")


def random_rotation(rng: np.random.Generator, axis: str | None = None,
                    degrees: float | None = None) -> torch.Tensor:
    """A random rotation, ``(3, 3) float32``: uniform over 3-D rotations (QR of a Gaussian
    matrix, sign-fixed) when ``axis`` is ``None``, else about the named coordinate axis
    (``"x"``, ``"y"`` or ``"z"``), for shapes whose up direction is known (SMAL_r's
    animals stand along +y): an angle uniform in ``[0, 2 pi)``, or in ``[-degrees,
    degrees]`` when ``degrees`` is given (shapes that also share a heading roughly, as
    ULRSSM's SMAL recipe assumes: +-90 degrees about y)."""
    if axis is not None:
        if axis not in AXES:
            raise ValueError(f"rotation_axis must be one of {sorted(AXES)} or None, got {axis!r}")
        u, v = [i for i in range(3) if i != AXES[axis]]
        if degrees is None:
            angle = rng.uniform(0.0, 2.0 * np.pi)
        else:
            angle = np.deg2rad(rng.uniform(-float(degrees), float(degrees)))
        q = np.eye(3)
        q[u, u] = q[v, v] = np.cos(angle)
        q[u, v], q[v, u] = -np.sin(angle), np.sin(angle)
        return torch.from_numpy(q.astype(np.float32))
    if degrees is not None:
        raise ValueError("rotation_degrees needs a rotation_axis (the angle is about it)")
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return torch.from_numpy(q.astype(np.float32))


@dataclass
class Augmentation:
    """One random transform of an xyz input: ``(x R^T + noise) * scale``.

    ``rotation`` ``(3, 3)``, ``noise`` ``(n, 3)`` (Gaussian, clipped at 5 standard
    deviations) and ``scale`` ``(3,)`` (one factor per axis), each ``None`` when off.
    """

    rotation: torch.Tensor | None = None
    noise: torch.Tensor | None = None
    scale: torch.Tensor | None = None

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        if self.rotation is not None:
            x = x @ self.rotation.T.to(x.device)
        if self.noise is not None:
            x = x + self.noise.to(x.device)
        if self.scale is not None:
            x = x * self.scale.to(x.device)
        return x


def augmentation(rng: np.random.Generator, n_vertices: int, config: FitConfig
                 ) -> Augmentation | None:
    """The random transform of one shape's xyz input for one step (``None``: none).

    The rotation (when ``random_rotations``) is drawn first and alone when only rotations
    are on, so fits begun without noise or scaling draw the same numbers as before these
    settings existed.
    """
    if not (config.random_rotations or config.noise_std or config.scale_jitter):
        return None
    aug = Augmentation()
    if config.random_rotations:
        aug.rotation = random_rotation(rng, config.rotation_axis, config.rotation_degrees)
    if config.noise_std:
        std = float(config.noise_std)
        noise = np.clip(rng.normal(0.0, std, size=(n_vertices, 3)), -5 * std, 5 * std)
        aug.noise = torch.from_numpy(noise.astype(np.float32))
    if config.scale_jitter:
        s = float(config.scale_jitter)
        aug.scale = torch.from_numpy(rng.uniform(1 - s, 1 + s, size=3).astype(np.float32))
    return aug


def contrastive_loss(za: torch.Tensor, zb: torch.Tensor, tau: float) -> torch.Tensor:
    """Symmetric InfoNCE: row ``i`` of ``za`` matches row ``i`` of ``zb`` (cosine / ``tau``)."""
    za = torch.nn.functional.normalize(za.float(), dim=1)
    zb = torch.nn.functional.normalize(zb.float(), dim=1)
    logits = za @ zb.T / tau
    target = torch.arange(za.shape[0], device=za.device)
    return 0.5 * (torch.nn.functional.cross_entropy(logits, target)
                  + torch.nn.functional.cross_entropy(logits.T, target))


def forward(model: DiffusionNet, item: Prepared, augment: Augmentation | None = None,
            amp: str = "off") -> torch.Tensor:
    """Descriptors of one prepared shape (``augment`` applies to the xyz input only)."""
    x = item.features
    if augment is not None:
        x = augment.apply(x)
    with autocast(x.device, amp):
        out = model(x, item.tensors)
    return out.float()


def validate(model: DiffusionNet, val: Sequence[Prepared], pairs: list[tuple[int, int, np.ndarray]],
             geodesic: GeodesicValidation | None = None) -> dict[str, float]:
    """Mean exact-vertex hit rates over the validation pairs (float32, eval mode), and the
    geodesic error of their nearest-neighbour maps when ``geodesic`` is given."""
    was = model.training
    model.eval()
    with torch.no_grad():
        desc = [forward(model, item).cpu().numpy() for item in val]
    model.train(was)
    out = mean_hit_rates(desc, pairs)
    if geodesic is not None:
        out.update(geodesic(desc))
    return out


class DiffusionNetTask(TrainingTask):
    """DiffusionNet's part of a training: a step runs the network on one or two whole
    shapes (contrastive pairs, or one group of triplets), validation is the hit rates
    between the validation shapes, the criterion :func:`validation_score`."""

    def __init__(self, model: DiffusionNet, train: Sequence[Prepared], val: Sequence[Prepared],
                 config: FitConfig, rng: np.random.Generator, device: torch.device,
                 triplet_groups: dict[tuple[int, int], np.ndarray] | None,
                 triplet_vertices: np.ndarray | None,
                 geodesic: GeodesicValidation | None = None) -> None:
        self.model, self.train, self.val = model, train, val
        self.geodesic = geodesic
        self.config, self.rng, self.device = config, rng, device
        with_gt = [i for i, item in enumerate(train) if item.template_to_vertex is not None]
        self.train_pairs = [(a, b) for a in with_gt for b in with_gt if a != b and template_pairs(
            train[a].template_to_vertex, train[b].template_to_vertex).shape[0] > 0]
        if config.loss == "contrastive" and not self.train_pairs:
            raise ValueError("the contrastive loss needs two training shapes with common ground "
                             "truth (template_to_vertex)")
        if config.loss == "triplet" and not triplet_groups:
            raise ValueError("the triplet loss needs triplets (none were sampled)")
        self.triplet_groups, self.triplet_vertices = triplet_groups, triplet_vertices
        self.group_keys = sorted(triplet_groups) if triplet_groups else []
        self.group_sizes = np.array([triplet_groups[k].size for k in self.group_keys],
                                    dtype=np.float64)
        self.val_pairs = []
        for a in range(len(val)):
            for b in range(len(val)):
                if a != b and val[a].template_to_vertex is not None and \
                        val[b].template_to_vertex is not None:
                    pairs = template_pairs(val[a].template_to_vertex, val[b].template_to_vertex)
                    if pairs.shape[0]:  # shapes of different classes share no ground truth
                        self.val_pairs.append((a, b, pairs))

    def _augment(self, item: Prepared) -> Augmentation | None:
        return augmentation(self.rng, item.features.shape[0], self.config)

    def loss(self, step: int) -> torch.Tensor:
        config, rng, train = self.config, self.rng, self.train
        if config.loss == "contrastive":
            a, b = self.train_pairs[rng.integers(len(self.train_pairs))]
            pairs = template_pairs(train[a].template_to_vertex, train[b].template_to_vertex)
            if config.n_contrastive and pairs.shape[0] > config.n_contrastive:
                pairs = pairs[rng.choice(pairs.shape[0], config.n_contrastive, replace=False)]
            aug = [self._augment(train[a]), self._augment(train[b])]
            za = forward(self.model, train[a], aug[0], config.amp)
            zb = forward(self.model, train[b], aug[1], config.amp)
            pa = torch.from_numpy(pairs[:, 0]).to(self.device)
            pb = torch.from_numpy(pairs[:, 1]).to(self.device)
            return contrastive_loss(za[pa], zb[pb], config.tau)
        key = self.group_keys[rng.choice(len(self.group_keys),
                                         p=self.group_sizes / self.group_sizes.sum())]
        members = self.triplet_groups[key]
        if members.size > config.batch_triplets:
            members = rng.choice(members, config.batch_triplets, replace=False)
        tv = torch.from_numpy(self.triplet_vertices[members]).to(self.device)
        sa, sp = key
        za = forward(self.model, train[sa], self._augment(train[sa]), config.amp)
        zp = za if sp == sa else forward(self.model, train[sp], self._augment(train[sp]),
                                         config.amp)
        return triplet_loss(za[tv[:, 0]], zp[tv[:, 1]], zp[tv[:, 2]], alpha=config.alpha)

    def validate(self) -> dict[str, float]:
        return validate(self.model, self.val, self.val_pairs,
                        self.geodesic) if self.val_pairs else {}

    def score(self, row: dict[str, Any]) -> float:
        return validation_score(row, self.config.select_by)


def train_diffusionnet(model: DiffusionNet, train: Sequence[Prepared], val: Sequence[Prepared],
                       config: FitConfig, triplet_groups: dict[tuple[int, int], np.ndarray] | None
                       = None, triplet_vertices: np.ndarray | None = None,
                       device: torch.device | str = "cpu",
                       on_validation: Callable[[dict[str, Any]], None] | None = None,
                       checkpoint: TrainingCheckpoint | None = None,
                       geodesic: GeodesicValidation | None = None
                       ) -> LoopResult:
    """Train ``model`` in place; it ends with the best checkpoint's weights.

    Parameters
    ----------
    model : DiffusionNet
    train, val : prepared shapes (validation needs >= 2 shapes with ground truth)
    config : FitConfig
    triplet_groups : dict (anchor shape, positive shape) -> triplet indices, for ``"triplet"``
    triplet_vertices : (T, 3) int64, vertices of anchor, positive, negative
    device : torch device
    on_validation : callable, optional
        Called with every history row.
    checkpoint : TrainingCheckpoint, optional
        Where the training state is saved at every validation and resumed from.
    geodesic : GeodesicValidation, optional
        Adds ``val_geo_error`` to the validation rows (needed by ``stop="converged"``
        and ``select_by="val_geo_error"``).

    Returns
    -------
    :class:`~shapebench.descriptors.learning.loop.LoopResult`: ``history`` (rows: step,
    train_loss, lr, elapsed_s, val_top1/10/50), ``best`` (the selected row), ``steps``,
    ``elapsed_s``, ``stopped_by``, ``resumed_from_step``, ``cuda_ms``.
    """
    if config.loss not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {config.loss!r}")
    device = torch.device(device)
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    model.to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr,
                                 weight_decay=config.weight_decay)
    needs_geodesic = config.stop == "converged" or config.select_by == "val_geo_error"
    if needs_geodesic and geodesic is None:
        raise ValueError(f"stop={config.stop!r} with select_by={config.select_by!r} needs the "
                         "geodesic validation metric (validation shapes with ground truth)")
    task = DiffusionNetTask(model, train, val, config, rng, device, triplet_groups,
                            triplet_vertices, geodesic)
    converging = config.stop == "converged"
    budget = Budget(max_steps=config.max_steps, max_minutes=config.max_minutes,
                    eval_every=config.eval_every,
                    convergence=Convergence(metric="val_geo_error") if converging else None)

    def schedule(step: int, elapsed: float) -> float:
        if converging:  # constant; the plateaus of the validation curve lower it
            return float(config.lr)
        return cosine_lr(config.lr, step, config.max_steps, elapsed, config.max_minutes)

    result = train_loop(task, model, optimizer, budget, lr=schedule,
                        rng=rng, device=device, checkpoint=checkpoint, progress=config.progress,
                        desc=f"diffusionnet training ({config.loss})",
                        postfix=("train_loss", "val_top50", "val_geo_error"),
                        label="diffusionnet",
                        on_validation=on_validation)
    model.to("cpu").eval()
    return result
