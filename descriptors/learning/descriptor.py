"""What every learned descriptor does the same way with its fitted state.

:class:`LearnedDescriptor` is a :class:`~shapebench.descriptors.base.Descriptor` whose
fitted state is a torch module ``model_`` plus arrays, saved as one ``.safetensors``
file (:mod:`shapebench.descriptors.learning.model_file`). It gives the descriptor
``weights_hash`` (the descriptor cache's key to the learned state), ``save``, ``load``
and ``time_compute``; the descriptor says what its arrays are, what else the file and
the hash hold, how a network is rebuilt from a file, and how it computes a shape's
descriptors stage by stage. Importing this module does not import torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shapebench.descriptors.base import Descriptor, FitRecord
from shapebench.geometry.cache import Cache
from shapebench.geometry.shape import Shape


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
