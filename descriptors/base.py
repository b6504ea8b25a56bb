"""The one interface every descriptor implements, hand-crafted or learned.

Modelled on scikit-learn's estimator contract:

- ``__init__`` only stores its keyword parameters (no computation, no validation
  beyond what is free), each as an attribute of the same name;
- ``fit(shapes, correspondences=None) -> self`` learns state (a no-op for hand-crafted
  descriptors); learned state lives in attributes ending in ``_``;
- ``compute(shape) -> (n_vertices, d) float32``;
- ``get_params()`` / ``set_params(**p)`` read and write the constructor parameters.

Class attributes carry the metadata (:class:`DescriptorInfo`). Learned descriptors
also implement ``save(path)`` and ``load(path) -> self`` (parameters and learned state;
``make_descriptor(name).load(path)`` restores one) and :meth:`weights_hash`, which
enters their cache key.

``correspondences`` passed to ``fit`` follow the datasets' convention: one
``(n_template,) int64`` array per shape, ``template_to_vertex``, with ``-1`` where a
template point has no vertex; for shapes A and B the ground-truth pairs are
``A[k] <-> B[k]`` for every ``k`` present in both.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from shapebench.core.plugins import Info, Parametrized
from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class DescriptorInfo(Info):
    """Metadata of a descriptor class: the shared :class:`~shapebench.core.plugins.Info` (name,
    version, citation, summary, requires) and what a descriptor adds."""

    learned: bool = False
    kind: str = "spectral"  # "spectral", "extrinsic", "learned", "baseline", ...
    invariances: tuple[str, ...] = ()  # e.g. ("rigid", "isometry", "scale")
    extra: dict = field(default_factory=dict)


class NotFittedError(RuntimeError):
    """``compute`` was called on a learned descriptor before ``fit`` or ``load``."""


def check_magnitude(x: np.ndarray, name: str) -> None:
    """Refuse values so large that squared distances between descriptors overflow float32.

    Squared Euclidean distances of ``(n, d)`` rows reach ``4 d max|x|^2``; above
    ``float32`` max (3.4e38) they become ``inf`` and every match ties, silently. The bound
    is therefore ``sqrt(3.4e38 / (4 d))`` (about 9e18 for ``d = 1``).
    """
    if x.size == 0:
        return
    finite = np.isfinite(x)
    peak = float(np.abs(x[finite]).max()) if finite.any() else 0.0
    bound = float(np.sqrt(np.finfo(np.float32).max / (4.0 * x.shape[1])))
    if peak > bound:
        raise ValueError(f"{name} returned values up to {peak:.3g}: squared distances between "
                         f"such {x.shape[1]}-dimensional descriptors overflow float32 (values "
                         f"must stay below {bound:.3g}); rescale the descriptor")


@dataclass(frozen=True)
class FitRecord:
    """What a fit declares about itself, read by the runner into ``fit.json``.

    Attributes
    ----------
    history : list of dict or None
        The training curves, one row per validation (``step``, ``train_loss``, ``val_*``).
    metadata : dict or None
        JSON-able facts of the fit (steps, why it stopped, whether it converged, timings,
        device, kernels).
    """

    history: list[dict[str, Any]] | None = None
    metadata: dict[str, Any] | None = None


class Descriptor(Parametrized):
    """Base class: subclass it, set :attr:`info`, implement :meth:`_compute`.

    Subclasses declare every parameter as a keyword argument of ``__init__`` and store
    it unchanged under the same attribute name (this is what :meth:`get_params` reads).
    """

    info: ClassVar[DescriptorInfo] = DescriptorInfo(name="base")

    @classmethod
    def conformance_params(cls) -> dict[str, Any]:
        """Constructor parameters that keep the conformance suite fast (``shapebench.kinds.testing``).

        Learned descriptors override it (the built-ins' conformance tests require it),
        returning a small training budget (few epochs, few samples), or ``{}`` when the
        defaults are already cheap.
        """
        return {}

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"

    # -- learning -----------------------------------------------------------------
    #: Whether :meth:`fit` takes held-out validation shapes (``val_shapes``,
    #: ``val_correspondences``): the runner passes the dataset's validation split then.
    fit_takes_validation: ClassVar[bool] = False

    def fit(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None = None,
            **fit_params: Any) -> Descriptor:
        """Learn from training shapes; hand-crafted descriptors return ``self`` unchanged."""
        return self

    def fit_record(self) -> FitRecord:
        """What the runner keeps of the last :meth:`fit` beside the model (``fit.json``):
        none for a descriptor that records nothing; learned ones return their curves and
        metadata."""
        return FitRecord()

    @property
    def is_fitted(self) -> bool:
        """True for hand-crafted descriptors, and for learned ones after fit/load."""
        if not self.info.learned:
            return True
        return any(name.endswith("_") and not name.startswith("_") for name in vars(self))

    def weights_hash(self) -> str | None:
        """A hash of the learned state (``None`` for hand-crafted descriptors)."""
        return None

    # -- persistence (learned descriptors) ----------------------------------------
    def save(self, path: str | Path) -> Path | None:
        """Write the parameters and learned state to ``path`` (learned descriptors only).

        Returns the file actually written (it may add a suffix such as ``.npz``).
        """
        raise NotImplementedError(f"{type(self).__name__} has no learned state to save")

    def load(self, path: str | Path) -> Descriptor:
        """Read a file written by :meth:`save` into this instance and return it.

        The parameters stored in the file replace this instance's, so
        ``make_descriptor(name).load(path)`` restores a saved descriptor.
        """
        raise NotImplementedError(f"{type(self).__name__} has no learned state to load")

    # -- computing ----------------------------------------------------------------
    def compute(self, shape: Shape) -> np.ndarray:
        """Per-vertex descriptor of ``shape``, ``(n_vertices, d) float32``."""
        if not self.is_fitted:
            raise NotFittedError(f"{type(self).__name__} is learned: call fit() or load() first")
        out = np.asarray(self._compute(shape), dtype=np.float32)
        if out.ndim != 2 or out.shape[0] != shape.n_vertices:
            raise ValueError(f"{type(self).__name__} returned shape {out.shape}, expected "
                             f"({shape.n_vertices}, d)")
        check_magnitude(out, type(self).__name__)
        return out

    def _compute(self, shape: Shape) -> np.ndarray:
        raise NotImplementedError

    def cache_params(self) -> dict[str, Any]:
        """What the cached output depends on besides the shape."""
        params = {"params": self.get_params(), "version": self.info.version,
                  "class": f"{type(self).__module__}:{type(self).__qualname__}"}
        weights = self.weights_hash()
        if weights is not None:
            params["weights"] = weights
        return params

    def compute_cached(self, shape: Shape, cache: Cache | str | None | bool = None) -> np.ndarray:
        """:meth:`compute`, served from the disk cache by shape hash + parameters."""
        store = resolve_cache(cache)
        arrays = store.get_or_compute(
            f"descriptor/{self.info.name}", shape.hash, self.cache_params(), self.info.version,
            lambda: {"descriptor": self.compute(shape)},
            required={"descriptor": ((shape.n_vertices, None), "f")})
        return np.asarray(arrays["descriptor"], dtype=np.float32)
