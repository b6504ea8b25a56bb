"""Conformance suite for matchers: what ``shapebench matchers check TARGET`` runs.

Every check runs on a small asymmetric synthetic surface (a bumpy, anisotropically scaled
icosphere, 642 vertices) with wave kernel signatures as descriptors:

``contract``
    ``info`` is a :class:`MatcherInfo`; ``get_params`` returns the constructor's
    parameters and ``set_params(**get_params())`` round-trips.
``output``
    ``match`` returns a :class:`Correspondence`: 1-D int64 arrays of equal length,
    unique source vertices in range, targets in range or ``-1``, a dense matcher covers
    every source vertex.
``identity``
    Identical shapes: at least 95 % of the matched source vertices go to themselves.
``permutation``
    The target is a vertex permutation of the source (an exact isometry): at least 90 %
    of the matched vertices recover the permutation.
``deterministic``
    Two runs with the same seed give the same targets.

A matcher that matches fewer than 10 points fails ``output``. Use
:func:`check_matcher` from tests (``assert check_matcher("my_pkg:M").passed``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shapebench.core.checks import CheckResult, ConformanceReport  # noqa: F401  (public here too)
from shapebench.matching.base import Matcher, MatcherInfo, MatchInput
from shapebench.matching.nn import Correspondence

IDENTITY_MIN = 0.95
PERMUTATION_MIN = 0.90
MIN_MATCHED = 10


def conformance_surface():
    """The suite's surface: an asymmetric bumpy icosphere, 642 vertices."""
    from shapebench.geometry.primitives import icosphere

    s = icosphere(3)
    v = s.vertices
    # no mirror symmetry: the y^2 term alone would leave y -> -y one, the sin(4 y + 1) breaks it
    v = v * (1 + 0.15 * np.sin(3 * v[:, [0]] + 2 * v[:, [1]] ** 2 + v[:, [2]])
             + 0.1 * np.sin(4 * v[:, [1]] + 1))
    return s.with_vertices(v * np.array([1.0, 0.8, 0.6]))


def _inputs(shape) -> MatchInput:
    from shapebench.descriptors.spectral import WKS
    from shapebench.geometry.spectrum import compute_spectrum

    spec = compute_spectrum(shape, k=160, cache=False)
    desc = WKS(k=160).compute_from_spectrum(spec).astype(np.float32)
    return MatchInput(shape, desc, lambda: spec)


def _check_output(corr: Any, n_source: int, n_target: int, dense: bool) -> None:
    if not isinstance(corr, Correspondence):
        raise AssertionError(f"match returned {type(corr).__name__}, not a Correspondence")
    for name in ("source", "target"):
        arr = getattr(corr, name)
        if not isinstance(arr, np.ndarray) or arr.ndim != 1 or arr.dtype != np.int64:
            raise AssertionError(f"{name} must be a 1-D int64 array, got "
                                 f"{getattr(arr, 'dtype', type(arr))} {np.shape(arr)}")
    if corr.source.shape != corr.target.shape or np.shape(corr.confidence) != corr.source.shape:
        raise AssertionError("source, target and confidence differ in length")
    if np.unique(corr.source).size != corr.source.size:
        raise AssertionError("source vertices repeat")
    if corr.source.size and (corr.source.min() < 0 or corr.source.max() >= n_source):
        raise AssertionError(f"source indices outside [0, {n_source})")
    bad = (corr.target < -1) | (corr.target >= n_target)
    if bad.any():
        raise AssertionError(f"{int(bad.sum())} target indices outside [-1, {n_target})")
    if int((corr.target >= 0).sum()) < MIN_MATCHED:
        raise AssertionError(f"only {int((corr.target >= 0).sum())} points matched")
    if dense and corr.source.size != n_source:
        raise AssertionError(f"info.dense, but only {corr.source.size} of {n_source} vertices")


def _recovered(corr: Correspondence, truth: np.ndarray) -> float:
    ok = corr.target >= 0
    return float(np.mean(corr.target[ok] == truth[corr.source[ok]]))


def check_matcher(target: str | type[Matcher], params: dict[str, Any] | None = None,
                  seed: int = 0) -> ConformanceReport:
    """Run the suite on a registry name, chain, ``module:Class`` or class."""
    from shapebench.matching.registry import make_matcher

    label = target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"
    report = ConformanceReport(label, dict(params or {}), kind="matcher")
    shape = conformance_surface()
    perm = np.random.default_rng(seed).permutation(shape.n_vertices)
    permuted = shape.permuted(perm)  # vertex i of `permuted` is vertex perm[i] of `shape`
    truth = np.argsort(perm)  # shape vertex j -> permuted vertex truth[j]
    state: dict[str, Any] = {}
    run = report.run

    def contract() -> str:
        matcher = make_matcher(target, **(params or {}))
        state["matcher"] = matcher
        if not isinstance(matcher.info, MatcherInfo):
            raise AssertionError("info is not a MatcherInfo")
        got = matcher.get_params()
        matcher.set_params(**got)
        if matcher.get_params() != got:
            raise AssertionError("set_params(**get_params()) changed the parameters")
        return f"{matcher.info.name}, needs {', '.join(matcher.info.needs) or 'nothing'}"

    run("contract", contract)
    if "matcher" not in state:
        return report
    matcher = state["matcher"]
    src, tgt = _inputs(shape), _inputs(permuted)

    def output() -> str:
        corr = matcher.match(src, src, seed=seed)
        _check_output(corr, shape.n_vertices, shape.n_vertices, matcher.info.dense)
        state["identity"] = corr
        return f"{int((corr.target >= 0).sum())} of {shape.n_vertices} vertices matched"

    def identity() -> str:
        corr = state.get("identity") or matcher.match(src, src, seed=seed)
        ok = corr.target >= 0
        rate = float(np.mean(corr.target[ok] == corr.source[ok]))
        if rate < IDENTITY_MIN:
            raise AssertionError(f"identity recovered at {rate:.1%} < {IDENTITY_MIN:.0%}")
        return f"{rate:.1%} exact"

    def permutation() -> str:
        corr = matcher.match(src, tgt, seed=seed)
        _check_output(corr, shape.n_vertices, permuted.n_vertices, matcher.info.dense)
        state["permutation"] = corr
        rate = _recovered(corr, truth)
        if rate < PERMUTATION_MIN:
            raise AssertionError(f"permutation recovered at {rate:.1%} < {PERMUTATION_MIN:.0%}")
        return f"{rate:.1%} exact"

    def deterministic() -> str:
        first = state.get("permutation") or matcher.match(src, tgt, seed=seed)
        again = matcher.match(src, tgt, seed=seed)
        if not (np.array_equal(first.source, again.source)
                and np.array_equal(first.target, again.target)):
            raise AssertionError("two runs with the same seed differ")
        return "same seed, same map"

    for name, body in (("output", output), ("identity", identity),
                       ("permutation", permutation), ("deterministic", deterministic)):
        run(name, body)
    return report
