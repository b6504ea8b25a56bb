"""What every learned descriptor does the same way with its fitted state.

:class:`LearnedDescriptor` is a :class:`~shapebench.descriptors.base.Descriptor` whose
fitted state is a torch module ``model_`` plus arrays, saved as one ``.safetensors``
file (:mod:`shapebench.descriptors.learning.model_file`). It gives the descriptor
``weights_hash`` (the descriptor cache's key to the learned state), ``save``, ``load``
and ``time_compute``; the descriptor says what its arrays are, what else the file and
the hash hold, how a network is rebuilt from a file, and how it computes a shape's
descriptors stage by stage.

``fit`` is one template for every learned descriptor (:meth:`LearnedDescriptor.fit`):
threads, the training / validation split (hook :meth:`~LearnedDescriptor._fit_data`), the
data (:meth:`~LearnedDescriptor._prepare`), the seeded model
(:meth:`~LearnedDescriptor._build_model`), the resumable training state keyed by the
data and the parameters, the training, whose loss is the descriptor's training task's
(:meth:`~LearnedDescriptor._train`), and the fitted state with its declared record
(:meth:`~LearnedDescriptor._set_fitted`, read back by :meth:`fit_record`). Importing this
module does not import torch.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.descriptors.base import Descriptor, FitRecord
from shapebench.geometry.cache import Cache
from shapebench.geometry.shape import Shape


@dataclass
class FitData:
    """The shapes a fit trains and validates on (after the split), as the training state's
    key hashes them."""

    shapes: list[Shape]
    correspondences: list[np.ndarray] | None
    val_shapes: list[Shape]
    val_correspondences: list[np.ndarray] | None


class LearnedDescriptor(Descriptor):
    """Base of the learned descriptors: override the four ``_`` methods below and set
    :attr:`checkpoint_class`, :attr:`checkpoint_format` and :attr:`kept_on_load`.

    After ``fit`` or ``load`` an instance has ``model_`` (the network), ``history_``
    (the training curves) and ``train_info_`` (what the fit recorded).
    """

    #: The class name a file records and ``load`` requires (subclasses keep their base's).
    checkpoint_class: str = ""
    #: Version of the file layout; a file of another format is refused.
    checkpoint_format: int = 1
    #: Parameters of where and how the model runs (device, threads...): ``load`` keeps the
    #: loading instance's.
    kept_on_load: tuple[str, ...] = ()
    #: Every learned descriptor validates on held-out shapes during its fit.
    fit_takes_validation = True
    #: Parameters of where and how a fit runs, not of what it learns: left out of the
    #: training state's key (a killed fit may resume with other threads or bars).
    runtime_params: tuple[str, ...] = ("device", "num_threads", "progress")
    #: Parameters added after fits were under way: in the key only when not ``None``.
    keyed_when_set: tuple[str, ...] = ()

    # -- the fit template ------------------------------------------------------------------
    def fit(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None = None,
            val_shapes: Sequence[Shape] | None = None,
            val_correspondences: Sequence[np.ndarray] | None = None,
            cache: Cache | str | None | bool = None, **fit_params: Any) -> LearnedDescriptor:
        """Train on ``shapes`` with ground truth ``correspondences`` (``template_to_vertex``
        per shape); without ``val_shapes`` the descriptor holds some out
        (:meth:`_fit_data`). Returns ``self``, fitted (``model_``, ``history_``,
        ``train_info_``, ``fit_metadata_``)."""
        import torch

        from shapebench.descriptors.learning.state import (
            TrainingCheckpoint,
            training_data_hash,
        )

        if fit_params:
            raise TypeError(f"unexpected fit parameters {sorted(fit_params)}")
        self._check_fit_params()
        if self.num_threads:
            torch.set_num_threads(int(self.num_threads))
        t_start = time.perf_counter()
        data = self._fit_data(list(shapes), correspondences, val_shapes, val_correspondences)
        timings: dict[str, float] = {}
        prepared = self._prepare(data, cache, timings)
        torch.manual_seed(int(self.seed))
        model = self._build_model(prepared)
        checkpoint = TrainingCheckpoint(
            cache, self.info.name,
            training_data_hash(data.shapes, data.correspondences, data.val_shapes,
                               data.val_correspondences),
            self._state_key_params())
        result = self._train(model, prepared, checkpoint, timings)
        timings["fit_total_s"] = time.perf_counter() - t_start
        self._set_fitted(model, prepared, result, timings, cache)
        return self

    def _state_key_params(self) -> dict[str, Any]:
        """The parameters the training state's key holds (:attr:`runtime_params` left out,
        :attr:`keyed_when_set` only when set)."""
        return {k: v for k, v in self.get_params().items() if k not in self.runtime_params
                and not (k in self.keyed_when_set and v is None)}

    def _check_fit_params(self) -> None:
        """Refuse bad parameters before any work (default: nothing to check)."""

    def _fit_data(self, shapes: list[Shape], correspondences, val_shapes, val_correspondences
                  ) -> FitData:
        """The training and validation shapes: the hold-out rule when no ``val_shapes``."""
        raise NotImplementedError

    def _prepare(self, data: FitData, cache, timings: dict[str, float]) -> Any:
        """What the training reads (operators, features, triplets...), timed in ``timings``."""
        raise NotImplementedError

    def _build_model(self, prepared: Any) -> Any:
        """The untrained network (torch's seed is set to :attr:`seed` just before)."""
        raise NotImplementedError

    def _train(self, model: Any, prepared: Any, checkpoint: Any, timings: dict[str, float]
               ) -> Any:
        """Train ``model`` (the descriptor's training task holds the loss), resuming from
        ``checkpoint``; the loop's result."""
        raise NotImplementedError

    def _set_fitted(self, model: Any, prepared: Any, result: Any, timings: dict[str, float],
                    cache) -> None:
        """Set ``model_``, ``history_``, ``train_info_`` and ``fit_metadata_`` (what
        :meth:`fit_record` declares) and the descriptor's other fitted arrays."""
        raise NotImplementedError

    def fit_record(self) -> FitRecord:
        """The curves (``history_``) and what the fit recorded (``fit_metadata_``)."""
        return FitRecord(history=list(self.history_), metadata=dict(self.fit_metadata_))

    def _state_arrays(self) -> dict[str, np.ndarray]:
        """The fitted arrays besides the weights (saved and hashed with them)."""
        raise NotImplementedError

    def _weights_extra(self) -> Any:
        """The JSON-able part of :meth:`weights_hash` (architecture, recipe...)."""
        raise NotImplementedError

    def _file_metadata(self) -> dict[str, Any]:
        """The descriptor's part of the file's metadata (parameters, curves...)."""
        raise NotImplementedError

    def _fitted_from_file(self, state: dict, arrays: dict[str, np.ndarray],
                          meta: dict[str, Any], params: dict[str, Any]) -> dict[str, Any]:
        """The fitted attributes (``model_`` in eval mode, ...) rebuilt from a file; a
        ``KeyError`` or ``ValueError`` says the file does not fit."""
        raise NotImplementedError

    def _compute_timed(self, shape: Shape, cache: Cache | str | None | bool = None
                       ) -> tuple[np.ndarray, dict[str, Any]]:
        """The descriptors of ``shape`` and the wall (and CUDA-event) times of each stage."""
        raise NotImplementedError

    def _compute(self, shape: Shape) -> np.ndarray:
        return self._compute_timed(shape)[0]

    def time_compute(self, shape: Shape, cache: Cache | str | None | bool = None
                     ) -> dict[str, Any]:
        """Timings of one :meth:`compute`, by stage (``*_s`` wall seconds, ``*_cuda_ms``
        on CUDA), with the vertex count and the device."""
        return self._compute_timed(shape, cache)[1]

    def weights_hash(self) -> str | None:
        if not hasattr(self, "model_"):
            return None
        from shapebench.descriptors.learning.model_file import weights_digest

        return weights_digest(self.model_.state_dict(), self._state_arrays(),
                              self._weights_extra())

    def save(self, path: str | Path) -> Path:
        """Write the fitted model to ``path`` (one ``.safetensors`` file, no pickle)."""
        from shapebench.descriptors.learning.model_file import save_checkpoint

        if not self.is_fitted:
            raise RuntimeError(f"{self.info.name}: nothing to save, call fit() or load() first")
        meta = {"format": self.checkpoint_format, "class": self.checkpoint_class,
                **self._file_metadata()}
        return save_checkpoint(path, self.model_.state_dict(), self._state_arrays(), meta)

    def load(self, path: str | Path) -> LearnedDescriptor:
        """Read a file written by :meth:`save` into this instance; returns ``self``.

        The stored parameters replace this instance's, except :attr:`kept_on_load`.
        """
        from shapebench.descriptors.learning.model_file import read_checkpoint

        label = self.info.name
        state, arrays, meta, params = read_checkpoint(
            path, self.checkpoint_class, self.checkpoint_format, label, self.kept_on_load)
        self.set_params(**{k: v for k, v in params.items() if k in self._param_names()})
        try:
            fitted = self._fitted_from_file(state, arrays, meta, params)
        except KeyError as exc:
            raise ValueError(f"{path}: incomplete {label} checkpoint, {exc} is missing "
                             f"(the file was not written by save(), or was edited)") from None
        except (RuntimeError, TypeError, ValueError) as exc:
            detail = " ".join(str(exc).split())[:300]
            raise ValueError(f"{path}: the checkpoint's weights do not fit the network "
                             f"({detail})") from None
        for name, value in fitted.items():
            setattr(self, name, value)
        self.history_ = meta.get("history", [])
        self.train_info_ = meta.get("train_info", {})
        return self
