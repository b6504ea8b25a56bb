"""Periodic training checkpoints, so that a killed fit resumes where it stopped.

A learned descriptor's training loop saves its whole state at every validation: the
weights, the optimiser's buffers, the best checkpoint so far, the random generators
(numpy and torch), the step counters, the curves and the training time already spent.
A later ``fit`` with the same parameters on the same data (the same shapes, ground truth
and validation shapes) finds that state and goes on from it, instead of starting at step
0; with a step budget (no wall-clock limit) the resumed run ends with exactly the weights
of an uninterrupted one (tested). ``max_minutes`` is a budget for the training as a
whole, across resumes.

Where: an entry of the disk cache (:class:`shapebench.geometry.cache.Cache`, kind
``training_state/<descriptor>``), keyed by a hash of the training data and the fit's
parameters; written atomically like every cache entry (``.npz`` arrays plus JSON, no
pickle). The entry is deleted when the fit completes. With the cache disabled
(``SHAPEBENCH_CACHE=off`` or ``cache=False``) nothing is saved and a killed fit starts
over.

What the state holds besides the weights, the optimiser and the generators is the loop's
(:func:`shapebench.descriptors.learning.loop.train_loop`: counters, curves, best row) and
the descriptor's own (``task`` in the metadata, extra arrays such as an epoch's shuffled
order).

This module imports torch inside its functions only.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from shapebench.geometry.cache import Cache, make_key, resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

#: 2: the one loop's state (``learning.loop``); states of version 1 are not resumed.
VERSION = 2


def training_data_hash(shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None,
                       val_shapes: Sequence[Shape] = (),
                       val_correspondences: Sequence[np.ndarray] | None = None) -> str:
    """SHA-1 of what a fit trains on: shape hashes and ground truth, in order."""
    digest = hashlib.sha1()
    for role, group, corr in (("train", shapes, correspondences),
                              ("val", val_shapes, val_correspondences)):
        digest.update(role.encode())
        for i, shape in enumerate(group):
            digest.update(shape.hash.encode())
            if corr is not None and corr[i] is not None:
                digest.update(np.ascontiguousarray(corr[i], dtype=np.int64).tobytes())
    return digest.hexdigest()


def expected_steps(max_steps: int, max_minutes: float | None, step: int, elapsed_s: float) -> int:
    """The step a training will stop at, as far as can be told now: ``max_steps``, or
    fewer when the pace so far (``step`` in ``elapsed_s``) meets ``max_minutes`` first.
    The total of the training progress bars, so that their estimates are the real ones."""
    if step <= 0 or elapsed_s <= 0 or not max_minutes:
        return int(max_steps)
    return int(max(step, min(max_steps, step * 60.0 * max_minutes / elapsed_s)))


def _tensor_arrays(prefix: str, state: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {f"{prefix}{name}": value.detach().cpu().contiguous().numpy()
            for name, value in state.items()}


def _optimizer_arrays(optimizer) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """An optimiser's ``state_dict`` as arrays (its tensors) plus JSON (the rest)."""
    import torch

    state = optimizer.state_dict()
    arrays: dict[str, np.ndarray] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                arrays[f"optim.{index}.{key}"] = value.detach().cpu().contiguous().numpy()
            else:
                scalars.setdefault(str(index), {})[key] = value
    return arrays, {"param_groups": state["param_groups"], "scalars": scalars}


def _optimizer_state(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> dict:
    import torch

    state: dict[int, dict[str, Any]] = {}
    for name, value in arrays.items():
        if name.startswith("optim."):
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = torch.from_numpy(np.array(value))
    for index, entry in meta["scalars"].items():
        state.setdefault(int(index), {}).update(entry)
    return {"state": state, "param_groups": meta["param_groups"]}


class TrainingCheckpoint:
    """The saved training state of one fit (see the module docstring).

    Parameters
    ----------
    cache : Cache, path, bool or None
        Where the state lives (``None``: the default cache; ``False``: nowhere).
    descriptor : str
        The descriptor's registered name (the cache namespace).
    data_hash : str
        :func:`training_data_hash` of the fit's data.
    params : mapping
        Everything the training depends on besides the data (the descriptor's
        parameters without runtime settings such as ``progress``).
    """

    def __init__(self, cache: Cache | str | None | bool, descriptor: str, data_hash: str,
                 params: Mapping[str, Any]) -> None:
        self.cache = resolve_cache(cache)
        self.kind = f"training_state/{descriptor}"
        self.key = make_key(self.kind, data_hash, dict(params), VERSION)

    @property
    def enabled(self) -> bool:
        return self.cache.enabled

    def save(self, *, model, optimizer, best_state: Mapping[str, Any], rng: np.random.Generator,
             meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray] | None = None) -> None:
        """Write the state now (atomically; a failure to write is logged, not raised)."""
        import torch

        if not self.enabled:
            return
        optim_arrays, optim_meta = _optimizer_arrays(optimizer)
        payload = {**_tensor_arrays("model.", model.state_dict()),
                   **_tensor_arrays("best.", best_state), **optim_arrays,
                   "torch_rng": torch.get_rng_state().numpy(), **dict(arrays or {})}
        info = {"optimizer": optim_meta, "numpy_rng": rng.bit_generator.state, **dict(meta)}
        try:
            self.cache.store(self.key, payload, {"kind": self.kind, "state": info})
        except OSError as exc:
            logger.warning("could not save the training state (%s); training goes on", exc)

    def load(self) -> dict[str, Any] | None:
        """The saved state, or ``None``: ``{"meta", "arrays"}`` for :meth:`restore`."""
        hit = self.cache.load(self.key) if self.enabled else None
        if hit is None:
            return None
        arrays, meta = hit
        if "state" not in meta or "torch_rng" not in arrays:
            logger.warning("training state %s is incomplete: starting over", self.key)
            return None
        return {"meta": meta["state"], "arrays": arrays}

    @staticmethod
    def restore(saved: Mapping[str, Any], *, model, optimizer, rng: np.random.Generator
                ) -> dict[str, Any]:
        """Put a :meth:`load`-ed state back into ``model``, ``optimizer`` and ``rng``.

        Returns the best state (a state dict) saved with it; the caller reads its own
        counters from ``saved["meta"]`` and ``saved["arrays"]``.
        """
        import torch

        arrays, meta = saved["arrays"], saved["meta"]

        def tensors(prefix: str) -> dict[str, Any]:
            return {name[len(prefix):]: torch.from_numpy(np.array(value))
                    for name, value in arrays.items() if name.startswith(prefix)}

        model.load_state_dict(tensors("model."))
        optimizer.load_state_dict(_optimizer_state(arrays, meta["optimizer"]))
        rng.bit_generator.state = meta["numpy_rng"]
        torch.set_rng_state(torch.from_numpy(np.array(arrays["torch_rng"])))
        return tensors("best.")

    def clear(self) -> None:
        """Delete the state (the fit finished)."""
        if self.enabled:
            try:
                self.cache.path_for(self.key).unlink(missing_ok=True)
            except OSError as exc:
                logger.warning("could not delete the training state %s (%s)", self.key, exc)
