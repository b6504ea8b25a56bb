"""The registered ``diffusionnet`` descriptor: DiffusionNet trained for correspondence.

Pipeline for one shape: eigenpairs (the project's cached :func:`compute_spectrum`, rescaled
to unit area), tangent frames and the gradient operator (:mod:`.operators`), input features
(WKS of the same eigenpairs by default, z-scored with training statistics; or unit-area xyz,
randomly rotated during training), then the network (:mod:`.network`). Output ``(n, d)``
float32. Training: :mod:`.training` (triplet loss of Chen et al. 2018, eq. 10, on both of
their triplet strategies, or a dense contrastive loss over all ground-truth vertices).

Checkpoints: one ``.safetensors`` file (weights, input standardisation, JSON metadata with
the parameters, ``history_`` and ``train_info_``); no pickle.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shapebench.descriptors.base import DescriptorInfo
from shapebench.descriptors.learning.descriptor import FitData, LearnedDescriptor
from shapebench.geometry.cache import Cache
from shapebench.geometry.jsonable import jsonable
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1
INPUTS = ("wks", "xyz")
#: Settings of where and how a fit runs, not of what it learns (not stored, not in the
#: training-state key: a killed fit may resume with other threads or progress bars).
RUNTIME_PARAMS = ("device", "num_threads", "progress")
#: Parameters added after fits were under way: they enter the training-state key only when
#: set, so those fits resume.
KEYED_WHEN_SET = ("rotation_axis", "rotation_degrees", "scale_jitter", "noise_std")
#: The xyz input's augmentations beyond the rotation (:func:`~shapebench.descriptors.
#: diffusionnet.training.augmentation`).
AUGMENTATIONS = ("rotation_degrees", "scale_jitter", "noise_std")


def stretched_copies(shapes: Sequence[Shape], n_copies: int, stretch: float, seed: int
                     ) -> list[Shape]:
    """``n_copies`` stretched copies of each shape, in order (all copies of the first shape,
    then of the second...): vertices scaled by ``exp(u)`` along three random orthogonal
    axes, ``u ~ U[-stretch, stretch]`` per axis. Same faces (so the same ground truth).

    Parameters
    ----------
    shapes : sequence of Shape
    n_copies : int
        Copies per shape (>= 0).
    stretch : float
        Largest log-scale factor (>= 0).
    seed : int
    """
    if n_copies < 0 or stretch < 0:
        raise ValueError(f"n_stretched and stretch must be >= 0, got {n_copies}, {stretch}")
    rng = np.random.default_rng([seed, 0x57e7c4])
    out = []
    for shape in shapes:
        centre = shape.vertices.mean(axis=0)
        for j in range(n_copies):
            axes, _ = np.linalg.qr(rng.standard_normal((3, 3)))
            factors = np.exp(rng.uniform(-stretch, stretch, 3))
            v = (shape.vertices - centre) @ axes @ np.diag(factors) @ axes.T + centre
            out.append(shape.with_vertices(v, name=f"{shape.name}~stretch{j}"))
    return out


@dataclass
class _FitInputs:
    """What :meth:`DiffusionNetDescriptor._prepare` hands the rest of the fit."""

    data: FitData
    device: Any
    train_items: list
    val_items: list
    groups: Any
    vertices: Any
    triplet_info: Any
    n_copies: int
    solver: str
    probe_verdict: Any = None
    geodesic: Any = None
    config: Any = None


class DiffusionNetDescriptor(LearnedDescriptor):
    """DiffusionNet per-vertex descriptor (``out_dim`` per vertex).

    Parameters
    ----------
    input_features : {"wks", "xyz"}
        ``"wks"``: the ``aubry2011`` WKS (``n_wks`` energies) of the shape's eigenpairs,
        z-scored with training statistics (intrinsic: the descriptor is then invariant to
        rigid motions). ``"xyz"``: centred unit-area coordinates, with a random rotation
        of each shape at every training step when ``random_rotations``.
    n_wks : int
        WKS energies (input channels for ``"wks"``).
    k_eig : int
        Eigenpairs for the spectral diffusion (and the WKS).
    width, n_blocks, out_dim, dropout : network size (128, 4, 128 in Sharp et al.).
    loss : {"contrastive", "triplet"}
        Training objective (see :mod:`shapebench.descriptors.diffusionnet.training`).
    n_triplets, across_fraction, n_feature_points, across_negatives :
        Triplet sampling for ``loss="triplet"`` (the paper's two strategies,
        :class:`~shapebench.descriptors.triplet_cnn.triplets.TripletConfig`).
    batch_triplets : int
        Triplets per step (all from one shape pair).
    n_contrastive : int or None
        Ground-truth vertices per contrastive step (``None``: all of them).
    tau : float
        Contrastive temperature.
    lr, weight_decay : Adam settings (cosine decay over the budget).
    max_steps, max_minutes : training budget (whichever ends first).
    eval_every : int
        Steps between validations; the best checkpoint by ``select_by`` is kept.
    n_val_shapes : int
        Validation shapes used for the hit rates (all ordered pairs among them).
    val_fraction : float
        Held out of ``shapes`` when ``fit`` gets no ``val_shapes``.
    random_rotations : bool
        Rotate the xyz input at random during training.
    rotation_axis : {None, "x", "y", "z"}
        ``None``: the random rotations are uniform over 3-D rotations; an axis: about that
        coordinate axis only, for a dataset whose shapes share an up direction but not a
        heading (SMAL_r: +y up, as ULRSSM's SMAL recipe assumes). Enters the fit's training
        state key only when set (fits begun before it existed resume).
    rotation_degrees : float or None
        With ``rotation_axis``: the angle about it is uniform in ``[-rotation_degrees,
        rotation_degrees]`` instead of the full circle (shapes that share a heading
        roughly; ULRSSM's SMAL recipe: 90 about y).
    scale_jitter : float or None
        Each training step scales each coordinate axis of the xyz input by a factor
        uniform in ``[1 - scale_jitter, 1 + scale_jitter]`` (ULRSSM: 0.1).
    noise_std : float or None
        Gaussian noise of this standard deviation (unit-area coordinates, clipped at 5
        standard deviations) added to each vertex of the xyz input at each training step
        (ULRSSM: 0.01). The three augmentations are of the xyz input only, and enter the
        training state key only when set.
    n_stretched : int
        Stretched copies of every training shape added to the training set (0: none).
        Each copy scales the shape by ``exp(u)`` along each of three random orthogonal
        axes, ``u`` uniform in ``[-stretch, stretch]`` (seeded by ``seed``), and keeps the
        original's ground truth. Its eigenvalues, and so its WKS, shift as those of a body
        of other proportions do: an augmentation for transfer to other bodies than the
        training ones (docs/diffusionnet.md gives the measured effect).
    stretch : float
        Largest log-scale factor of the stretched copies.
    select_by : {"val_cmc", "val_top50", "val_geo_error"}
        Checkpoint criterion (:func:`~shapebench.descriptors.diffusionnet.training.validation_score`):
        the mean of the validation hit rates at ranks 1, 10 and 50 (default), top-50
        alone (the criterion of descriptor version 1, which saturates on FAUST_r), or the
        geodesic error of the validation maps (:mod:`shapebench.descriptors.learning.validation`).
    stop : {"budget", "converged"}
        ``"budget"``: train for ``max_steps`` / ``max_minutes``, the learning rate on a
        cosine over that budget. ``"converged"``: a constant learning rate, lowered x0.1 at
        each of two plateaus of the validation geodesic error, and the run ends at the third
        (:mod:`shapebench.descriptors.learning.convergence`: under 0.5 % change over the
        last 20 % of the steps); ``max_steps`` and ``max_minutes`` are then ceilings, and a
        fit stopped by one is recorded as not converged. ``max_minutes`` then counts CPU
        minutes (the wall minutes of a quiet machine at one thread), so load never ends it.
    n_val_points : int
        Template points per validation pair for the geodesic error.
    seed : int
    device : str
        ``"auto"`` (CUDA when available), ``"cpu"``, ``"cuda"``.
    amp : {"auto", "off", "bf16"}
        bf16 autocast for training; ``"auto"``: only where a one-time probe on this
        machine finds it faster and within 3% (recorded in ``fit_metadata_``).
        Descriptors are computed in float32.
    num_threads : int or None
        torch threads (``None``: torch's default).
    progress : bool
        tqdm bars for each phase of ``fit``.
    """

    info = DescriptorInfo(
        name="diffusionnet", version="2", learned=True, kind="learned",
        invariances=("rigid",), requires=("torch", "safetensors"),
        citation="N. Sharp, S. Attaiki, K. Crane, M. Ovsjanikov. DiffusionNet: "
                 "discretization agnostic learning on surfaces. ACM TOG 41(3), 2022. Triplet "
                 "loss: D. Chen, Y. Wang, H. Qin. Jointly learning shape descriptors and their "
                 "correspondence via deep triplet CNNs. CAGD 2018.",
        summary="DiffusionNet (learned diffusion + gradient features) trained for "
                "correspondence (contrastive or the triplet loss of Chen et al.)",
    )
    checkpoint_class = "DiffusionNetDescriptor"
    checkpoint_format = CHECKPOINT_FORMAT
    kept_on_load = RUNTIME_PARAMS + ("amp",)
    runtime_params = RUNTIME_PARAMS
    keyed_when_set = KEYED_WHEN_SET

    def __init__(self, input_features: str = "wks", n_wks: int = 100, k_eig: int = 128,
                 width: int = 128, n_blocks: int = 4, out_dim: int = 128, dropout: float = 0.0,
                 loss: str = "contrastive", n_triplets: int = 60_000,
                 across_fraction: float = 0.5, n_feature_points: int = 2000,
                 across_negatives: str = "ring", batch_triplets: int = 4096,
                 n_contrastive: int | None = 2048, tau: float = 0.07, lr: float = 1e-3,
                 weight_decay: float = 0.0, max_steps: int = 4000, max_minutes: float = 25.0,
                 eval_every: int = 200, n_val_shapes: int = 4, val_fraction: float = 0.15,
                 random_rotations: bool = True, rotation_axis: str | None = None,
                 rotation_degrees: float | None = None, scale_jitter: float | None = None,
                 noise_std: float | None = None, n_stretched: int = 0, stretch: float = 0.25,
                 select_by: str = "val_cmc", stop: str = "budget", n_val_points: int = 500,
                 seed: int = 0,
                 device: str = "auto",
                 amp: str = "auto", num_threads: int | None = None, progress: bool = True
                 ) -> None:
        self._store_params(locals())  # __init__ only stores its parameters

    @classmethod
    def conformance_params(cls) -> dict[str, Any]:
        """A small network and a short training (seconds) for the conformance suite."""
        return {"width": 32, "n_blocks": 2, "out_dim": 16, "k_eig": 48, "n_wks": 32,
                "max_steps": 30, "eval_every": 15, "n_contrastive": 256, "progress": False,
                "device": "cpu", "amp": "off"}

    # -- per-shape inputs ------------------------------------------------------------------
    def _operators(self, shape: Shape, cache: Cache | str | None | bool = None):
        from shapebench.descriptors.diffusionnet.operators import shape_operators

        return shape_operators(shape, k=int(self.k_eig), cache=cache)

    def _raw_features(self, ops) -> np.ndarray:
        """Input features before standardisation, ``(n, in_dim) float64``."""
        if self.input_features == "xyz":
            return ops.vertices
        if self.input_features != "wks":
            raise ValueError(f"input_features must be one of {INPUTS}, got "
                             f"{self.input_features!r}")
        from shapebench.descriptors.spectral import _aubry_energies, wave_kernel_signature

        energies, sigma = _aubry_energies(ops.evals, int(self.n_wks))  # unit area already
        return np.asarray(wave_kernel_signature(ops.evals, ops.evecs ** 2, energies, sigma),
                          dtype=np.float64)

    def _features(self, ops) -> np.ndarray:
        raw = self._raw_features(ops)
        if self.input_features == "xyz":
            return raw.astype(np.float32)
        return ((raw - self.input_shift_) / self.input_scale_).astype(np.float32)

    # -- fitting ---------------------------------------------------------------------------
    # -- the fit template's hooks (LearnedDescriptor.fit) ---------------------------------
    # Phases (each with a progress bar): operators (eigenpairs, gradients) and input
    # features of every shape; triplets (loss="triplet"); training with periodic validation.
    def _check_fit_params(self) -> None:
        from shapebench.descriptors.diffusionnet.training import (
            STOPS,
            check_augmentation,
            check_select_by,
        )

        if self.input_features not in INPUTS:
            raise ValueError(f"input_features must be one of {INPUTS}, got "
                             f"{self.input_features!r}")
        check_select_by(self.select_by)  # before the operators are built
        if self.input_features != "xyz":
            given = [name for name in AUGMENTATIONS if getattr(self, name) is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: augmentations of the xyz input, but "
                                 f"input_features is {self.input_features!r}")
        check_augmentation(self.rotation_axis, self.rotation_degrees, self.scale_jitter or 0.0,
                           self.noise_std or 0.0)
        if self.stop not in STOPS:
            raise ValueError(f"stop must be one of {STOPS}, got {self.stop!r}")

    def _fit_data(self, shapes, correspondences, val_shapes, val_correspondences) -> FitData:
        """Without ``val_shapes``, ``val_fraction`` of the shapes (at least 2, from 4 shapes
        on) is held out, drawn with ``seed``; at most ``n_val_shapes`` validate."""
        if correspondences is None:
            raise ValueError("diffusionnet.fit needs ground-truth correspondences "
                             "(template_to_vertex per shape)")
        correspondences = list(correspondences)
        if val_shapes is None:
            rng = np.random.default_rng(self.seed)
            n_val = max(2, int(round(self.val_fraction * len(shapes)))) if len(shapes) >= 4 else 0
            order = rng.permutation(len(shapes))
            val_ids, train_ids = sorted(order[:n_val]), sorted(order[n_val:])
            val_shapes = [shapes[i] for i in val_ids]
            val_correspondences = [correspondences[i] for i in val_ids]
            shapes = [shapes[i] for i in train_ids]
            correspondences = [correspondences[i] for i in train_ids]
        val_shapes = list(val_shapes)[: int(self.n_val_shapes)]
        val_correspondences = (None if val_correspondences is None
                               else list(val_correspondences)[: len(val_shapes)])
        if len(shapes) < 2:
            raise ValueError("diffusionnet.fit needs at least two training shapes")
        return FitData(shapes, correspondences, val_shapes, val_correspondences)

    def _prepare(self, data: FitData, cache, timings: dict[str, float]) -> _FitInputs:
        from shapebench.descriptors.learning.device import select_device
        from shapebench.geometry.bars import bar

        device = select_device(self.device)
        copies = stretched_copies(data.shapes, int(self.n_stretched), float(self.stretch),
                                  int(self.seed))
        shapes = data.shapes + copies
        correspondences = data.correspondences + [c for c in data.correspondences
                                                  for _ in range(int(self.n_stretched))]
        t = time.perf_counter()
        ops = [self._operators(s, cache) for s in bar(shapes, desc="diffusionnet operators",
                                                      enabled=self.progress, leave=False)]
        val_ops = [self._operators(s, cache) for s in data.val_shapes]
        if self.input_features == "wks":
            raw = np.concatenate([self._raw_features(o) for o in ops])
            self.input_shift_ = raw.mean(axis=0)
            self.input_scale_ = np.maximum(raw.std(axis=0), 1e-12)
        else:
            self.input_shift_ = np.zeros(3)
            self.input_scale_ = np.ones(3)
        train_items = [self._prepared_from(o, c, device)
                       for o, c in zip(ops, correspondences, strict=True)]
        val_corr = data.val_correspondences or [None] * len(val_ops)
        val_items = [self._prepared_from(o, c, device)
                     for o, c in zip(val_ops, val_corr, strict=True)]
        timings["operators_s"] = time.perf_counter() - t
        groups = vertices = triplet_info = None
        t = time.perf_counter()
        if self.loss == "triplet":
            groups, vertices, triplet_info = self._triplets(shapes, correspondences)
        timings["triplets_s"] = time.perf_counter() - t
        return _FitInputs(data, device, train_items, val_items, groups, vertices, triplet_info,
                          n_copies=len(copies), solver=ops[0].solver)

    def _build_model(self, prepared: _FitInputs):
        from shapebench.descriptors.diffusionnet.network import DiffusionNet

        in_dim = int(prepared.train_items[0].features.shape[1])
        return DiffusionNet(in_dim, int(self.out_dim), int(self.width), int(self.n_blocks),
                            float(self.dropout), l2_normalize=self.loss == "contrastive")

    def _train(self, model, prepared: _FitInputs, checkpoint, timings: dict[str, float]):
        """The amp probe, the validation geodesics, then :func:`train_diffusionnet` (the
        loss: :class:`~shapebench.descriptors.diffusionnet.training.DiffusionNetTask`)."""
        from shapebench.descriptors.diffusionnet.training import FitConfig, train_diffusionnet
        from shapebench.descriptors.kernels import autocast_probe
        from shapebench.descriptors.learning.device import training_amp

        device, first, data = prepared.device, prepared.train_items[0], prepared.data

        def probe() -> dict[str, Any]:
            verdict = autocast_probe(
                f"diffusionnet_{self.input_features}_w{self.width}_b{self.n_blocks}"
                f"_n{first.tensors.n_vertices}", _ProbeModule(model, first),
                (first.features,), device=str(device))
            model.zero_grad(set_to_none=True)
            return verdict

        amp, prepared.probe_verdict = training_amp(self.amp, device, probe)
        if self.stop == "converged" or self.select_by == "val_geo_error":
            from shapebench.descriptors.learning.validation import GeodesicValidation

            if not data.val_correspondences or any(c is None for c in data.val_correspondences):
                raise ValueError("stop='converged' and select_by='val_geo_error' need "
                                 "validation shapes with ground truth")
            t = time.perf_counter()
            prepared.geodesic = GeodesicValidation(data.val_shapes, data.val_correspondences,
                                                   n_points=int(self.n_val_points),
                                                   seed=int(self.seed))
            timings["val_geodesics_s"] = time.perf_counter() - t
        prepared.config = FitConfig(
            loss=self.loss, lr=float(self.lr), weight_decay=float(self.weight_decay),
            max_steps=int(self.max_steps), max_minutes=float(self.max_minutes),
            batch_triplets=int(self.batch_triplets), alpha=0.5,
            n_contrastive=None if self.n_contrastive is None else int(self.n_contrastive),
            tau=float(self.tau), eval_every=int(self.eval_every), seed=int(self.seed), amp=amp,
            random_rotations=bool(self.random_rotations and self.input_features == "xyz"),
            rotation_axis=self.rotation_axis,
            rotation_degrees=None if self.rotation_degrees is None else float(self.rotation_degrees),
            scale_jitter=float(self.scale_jitter or 0.0), noise_std=float(self.noise_std or 0.0),
            progress=bool(self.progress),
            select_by=str(self.select_by), stop=str(self.stop))
        t = time.perf_counter()
        result = train_diffusionnet(model, prepared.train_items, prepared.val_items,
                                    prepared.config, prepared.groups, prepared.vertices, device,
                                    checkpoint=checkpoint, geodesic=prepared.geodesic)
        timings["train_s"] = time.perf_counter() - t
        if result.cuda_ms is not None:  # GPU time of the steps (CUDA events)
            timings["train_step_cuda_ms"] = result.cuda_ms
        return result

    def _set_fitted(self, model, prepared: _FitInputs, result, timings: dict[str, float],
                    cache) -> None:
        import torch

        from shapebench.descriptors.learning.device import device_name

        geodesic, device = prepared.geodesic, prepared.device
        self.model_ = model.eval()
        self.history_ = result.history
        self.train_info_ = {
            "best": result.best, "steps": result.steps, "stopped_by": result.stopped_by,
            "resumed_from_step": result.resumed_from_step,
            "converged": result.converged, "final_change": result.final_change,
            "train_wall_s": result.elapsed_s, "train_cpu_s": result.cpu_s,  # across resumes
            "lr_decay_steps": result.lr_decay_steps,
            "val_geodesic_solver": geodesic.solver_ if geodesic is not None else None,
            "timings": timings, "n_train_shapes": len(prepared.data.shapes),
            "n_stretched_copies": prepared.n_copies,
            "n_val_shapes": len(prepared.data.val_shapes),
            "train_config": prepared.config.to_dict(), "triplets": prepared.triplet_info,
            "device": str(device), "device_name": device_name(device),
            "torch_threads": torch.get_num_threads(),
            "kernels": {"amp": prepared.config.amp, "amp_probe": prepared.probe_verdict},
            "eigensolver": prepared.solver,
        }
        self.train_info_ = jsonable(self.train_info_)  # JSON-friendly (numpy scalars in counts)
        self.fit_metadata_ = dict(self.train_info_, seed=int(self.seed))

    def _prepared_from(self, ops, corr, device):
        import torch

        from shapebench.descriptors.diffusionnet.network import ShapeTensors
        from shapebench.descriptors.diffusionnet.training import Prepared

        return Prepared(tensors=ShapeTensors.from_operators(ops, device),
                        features=torch.from_numpy(self._features(ops)).to(device),
                        template_to_vertex=None if corr is None else np.asarray(corr))

    def _triplets(self, shapes, correspondences):
        """Both strategies of the paper, grouped by (anchor shape, positive shape)."""
        from shapebench.descriptors.triplet_cnn.triplets import TripletConfig, sample_triplets

        config = TripletConfig(n_triplets=int(self.n_triplets),
                               across_fraction=float(self.across_fraction),
                               n_feature_points=int(self.n_feature_points),
                               across_negatives=self.across_negatives)
        triplets = sample_triplets(shapes, correspondences, config, seed=int(self.seed),
                                   progress=bool(self.progress))
        if len(triplets) == 0:
            raise ValueError("no triplets could be sampled from the training shapes")
        if np.any(triplets.shape[:, 1] != triplets.shape[:, 2]):
            raise ValueError("triplets with positive and negative on different shapes")
        keys = triplets.shape[:, 0].astype(np.int64) * len(shapes) + triplets.shape[:, 1]
        groups = {}
        for key in np.unique(keys):
            groups[(int(key // len(shapes)), int(key % len(shapes)))] = np.flatnonzero(keys == key)
        return groups, triplets.vertex.astype(np.int64), triplets.info

    # -- computing -------------------------------------------------------------------------
    def _compute_timed(self, shape: Shape, cache: Cache | str | None | bool = None
                       ) -> tuple[np.ndarray, dict[str, float]]:
        import torch

        from shapebench.descriptors.diffusionnet.training import forward
        from shapebench.descriptors.learning.device import select_device

        device = select_device(self.device)
        t0 = time.perf_counter()
        ops = self._operators(shape, cache)
        t1 = time.perf_counter()
        item = self._prepared_from(ops, None, device)
        t2 = time.perf_counter()
        self.model_.to(device).eval()
        with torch.no_grad():
            out = forward(self.model_, item).cpu().numpy().astype(np.float32)
        self.model_.to("cpu")
        t3 = time.perf_counter()
        return out, {"operators_s": t1 - t0, "features_s": t2 - t1, "network_s": t3 - t2,
                     "total_s": t3 - t0, "n_vertices": shape.n_vertices, "device": str(device)}

    # -- state -----------------------------------------------------------------------------
    def _state_arrays(self) -> dict[str, np.ndarray]:
        return {"input_shift": np.asarray(self.input_shift_, dtype=np.float64),
                "input_scale": np.asarray(self.input_scale_, dtype=np.float64)}

    def _architecture(self) -> dict[str, Any]:
        return {"in_dim": int(self.model_.first.in_features),
                "out_dim": int(self.model_.last.out_features),
                "width": int(self.model_.first.out_features),
                "n_blocks": len(self.model_.blocks),
                "l2_normalize": bool(self.model_.l2_normalize)}

    def _weights_extra(self) -> Any:
        return self._architecture()

    def cache_params(self) -> dict[str, Any]:
        """The output depends on the inputs, the eigenpairs and the weights only."""
        return {"input_features": self.input_features, "n_wks": int(self.n_wks),
                "k_eig": int(self.k_eig), "version": self.info.version,
                "class": f"{type(self).__module__}:{type(self).__qualname__}",
                "weights": self.weights_hash()}

    def _file_metadata(self) -> dict[str, Any]:
        return {"params": self.get_params(), "architecture": self._architecture(),
                "history": jsonable(self.history_), "train_info": jsonable(self.train_info_)}

    def _fitted_from_file(self, state, arrays, meta, params) -> dict[str, Any]:
        from shapebench.descriptors.diffusionnet.network import DiffusionNet

        arch = meta["architecture"]
        model = DiffusionNet(arch["in_dim"], arch["out_dim"], arch["width"], arch["n_blocks"],
                             float(params.get("dropout", 0.0)), arch["l2_normalize"])
        model.load_state_dict(state)
        return {"model_": model.eval(),
                "input_shift_": np.asarray(arrays["input_shift"], dtype=np.float64),
                "input_scale_": np.asarray(arrays["input_scale"], dtype=np.float64)}


class _ProbeModule:
    """``module(features)`` -> descriptors of one fixed shape (for the bf16 probe)."""

    def __init__(self, model, item) -> None:
        self.model, self.item = model, item

    def to(self, device):
        return self

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.model.zero_grad(set_to_none=set_to_none)

    def __call__(self, features):
        return self.model(features, self.item.tensors)
