"""``triplet_cnn``: the learned descriptor of Chen, Wang & Qin (CAGD 2018).

``fit(shapes, correspondences)`` builds the training triplets (both strategies of
section 5.1), the multi-scale features of section 4.1 and trains the CNN of section 4.2
with the triplet loss; ``compute(shape)`` gives every vertex a 160-d descriptor.

Three recipes, all first-class (parameter ``recipe``; cached separately since the
recipe enters the cache key): ``"paper"`` (the paper as written), ``"improved"`` and
``"oriented"`` (``improved`` plus a channel of orientation-aware samples; the registered
default since descriptor version 3, chosen on FAUST_r validation over three seeds; see
:mod:`shapebench.descriptors.triplet_cnn.features` and docs/triplet_cnn.md).

Checkpoints (:meth:`TripletCNNDescriptor.save` / :meth:`~TripletCNNDescriptor.load`)
are one ``.safetensors`` file: weights, the feature normalisation (signature
standardisation, histogram bin edges, covariance scale, image statistics), the recipe
(HKS time samples included), the training configuration, the curves, the triplet counts
and the timings. Loading never unpickles anything.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.descriptors.base import DescriptorInfo
from shapebench.descriptors.cuda_timer import CudaTimer
from shapebench.descriptors.learning.descriptor import FitData, LearnedDescriptor
from shapebench.descriptors.triplet_cnn.features import (
    FeatureNormalisation,
    FeatureRecipe,
    features_from_spectrum,
    fit_normalisation,
    get_recipe,
    paper_hks_times,
    shape_spectrum,
)
from shapebench.descriptors.triplet_cnn.triplets import (
    TripletConfig,
    batch_geometry,
    cached_triplets,
)
from shapebench.geometry.bars import bar
from shapebench.geometry.cache import Cache
from shapebench.geometry.jsonable import jsonable
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1
#: Settings of where and how a fit runs, not of what it learns (not restored by load(),
#: not in the training-state key: a killed fit may resume with other threads).
RUNTIME_PARAMS = ("device", "num_threads", "progress", "block_size")

#: Training settings that belong to a named recipe (used where the parameter is None).
TRAINING_DEFAULTS: dict[str, dict[str, Any]] = {
    "paper": {"across_negatives": "random", "l2_normalize": False, "lr_schedule": "constant",
              "lr": 0.01, "signature_skip": False, "batch_negatives": False},
    "improved": {"across_negatives": "ring", "l2_normalize": False, "lr_schedule": "cosine",
                 "lr": 0.02, "signature_skip": False, "batch_negatives": True},
}
#: ``improved``'s training plus the signature residual path (chosen on FAUST_r validation
#: over three seeds, docs/triplet_cnn.md).
TRAINING_DEFAULTS["oriented"] = {**TRAINING_DEFAULTS["improved"], "signature_skip": True}


@dataclass
class _FitInputs:
    """What :meth:`TripletCNNDescriptor._prepare` hands the rest of the fit."""

    data: FitData
    recipe: Any
    norm: Any
    train_triplets: Any
    val_triplets: Any
    geometry: Any
    bank: Any
    index: Any
    val_bank: Any
    val_index: Any
    callback: Any
    select_by: str


class TripletCNNDescriptor(LearnedDescriptor):
    """Deep triplet CNN descriptor (160-d per vertex).

    Parameters
    ----------
    The defaults are the recipe docs/triplet_cnn.md reports (``oriented``: the
    ``improved`` features and training plus the orientation channel and the signature
    residual path; 60,000 triplets, 2,000 validation triplets, 20 minutes, the checkpoint chosen by validation
    top-50 every 300 steps); the paper's own settings are ``recipe="paper",
    n_triplets=181_000, n_val_triplets=20_000, max_minutes=30, select_by="val_accuracy",
    eval_every=0`` (``bench/configs/paper.toml``).

    recipe : {"paper", "improved", "oriented"} or dict
        Feature recipe (a dict: a custom :class:`FeatureRecipe`, for ablations).
        ``"oriented"`` is ``improved`` plus a third input channel of orientation-aware
        samples (:func:`~shapebench.descriptors.triplet_cnn.features.orientation_signature`).
    n_triplets : int
        Training triplets (the paper: 181K on FAUST).
    across_fraction : float
        Share of across-shape triplets (strategy 1); the rest are within-shape.
    n_feature_points : int
        FPS feature points per shape (2,000).
    r_pos, r_neg : float
        Within-shape radii as fractions of the maximum geodesic distance (2%, 4%).
    across_negatives : {"random", "ring", "mixed"} or None
        Negatives of the across-shape strategy: the paper's random vertex, or one in the
        ring ``(R, 4R]`` around the positive (hard negatives), or half each
        (:mod:`shapebench.descriptors.triplet_cnn.triplets`). ``None``: the recipe's
        choice (:data:`TRAINING_DEFAULTS`: ``"random"`` for ``paper``, ``"ring"`` for
        ``improved``).
    n_val_triplets : int
        Validation triplets (same strategies, on the validation shapes).
    val_fraction : float
        Share of the training shapes held out for validation when ``fit`` gets no
        ``val_shapes`` (at least one shape, if there are four or more).
    epochs, max_minutes : int, float
        Training limits (whichever comes first).
    lr : float or None
        SGD learning rate; ``None``: the recipe's (0.01, the paper's, for ``paper``;
        0.02 for ``improved``).
    momentum, weight_decay, batch_size, alpha : float, float, int, float
        SGD and loss settings (0.9, 5e-4, 64, 0.5).
    lr_schedule : {"constant", "cosine"} or None
        The paper's constant rate, or a cosine decay to zero over the epoch or
        wall-clock budget (:func:`~shapebench.descriptors.triplet_cnn.training.scheduled_lr`);
        ``None``: the recipe's choice.
    dropout : float
        After the second and fourth convolutions (0 disables).
    l2_normalize : bool or None
        Unit-length descriptors (not in the paper); ``None``: the recipe's choice.
    signature_skip : bool or None
        A linear residual path from the point's own (binned) signature to the
        descriptor (:class:`~shapebench.descriptors.triplet_cnn.network.DescriptorCNN`;
        not in the paper); ``None``: the recipe's choice (on for ``oriented``, where it
        won on validation; off for ``paper`` and ``improved``, where it did not).
    batch_negatives : bool or None
        Train each anchor against every valid negative of its batch, not only its own
        (not in the paper): batches are drawn from the triplets of one shape (their
        positives' shape), and every positive or negative of the batch more than ``R``
        from an anchor's positive serves as a negative of that anchor
        (:func:`~shapebench.descriptors.triplet_cnn.network.batch_negative_loss`);
        ``None``: the recipe's choice (on for ``improved``, chosen on FAUST_r validation
        over three seeds, docs/triplet_cnn.md; off for ``paper``).
    loss_reduction : {"mean", "sum"}
        Optimise eq. 10's batch mean (default) or its sum.
    select_by : {"val_accuracy", "val_loss", "val_top50", "val_geo_error"}
        Checkpoint selection on the validation split (``val_top50`` needs two validation
        shapes with ground truth; without them ``val_accuracy`` is used, with a warning,
        and ``train_info_["select_by"]`` says so). ``val_geo_error``: the geodesic error
        of the nearest-neighbour maps between two validation shapes
        (:mod:`shapebench.descriptors.learning.validation`), lower is better.
    stop : {"budget", "converged"}
        ``"budget"``: train for ``epochs`` / ``max_minutes`` (the recipe's schedule).
        ``"converged"``: a constant learning rate, lowered x0.1 at each of two plateaus of
        the validation geodesic error, the run ending at the third (under 0.5 % change
        over the last 20 % of the steps); ``epochs`` and ``max_minutes`` (CPU minutes) are
        then ceilings, and a fit stopped by one is recorded as not converged.
    n_val_points : int
        Template points per validation pair for the geodesic error.
    eval_every : int
        Steps between validations (0: once per epoch).
    amp : {"auto", "off", "bf16"}
        bf16 autocast for *training*; ``"auto"``: bf16 only where a one-time probe of a
        training step on this machine (cached, recorded in ``train_info_`` and
        ``fit_metadata_``) finds it faster and within 3% of float32, else float32.
        Descriptors are always computed in float32 (exact, and stable under tiny input
        changes such as a vertex permutation).
    channels_last, compile : bool
        Memory format and ``torch.compile`` for the CNN.
    device : str
        ``"auto"`` (CUDA if available), ``"cpu"``, ``"cuda"``...
    seed : int
    num_threads : int
        torch CPU threads during fit/compute (0: leave as is).
    block_size : int
        Rows per block in the feature computation.
    progress : bool
        tqdm progress bars.
    """

    info = DescriptorInfo(
        name="triplet_cnn", version="3", learned=True, kind="learned",
        invariances=("rigid", "isometry", "scale"), requires=("torch", "safetensors"),
        citation="M. Chen, C. Wang, H. Qin. Jointly learning shape descriptors and their "
                 "correspondence via deep triplet CNNs. Computer Aided Geometric Design, 2018.",
        summary="Multi-scale HKS histogram/covariance images (biharmonic balls) mapped to "
                "160-d by a triplet-trained CNN",
        extra={"recipes": ("paper", "improved", "oriented"), "dim": 160},
    )
    checkpoint_class = "TripletCNNDescriptor"
    checkpoint_format = CHECKPOINT_FORMAT
    kept_on_load = RUNTIME_PARAMS
    runtime_params = RUNTIME_PARAMS

    def __init__(self, recipe: str | dict = "oriented", n_triplets: int = 60_000,
                 across_fraction: float = 0.5, n_feature_points: int = 2000,
                 r_pos: float = 0.02, r_neg: float = 0.04, across_negatives: str | None = None,
                 n_val_triplets: int = 2_000,
                 val_fraction: float = 0.15, epochs: int = 10, max_minutes: float = 20.0,
                 lr: float | None = None, lr_schedule: str | None = None, momentum: float = 0.9,
                 weight_decay: float = 5e-4, batch_size: int = 64, alpha: float = 0.5, dropout: float = 0.0,
                 l2_normalize: bool | None = None, signature_skip: bool | None = None,
                 batch_negatives: bool | None = None,
                 loss_reduction: str = "mean", select_by: str = "val_top50",
                 stop: str = "budget", n_val_points: int = 500,
                 eval_every: int = 300, amp: str = "auto", channels_last: bool = True,
                 compile: bool = False, device: str = "auto", seed: int = 0,
                 num_threads: int = 0, block_size: int = 512, progress: bool = True) -> None:
        self._store_params(locals())  # __init__ only stores its parameters

    @classmethod
    def conformance_params(cls) -> dict[str, Any]:
        """A tiny training budget for the conformance suite (seconds, not minutes)."""
        return {"n_triplets": 640, "n_val_triplets": 200, "n_feature_points": 200,
                "epochs": 1, "max_minutes": 1.0, "progress": False}

    # -- configuration ---------------------------------------------------------------------
    def feature_recipe(self) -> FeatureRecipe:
        """The recipe in force (the checkpoint's once fitted or loaded)."""
        stored = getattr(self, "recipe_", None)
        return FeatureRecipe.from_dict(stored) if stored is not None else get_recipe(self.recipe)

    def triplet_config(self, n_triplets: int | None = None) -> TripletConfig:
        return TripletConfig(n_triplets=int(self.n_triplets if n_triplets is None else n_triplets),
                             across_fraction=float(self.across_fraction),
                             n_feature_points=int(self.n_feature_points),
                             r_pos=float(self.r_pos), r_neg=float(self.r_neg),
                             across_negatives=self._training_setting("across_negatives"))

    def _training_setting(self, name: str) -> Any:
        value = getattr(self, name)
        if value is not None:
            return value
        # a custom recipe (a dict) named "improved+..." takes the improved defaults
        recipe = self.recipe if isinstance(self.recipe, str) else str(self.recipe.get("name", "paper"))
        recipe = recipe.split("+")[0]
        return TRAINING_DEFAULTS.get(recipe, TRAINING_DEFAULTS["paper"])[name]

    def train_config(self, select_by: str | None = None):
        """The :class:`TrainConfig` of these parameters (``select_by`` overrides)."""
        from shapebench.descriptors.triplet_cnn.training import TrainConfig

        return TrainConfig(lr=float(self._training_setting("lr")),
                           lr_schedule=self._training_setting("lr_schedule"),
                           momentum=self.momentum, weight_decay=self.weight_decay,
                           batch_size=int(self.batch_size), alpha=self.alpha,
                           loss_reduction=self.loss_reduction, dropout=self.dropout,
                           epochs=int(self.epochs), max_minutes=float(self.max_minutes),
                           eval_every=int(self.eval_every),
                           select_by=select_by or self.select_by,
                           seed=int(self.seed), device=self.device, amp=self.amp,
                           channels_last=bool(self.channels_last), compile=bool(self.compile),
                           num_threads=int(self.num_threads), progress=bool(self.progress),
                           batch_negatives=bool(self._training_setting("batch_negatives")),
                           stop=str(self.stop))

    # -- learning --------------------------------------------------------------------------
    def _split(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None
               ) -> tuple[list[int], list[int]]:
        n = len(shapes)
        if n >= 4 and self.val_fraction > 0:
            n_val = max(1, int(round(self.val_fraction * n)))
            perm = np.random.default_rng(self.seed).permutation(n)
            return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())
        return list(range(n)), []

    # -- the fit template's hooks (LearnedDescriptor.fit) ---------------------------------
    # Without ground truth only the within-shape triplet strategy is used; spectra and
    # training features are cached in ``cache``.
    def _fit_data(self, shapes, correspondences, val_shapes, val_correspondences) -> FitData:
        """Without ``val_shapes``, ``val_fraction`` of the shapes (at least 1, from 4 shapes
        on) is held out, drawn with ``seed``."""
        if val_shapes is None:
            train_ids, val_ids = self._split(shapes, correspondences)
            val_shapes = [shapes[i] for i in val_ids]
            val_correspondences = (None if correspondences is None
                                   else [correspondences[i] for i in val_ids])
            train_shapes = [shapes[i] for i in train_ids]
            train_corr = None if correspondences is None else [correspondences[i] for i in train_ids]
        else:
            train_shapes, train_corr = shapes, correspondences
            val_shapes = list(val_shapes)
        if not train_shapes:
            raise ValueError("triplet_cnn.fit needs at least one training shape")
        enough = len(val_shapes or []) >= 2 and val_correspondences is not None
        if self._geodesic_validation() and not enough:  # before any feature is computed
            raise ValueError("triplet_cnn: stop='converged' and select_by='val_geo_error' need "
                             "two validation shapes with ground truth")
        return FitData(train_shapes, train_corr, val_shapes, val_correspondences)

    def _geodesic_validation(self) -> bool:
        return self.stop == "converged" or self.select_by == "val_geo_error"

    def _prepare(self, data: FitData, cache, timings: dict[str, float]) -> _FitInputs:
        train_shapes, train_corr = data.shapes, data.correspondences
        val_shapes, val_correspondences = data.val_shapes, data.val_correspondences
        recipe = get_recipe(self.recipe)
        t = time.perf_counter()
        spectra = [shape_spectrum(s, recipe, cache)
                   for s in bar(train_shapes, desc="triplet_cnn spectra",
                                enabled=self.progress, leave=False)]
        timings["spectra_s"] = time.perf_counter() - t
        t = time.perf_counter()
        norm = fit_normalisation(spectra, recipe, seed=self.seed, block_size=self.block_size,
                                 shapes=train_shapes)
        timings["normalisation_s"] = time.perf_counter() - t

        t = time.perf_counter()
        train_triplets = cached_triplets(train_shapes, train_corr, self.triplet_config(),
                                         self.seed, cache, self.progress)
        val_triplets = None
        if val_shapes and self.n_val_triplets > 0:
            val_triplets = cached_triplets(val_shapes, val_correspondences,
                                           self.triplet_config(self.n_val_triplets),
                                           self.seed + 1_000_003, cache, self.progress)
        geometry = None
        if self._training_setting("batch_negatives"):
            geometry = batch_geometry(train_shapes, train_triplets, float(self.r_neg))
        timings["triplets_s"] = time.perf_counter() - t

        from shapebench.descriptors.triplet_cnn.training import build_bank

        t = time.perf_counter()
        bank, index = build_bank(train_shapes, train_triplets, recipe, norm, cache, self.progress,
                                 self.block_size)
        val_bank = val_index = None
        if val_triplets is not None and len(val_triplets):
            val_bank, val_index = build_bank(val_shapes, val_triplets, recipe, norm, cache,
                                             self.progress, self.block_size)
        timings["features_s"] = time.perf_counter() - t

        callback = None
        select_by = self.select_by
        enough = len(val_shapes or []) >= 2 and val_correspondences is not None
        if select_by == "val_top50" and not enough:
            logger.warning("triplet_cnn: select_by='val_top50' needs two validation shapes with "
                           "ground truth; selecting by 'val_accuracy' instead")
            select_by = "val_accuracy"
        if select_by == "val_top50" or self._geodesic_validation():
            callback = self._val_hit_rate_callback(val_shapes, val_correspondences, recipe, norm,
                                                   cache, geodesic=self._geodesic_validation())
        return _FitInputs(data, recipe, norm, train_triplets, val_triplets, geometry, bank, index,
                          val_bank, val_index, callback, select_by)

    def _build_model(self, prepared: _FitInputs):
        from shapebench.descriptors.triplet_cnn.network import TripletNetwork

        return TripletNetwork(in_channels=prepared.recipe.n_channels, dropout=float(self.dropout),
                              l2_normalize=bool(self._training_setting("l2_normalize")),
                              signature_skip=bool(self._training_setting("signature_skip")))

    def _train(self, model, prepared: _FitInputs, checkpoint, timings: dict[str, float]):
        """:func:`~shapebench.descriptors.triplet_cnn.training.train` (the loss: eq. 10 of
        the paper, in its training task)."""
        from shapebench.descriptors.triplet_cnn.training import train

        result = train(model, prepared.bank, prepared.index, prepared.val_bank,
                       prepared.val_index, self.train_config(select_by=prepared.select_by),
                       prepared.callback, checkpoint=checkpoint, geometry=prepared.geometry)
        timings.update({f"train_{k}" if not k.startswith("train") else k: v
                        for k, v in result.timings.items()})
        return result

    def _set_fitted(self, model, prepared: _FitInputs, result, timings: dict[str, float],
                    cache) -> None:
        from shapebench.descriptors.kernels import int8_counts_probe

        data, train_triplets, val_triplets = prepared.data, prepared.train_triplets, \
            prepared.val_triplets
        val_shapes = data.val_shapes
        self.model_ = model.cnn.eval()
        self.norm_ = prepared.norm
        self.recipe_ = prepared.recipe.to_dict()
        self.history_ = result.history
        self.train_info_ = {
            "best": result.best, "timings": timings,
            "triplets": jsonable(train_triplets.info),
            "val_triplets": jsonable(val_triplets.info) if val_triplets is not None else None,
            "n_train_shapes": len(data.shapes), "n_val_shapes": len(val_shapes or []),
            "bank_size": int(prepared.bank.shape[0]), "select_by": prepared.select_by,
            "train_config": self.train_config(select_by=prepared.select_by).to_dict(),
            "hks_times": paper_hks_times().tolist(),
        }
        if val_shapes:
            self.train_info_["inference"] = self.time_compute(val_shapes[0], cache)
        self.fit_metadata_ = {  # what the runner writes to fit.json
            "timings": timings, "n_train_shapes": len(data.shapes),
            "n_val_shapes": len(val_shapes or []), "triplets": jsonable(train_triplets.info),
            "steps": result.timings.get("steps"), "best": jsonable(result.best),
            "resumed_from_step": result.timings.get("resumed_from_step"),
            "stopped_by": result.timings.get("stopped_by"),
            "converged": result.timings.get("converged"),
            "final_change": result.timings.get("final_change"),
            "lr_decay_steps": result.timings.get("lr_decay_steps"),
            "train_wall_s": result.timings.get("train_wall_s"),
            "train_cpu_s": result.timings.get("train_cpu_s"),
            "kernels": {"amp": result.timings.get("amp"),
                        "amp_probe": result.timings.get("amp_probe"),
                        "int8_counts_probe": int8_counts_probe()},
            "seed": int(self.seed)}

    def _val_hit_rate_callback(self, val_shapes, val_corr, recipe, norm, cache,
                               geodesic: bool = False):
        """Top-k hit rates between two validation shapes, both ways (``select_by='val_top50'``),
        and with ``geodesic`` the geodesic error of their nearest-neighbour maps."""
        from shapebench.datasets.base import template_pairs
        from shapebench.descriptors.triplet_cnn.training import embed
        from shapebench.matching.cmc import mean_hit_rates

        if not val_shapes or val_corr is None or len(val_shapes) < 2:
            raise ValueError("select_by='val_top50' needs at least two validation shapes with "
                             "ground truth")
        members = [0, 1]
        images = [features_from_spectrum(shape_spectrum(val_shapes[i], recipe, cache), recipe,
                                         norm, block_size=self.block_size,
                                         shape=val_shapes[i]).astype(np.float16)
                  for i in members]
        pairs = [(a, b, template_pairs(val_corr[a], val_corr[b]))
                 for a in members for b in members if a != b]
        device = self.train_config().device
        metric = None
        if geodesic:
            from shapebench.descriptors.learning.validation import GeodesicValidation

            metric = GeodesicValidation([val_shapes[i] for i in members],
                                        [val_corr[i] for i in members],
                                        n_points=int(self.n_val_points), seed=int(self.seed))

        def callback(cnn) -> dict[str, float]:
            from shapebench.descriptors.learning.device import select_device

            dev = select_device(device)
            desc = [embed(cnn, im, device=dev, channels_last=bool(self.channels_last))
                    for im in images]
            out = mean_hit_rates(desc, pairs)
            if metric is not None:
                out.update(metric(desc))
            return out

        return callback

    # -- computing -------------------------------------------------------------------------
    def _device(self):
        from shapebench.descriptors.learning.device import select_device

        return select_device(self.device)

    def _compute_timed(self, shape: Shape, cache: Cache | str | None | bool = None
                       ) -> tuple[np.ndarray, dict[str, float]]:
        import torch

        from shapebench.descriptors.triplet_cnn.training import embed

        if self.num_threads:
            torch.set_num_threads(int(self.num_threads))
        recipe = self.feature_recipe()
        t0 = time.perf_counter()
        spectrum = shape_spectrum(shape, recipe, cache)
        t1 = time.perf_counter()
        images = features_from_spectrum(spectrum, recipe, self.norm_, block_size=self.block_size,
                                        shape=shape)
        t2 = time.perf_counter()
        device = self._device()
        self.model_.to(device)
        timings = {}
        timer = CudaTimer(device.type == "cuda")
        timer.start()
        out = embed(self.model_, images, device=device,
                    channels_last=bool(self.channels_last))
        if timer.enabled:
            timings["cnn_cuda_ms"] = timer.stop()
        self.model_.to("cpu")
        t3 = time.perf_counter()
        timings.update({"spectrum_s": t1 - t0, "features_s": t2 - t1, "cnn_s": t3 - t2,
                        "total_s": t3 - t0, "n_vertices": shape.n_vertices,
                        "device": str(device)})
        return out, timings

    # -- state -----------------------------------------------------------------------------
    def _state_arrays(self) -> dict[str, np.ndarray]:
        return self.norm_.to_arrays()

    def _weights_extra(self) -> Any:
        return self.recipe_

    def cache_params(self) -> dict[str, Any]:
        """Output depends on the recipe and the learned state only (not training settings)."""
        return {"recipe": self.feature_recipe().to_dict(), "version": self.info.version,
                "class": f"{type(self).__module__}:{type(self).__qualname__}",
                "weights": self.weights_hash()}

    def _file_metadata(self) -> dict[str, Any]:
        return {"recipe": self.recipe_, "params": self.get_params(), "history": self.history_,
                "train_info": jsonable(self.train_info_),
                "hks_times": paper_hks_times().tolist(),
                "l2_normalize": bool(self.model_.l2_normalize)}

    def _fitted_from_file(self, state, arrays, meta, params) -> dict[str, Any]:
        from shapebench.descriptors.triplet_cnn.network import DescriptorCNN

        model = DescriptorCNN(in_channels=int(state["conv1.weight"].shape[1]),
                              dropout=float(params.get("dropout", 0.0)),
                              l2_normalize=bool(meta.get("l2_normalize", False)),
                              signature_skip="skip.weight" in state)
        model.load_state_dict(state)
        return {"model_": model.eval(), "norm_": FeatureNormalisation.from_arrays(arrays),
                "recipe_": meta["recipe"]}

    @classmethod
    def from_checkpoint(cls, path: str | Path, **runtime: Any) -> TripletCNNDescriptor:
        """A new fitted descriptor read from ``path`` (``runtime``: device, num_threads...)."""
        return cls(**runtime).load(path)
