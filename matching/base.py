"""The one interface every matcher implements, built-in or plugin.

A matcher turns two shapes (and what it needs of them: descriptors, spectra, geodesics)
into a :class:`~shapebench.matching.nn.Correspondence` from source to target. The
contract follows scikit-learn's, like the descriptors':

- ``__init__`` only stores its keyword parameters, each as an attribute of the same name;
- ``get_params()`` / ``set_params(**p)`` read and write them;
- ``info`` (a class attribute, :class:`MatcherInfo`) says its name, version, citation and
  what it needs (``"descriptors"``, ``"spectra"``, ``"geodesics"``);
- ``match(source, target, queries=None, seed=0) -> Correspondence`` on one pair.

Refiners (``info.refiner``, e.g. ZoomOut) also implement ``refine(source, target,
initial, seed=0) -> Correspondence`` and chain after any matcher: the registry builds
``"spectral+zoomout"`` as a :class:`ChainedMatcher`.

Each side of a pair is a :class:`MatchInput`: the shape, its descriptors, and callables that
produce its spectrum and geodesic distance rows on demand (the benchmark passes cached
ones; by default they are computed here).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from shapebench.core.plugins import Info, Parametrized
from shapebench.matching.nn import Correspondence

NEEDS = ("descriptors", "spectra", "geodesics")


@dataclass(frozen=True, kw_only=True)
class MatcherInfo(Info):
    """Metadata of a matcher class: the shared :class:`~shapebench.core.plugins.Info` (name,
    version, citation, summary, requires) and what a matcher adds.

    Attributes
    ----------
    needs : tuple of str
        Among :data:`NEEDS`.
    refiner : bool
        The class implements ``refine`` and may follow another matcher in a chain.
    dense : bool
        ``match`` returns a target for every source vertex (not only for the queries).
    """

    needs: tuple[str, ...] = ("descriptors",)
    refiner: bool = False
    dense: bool = False


class MatchInput:
    """One side of a pair: a shape with its descriptors, spectrum and geodesics on demand.

    Parameters
    ----------
    shape : Shape
    descriptors : (n_vertices, d) array, optional
    spectrum : callable, optional
        ``spectrum() -> Spectrum``; default :func:`compute_spectrum` (k = 200, cached).
    geodesics : callable, optional
        ``geodesics(sources (m,) int) -> (m, n_vertices)`` distances; default the
        ``fmm`` :class:`~shapebench.geometry.geodesics.GeodesicSolver`.
    """

    def __init__(self, shape, descriptors: np.ndarray | None = None,
                 spectrum: Callable[[], Any] | None = None,
                 geodesics: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.shape = shape
        self.descriptors = descriptors
        self._spectrum = spectrum
        self._geodesics = geodesics
        self._solver = None
        self._descriptors_checked = False

    @property
    def n_vertices(self) -> int:
        return int(self.shape.n_vertices)

    def require_descriptors(self, who: str) -> np.ndarray:
        """The descriptors ``(n_vertices, d)``; a ``ValueError`` naming the shape when there
        are none or some rows hold NaN or inf (checked once)."""
        if self.descriptors is None:
            raise ValueError(f"matcher {who!r} needs descriptors, none were given")
        if not self._descriptors_checked:
            values = np.asarray(self.descriptors)
            if values.dtype.kind in "fc" and not np.isfinite(values).all():
                bad = int((~np.isfinite(values.reshape(values.shape[0], -1))).any(axis=1).sum())
                name = self.shape.name or f"shape {self.shape.hash[:12]}"
                raise ValueError(f"{name}: descriptors have {bad} of {values.shape[0]} rows with "
                                 f"NaN or inf values (matcher {who!r} refuses them)")
            self._descriptors_checked = True
        return self.descriptors

    def spectrum(self, k: int = 0):
        """The spectrum (at least ``k`` eigenpairs, else ``ValueError``)."""
        if self._spectrum is None:
            from shapebench.geometry.spectrum import compute_spectrum

            spec = compute_spectrum(self.shape, k=max(200, k))
        else:
            spec = self._spectrum()
        if spec.k < k:
            raise ValueError(f"{self.shape.name}: {k} eigenpairs needed, the spectrum has {spec.k}")
        return spec

    def geodesics(self, sources: np.ndarray) -> np.ndarray:
        """Geodesic distances ``(len(sources), n_vertices)`` from ``sources``."""
        if self._geodesics is not None:
            return np.asarray(self._geodesics(np.asarray(sources, dtype=np.int64)))
        if self._solver is None:
            from shapebench.geometry.geodesics import GeodesicSolver

            self._solver = GeodesicSolver(self.shape, method="fmm")
        return self._solver.distances(np.asarray(sources, dtype=np.int64)).distances


class Matcher(Parametrized):
    """Base class: subclass it, set :attr:`info`, implement :meth:`match`."""

    info: ClassVar[MatcherInfo] = MatcherInfo(name="base")

    @property
    def name(self) -> str:
        return self.info.name

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        """Correspondence from ``source`` to ``target``.

        ``queries`` (source vertex indices) are the points the caller will evaluate; a
        sparse matcher matches (a subset of) them, a dense one may ignore them.
        """
        raise NotImplementedError

    def refine(self, source: MatchInput, target: MatchInput, initial: Correspondence,
               seed: int = 0) -> Correspondence:
        """Improve ``initial`` (refiners only)."""
        raise NotImplementedError(f"{type(self).__name__} is not a refiner")

    def uses_seed(self) -> bool:
        """Whether the ``seed`` of :meth:`match` can change its result, with these
        parameters. ``True`` unless a class knows better (a plugin may draw from it); the
        runner lets the replicates of a seed-free matcher on a seed-free descriptor share
        one set of maps."""
        return True

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({params})"


class ChainedMatcher(Matcher):
    """``steps[0]`` matches, every later step (a refiner) refines the result in turn."""

    def __init__(self, steps: list[Matcher]) -> None:
        self.steps = steps

    @property
    def info(self) -> MatcherInfo:  # type: ignore[override]
        needs = tuple(n for n in NEEDS if any(n in s.info.needs for s in self.steps))
        return MatcherInfo(name="+".join(s.info.name for s in self.steps), needs=needs,
                           refiner=False, dense=any(s.info.dense for s in self.steps[1:]),
                           citation="; ".join(s.info.citation for s in self.steps if s.info.citation),
                           summary=" then ".join(s.info.name for s in self.steps))

    def get_params(self) -> dict[str, Any]:
        return {f"{s.info.name}.{k}": v for s in self.steps for k, v in s.get_params().items()}

    def set_params(self, **params: Any) -> Matcher:
        for key, value in params.items():
            step_name, _, param = key.rpartition(".")
            for s in self.steps:
                if s.info.name == step_name:
                    s.set_params(**{param: value})
        return self

    def uses_seed(self) -> bool:
        return any(step.uses_seed() for step in self.steps)

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        corr = self.steps[0].match(source, target, queries, seed)
        for step in self.steps[1:]:
            corr = step.refine(source, target, corr, seed)
        return Correspondence(corr.source, corr.target, corr.confidence, self.info.name,
                              self.get_params())


# -- end-to-end methods ----------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class MethodInfo(Info):
    """Metadata of an end-to-end method: the shared :class:`~shapebench.core.plugins.Info`;
    ``reference`` is the method's paper (kept for older plugins; ``citation`` is the
    shared field and is used when ``reference`` is empty)."""

    reference: str = ""


class Method(Parametrized):
    """An end-to-end correspondence method on scikit-learn's estimator contract.

    It needs no descriptor: ``__init__`` only stores its keyword parameters (one of them
    may be ``seed``, which the benchmark sets to the component seed unless the
    configuration gives one, :mod:`shapebench.evaluation.seeds`); :meth:`fit` returns ``self`` and
    leaves fitted state in attributes ending in ``_``. Registered in
    :mod:`shapebench.evaluation.methods`.
    """

    info: ClassVar[MethodInfo]

    def fit(self, shapes, correspondences) -> Method:
        """Fit on training shapes and their ``template_to_vertex`` ground truth ``(n_template,)``."""
        raise NotImplementedError

    def match(self, source, target, queries: np.ndarray) -> np.ndarray:
        """Target vertex ``(n_queries,) int64`` of each query vertex of ``source`` (``-1``: none)."""
        raise NotImplementedError
