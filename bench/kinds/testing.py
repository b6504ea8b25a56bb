"""Conformance suite for descriptors: does a class honour the :class:`Descriptor` contract?

Public API for plugin authors (and what ``shapebench descriptors check`` runs)::

    from shapebench.kinds.testing import assert_conforms, check_descriptor

    def test_my_descriptor():
        assert_conforms(MyDescriptor)            # raises AssertionError listing failures

    report = check_descriptor("hks")            # a name, a "module:Class", a class or an instance
    print(report.format_table())

Each check is a small function ``check_xxx(ctx) -> message`` over a :class:`_Context`
that holds the descriptor and the test meshes; it raises ``AssertionError`` to fail. A
check that does not apply (a rigid-motion test for a descriptor that claims no rigid
invariance) is *skipped* with the reason, which counts as passing. Any other exception
inside a check is a failure whose message names the exception and its last frame (file,
line, code; ``-vv`` logs the whole traceback), with a hint for the common ``array is not
writeable`` (Shape arrays are read-only); when ``fit`` fails, the checks that need a
fitted descriptor fail with a pointer to it.

The checks, in order:

``metadata``          ``info`` is a well-formed :class:`DescriptorInfo`; learned classes
                      override ``save``/``load``/``weights_hash``.
``constructor``       ``__init__`` stores each parameter under its own name and learns
                      nothing (no ``attribute_`` set).
``get_params``        ``type(d)(**d.get_params())`` has the same parameters;
                      ``set_params`` returns the instance.
``not_fitted``        (learned) ``compute`` before ``fit`` raises :class:`NotFittedError`.
``fit``               ``fit(shapes, correspondences)`` returns ``self``.
``output``            ``compute(shape)`` is a ``(n_vertices, d) float32`` array, ``d >= 1``,
                      all finite.
``deterministic``     computing twice, and with a fresh equal instance (hand-crafted),
                      gives the same array.
``pickle``            a pickled and unpickled descriptor has the same parameters and output.
``save_load``         (learned) ``save`` then ``load`` on a fresh instance gives the same
                      parameters, output and ``weights_hash``.
``cache``             ``compute_cached`` equals ``compute``, writes one entry, and (learned)
                      the cache key holds the weights hash.
``permutation``       permuting the vertices permutes the output rows.
``rigid_motion``      (``"rigid"`` or ``"isometry"`` in ``info.invariances``) a rotation
                      plus translation leaves the output unchanged.
``scale``             (``"scale"`` in invariances) scaling the shape leaves it unchanged.
``nearest_neighbour`` (``"isometry"`` in invariances) on a near-isometric pose pair, the
                      ground-truth match is among the ``k`` nearest neighbours in descriptor
                      space (``k`` = 1 % of the vertices) at least ``NN_FACTOR`` times more
                      often than chance (``k / n``).

A name or class is built with its ``conformance_params()`` (small training budgets for
learned descriptors) updated by the ``params`` given; an instance is checked as it is.

Test data: the pose pair (the first test pair of one subject in two poses) and the
training shapes (the train split of that pair's class) come from the synthetic dataset
(:func:`shapebench.datasets.synthetic.load_synthetic`, preset ``"tiny"``, ~1K vertices).
The output, determinism, permutation, rigid-motion and scale checks use a bumpy,
asymmetric ellipsoid (no symmetries, so spectral sign and eigenspace choices are well
defined).

Tolerances: outputs are compared column by column, relative to each column's largest
magnitude. ``TOL_SAME`` (1e-5, about a hundred float32 rounding steps) for repeated
computations of the same input; ``TOL_TRANSFORMED`` (1e-3) where the input changed and
an eigensolver runs again on a different (permuted, rotated) matrix.
"""

from __future__ import annotations

import copy
import inspect
import logging
import pickle
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.core.checks import (  # noqa: F401  (public here: the descriptor suite's results)
    CheckResult,
    ConformanceReport,
    Skip,
    crash_message,
)
from shapebench.descriptors.base import Descriptor, DescriptorInfo, NotFittedError
from shapebench.geometry.cache import Cache
from shapebench.kinds.check_data import (  # noqa: F401  (public here too: plugin tests import them)
    CheckData,
    PosePair,
    bumpy_ellipsoid,
    default_test_data,
    random_rigid_motion,
)
from shapebench.matching.cmc import hit_rates

logger = logging.getLogger(__name__)

TOL_SAME = 1e-5
TOL_TRANSFORMED = 1e-3
NN_FACTOR = 5.0
NN_FRACTION = 0.01
NN_MAX_PAIRS = 2000


# -- results: CheckResult and ConformanceReport are shapebench.core.checks' (every kind's suite) --


# -- test data: shapebench.kinds.check_data (public here too) ---------------------------------


# -- comparisons -----------------------------------------------------------------------
def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Largest ``|a - b|`` of each column over that column's largest ``|a|``, maximised.

    Columns whose magnitude is below ``1e-6`` of the overall largest are compared
    against that floor instead (so near-zero columns do not divide by zero).
    Non-finite entries must sit at the same places with the same values, else ``inf``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        return float("inf")
    if a.size == 0:
        return 0.0
    finite = np.isfinite(a)
    if not np.array_equal(finite, np.isfinite(b)) or not np.array_equal(
            np.nan_to_num(a[~finite]), np.nan_to_num(b[~finite])):
        return float("inf")  # non-finite entries must match exactly (NaN with NaN)
    a = np.where(finite, a, 0.0)
    b = np.where(finite, b, 0.0)
    scale = np.abs(a).max(axis=0)
    floor = max(float(scale.max()) * 1e-6, 1e-30)
    return float((np.abs(a - b).max(axis=0) / np.maximum(scale, floor)).max())


def _same_params(p: dict, q: dict) -> bool:
    if set(p) != set(q):
        return False
    for key in p:
        x, y = p[key], q[key]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif x != y:
            return False
    return True


# -- the checks ------------------------------------------------------------------------
_Skip = Skip  # raised by a check that does not apply


@dataclass
class _Context:
    descriptor: Descriptor  # fitted (for learned ones) after the "fit" check
    cls: type[Descriptor]
    params: dict[str, Any]
    data: CheckData
    quick: bool
    seed: int
    fit_error: str = ""
    _outputs: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def info(self) -> DescriptorInfo:
        return self.cls.info

    @property
    def learned(self) -> bool:
        return bool(self.info.learned)

    def fresh(self) -> Descriptor:
        return self.cls(**copy.deepcopy(self.params))

    def fitted(self) -> Descriptor:
        """The descriptor, fitted first if it is learned and not fitted yet."""
        d = self.descriptor
        if self.fit_error:
            raise AssertionError("needs a fitted descriptor, and fit() failed (see 'fit')")
        if not d.is_fitted:
            try:
                d.fit(self.data.fit_shapes, self.data.fit_correspondences)
            except Exception as exc:
                self.fit_error = f"{type(exc).__name__}: {exc}"
                raise
        return d

    def output(self) -> np.ndarray:
        """``compute`` on the test shape (computed once, then reused)."""
        if "base" not in self._outputs:
            self._outputs["base"] = self.fitted().compute(self.data.shape)
        return self._outputs["base"]


Check = Callable[[_Context], str]


def check_metadata(ctx: _Context) -> str:
    info = ctx.info
    if not isinstance(info, DescriptorInfo):
        raise AssertionError(f"info is {type(info).__name__}, not DescriptorInfo")
    problems = []
    if not isinstance(info.name, str) or not info.name or info.name == "base":
        problems.append(f"name {info.name!r} is not set")
    if not isinstance(info.version, str) or not info.version:
        problems.append(f"version {info.version!r} must be a non-empty str")
    if not isinstance(info.learned, bool):
        problems.append("learned must be a bool")
    for attr in ("invariances", "requires"):
        value = getattr(info, attr)
        if not isinstance(value, tuple) or not all(isinstance(x, str) for x in value):
            problems.append(f"{attr} must be a tuple of str, got {value!r}")
    if info.learned:
        for method in ("save", "load", "weights_hash"):
            if getattr(ctx.cls, method).__qualname__.startswith("Descriptor."):
                problems.append(f"learned descriptors must implement {method}()")
    if problems:
        raise AssertionError("; ".join(problems))
    return (f"{info.name} v{info.version}, kind={info.kind}, learned={info.learned}, "
            f"invariances={list(info.invariances)}")


def check_constructor(ctx: _Context) -> str:
    d = ctx.fresh()
    names = ctx.cls._param_names()
    sig = inspect.signature(ctx.cls.__init__)
    var = [p.name for p in sig.parameters.values() if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    if var:
        raise AssertionError(f"__init__ takes *{var[0]}: declare every parameter explicitly")
    missing = [n for n in names if n not in vars(d) and not hasattr(d, n)]
    if missing:
        raise AssertionError(f"__init__ does not store parameters {missing} as attributes")
    learned_attrs = [n for n in vars(d) if n.endswith("_") and not n.startswith("_")]
    if learned_attrs:
        raise AssertionError(f"__init__ sets learned-state attributes {learned_attrs}")
    changed = [n for n in names if n in ctx.params and not _same_params(
        {n: getattr(d, n)}, {n: ctx.params[n]})]
    if changed:
        raise AssertionError(f"__init__ changes parameters {changed} instead of storing them")
    return f"{len(names)} parameters: {names}"


def check_get_params(ctx: _Context) -> str:
    d = ctx.fresh()
    params = d.get_params()
    clone = type(d)(**copy.deepcopy(params))
    if not _same_params(params, clone.get_params()):
        raise AssertionError(f"get_params() {params} != clone's {clone.get_params()}")
    if clone.set_params(**params) is not clone:
        raise AssertionError("set_params() must return self")
    if not _same_params(params, clone.get_params()):
        raise AssertionError("set_params(**get_params()) changed the parameters")
    return "type(d)(**d.get_params()) has equal parameters"


def check_not_fitted(ctx: _Context) -> str:
    if not ctx.learned:
        raise _Skip("not learned")
    d = ctx.fresh()
    try:
        d.compute(ctx.data.shape)
    except NotFittedError:
        return "compute() before fit() raises NotFittedError"
    raise AssertionError("compute() before fit() did not raise NotFittedError")


def check_fit(ctx: _Context) -> str:
    d = ctx.descriptor
    note = ""
    if ctx.learned and d.is_fitted:  # given already fitted: leave it alone, fit a fresh one
        d = ctx.fresh()
        note = " (a fresh instance: the one given was fitted)"
    t0 = time.perf_counter()
    try:
        out = d.fit(ctx.data.fit_shapes, ctx.data.fit_correspondences)
    except Exception as exc:
        if d is ctx.descriptor:
            ctx.fit_error = f"{type(exc).__name__}: {exc}"
        raise
    if out is not d:
        raise AssertionError(f"fit() returned {out!r}, not self")
    if not d.is_fitted:
        raise AssertionError("is_fitted is False after fit() (set learned state in attr_ names)")
    n = len(ctx.data.fit_shapes)
    return f"fit on {n} shapes in {time.perf_counter() - t0:.2f}s, returned self{note}"


def check_output(ctx: _Context) -> str:
    shape = ctx.data.shape
    x = ctx.fitted().compute(shape)
    if not isinstance(x, np.ndarray):
        raise AssertionError(f"compute() returned {type(x).__name__}, not numpy.ndarray")
    if x.ndim != 2 or x.shape[0] != shape.n_vertices or x.shape[1] < 1:
        raise AssertionError(f"shape {x.shape}, expected ({shape.n_vertices}, d >= 1)")
    if x.dtype != np.float32:
        raise AssertionError(f"dtype {x.dtype}, expected float32")
    bad = int((~np.isfinite(x)).sum())
    if bad:
        raise AssertionError(f"{bad} non-finite values")
    ctx._outputs["base"] = x
    return f"({x.shape[0]}, {x.shape[1]}) float32, finite"


def check_deterministic(ctx: _Context) -> str:
    x = ctx.output()
    again = ctx.fitted().compute(ctx.data.shape)
    diff = relative_difference(x, again)
    if diff > TOL_SAME:
        raise AssertionError(f"second compute() differs (relative {diff:.2e} > {TOL_SAME:g})")
    message = f"twice: relative difference {diff:.1e}"
    if not ctx.learned:
        fresh = ctx.fresh().compute(ctx.data.shape)
        diff_fresh = relative_difference(x, fresh)
        if diff_fresh > TOL_SAME:
            raise AssertionError(f"a fresh instance with equal parameters differs (relative "
                                 f"{diff_fresh:.2e} > {TOL_SAME:g})")
        message += f"; fresh instance {diff_fresh:.1e}"
    return message


def check_pickle(ctx: _Context) -> str:
    d = ctx.fitted()
    clone = pickle.loads(pickle.dumps(d))
    if type(clone) is not type(d):
        raise AssertionError(f"unpickled as {type(clone).__name__}")
    if not _same_params(d.get_params(), clone.get_params()):
        raise AssertionError("parameters changed through pickle")
    if d.weights_hash() != clone.weights_hash():
        raise AssertionError("weights_hash() changed through pickle")
    diff = relative_difference(ctx.output(), clone.compute(ctx.data.shape))
    if diff > TOL_SAME:
        raise AssertionError(f"unpickled output differs (relative {diff:.2e} > {TOL_SAME:g})")
    return f"same parameters and output (relative difference {diff:.1e})"


def check_save_load(ctx: _Context) -> str:
    if not ctx.learned:
        raise _Skip("not learned")
    d = ctx.fitted()
    digest = d.weights_hash()
    if not isinstance(digest, str) or not digest:
        raise AssertionError(f"weights_hash() returned {digest!r}, expected a non-empty str")
    with tempfile.TemporaryDirectory(prefix="shapebench-check-") as tmp:
        path = Path(tmp) / f"{ctx.info.name}-weights"
        written = d.save(path)
        path = Path(written) if written is not None else path
        if not path.exists():
            raise AssertionError(f"save() wrote nothing at {path.name}")
        loaded = ctx.fresh().load(path)  # load() returns self (or a new instance)
    if type(loaded) is not type(d):
        raise AssertionError(f"load() returned {type(loaded).__name__}, not {type(d).__name__}")
    if not _same_params(d.get_params(), loaded.get_params()):
        raise AssertionError("parameters changed through save/load")
    if loaded.weights_hash() != digest:
        raise AssertionError("weights_hash() changed through save/load")
    diff = relative_difference(ctx.output(), loaded.compute(ctx.data.shape))
    if diff > TOL_SAME:
        raise AssertionError(f"loaded output differs (relative {diff:.2e} > {TOL_SAME:g})")
    return f"same parameters, weights hash {digest[:10]} and output"


def check_cache(ctx: _Context) -> str:
    d = ctx.fitted()
    key_params = d.cache_params()
    if ctx.learned and (d.weights_hash() is None or key_params.get("weights") != d.weights_hash()):
        raise AssertionError("the cache key of a fitted learned descriptor must contain its "
                             f"weights hash (weights_hash() = {d.weights_hash()!r})")
    with tempfile.TemporaryDirectory(prefix="shapebench-check-") as tmp:
        cache = Cache(tmp)
        first = d.compute_cached(ctx.data.shape, cache=cache)
        entries = list(Path(tmp).rglob("*.npz"))
        second = d.compute_cached(ctx.data.shape, cache=cache)
    if not entries:
        raise AssertionError("compute_cached() wrote no cache entry")
    diff = max(relative_difference(ctx.output(), first), relative_difference(first, second))
    if diff > TOL_SAME:
        raise AssertionError(f"cached output differs from compute() (relative {diff:.2e})")
    return f"{len(entries)} entry written, served back unchanged"


def check_permutation(ctx: _Context) -> str:
    shape = ctx.data.shape
    perm = np.random.default_rng(ctx.seed).permutation(shape.n_vertices)
    x = ctx.output()
    xp = ctx.fitted().compute(shape.permuted(perm))
    diff = relative_difference(x[perm], xp)
    if diff > TOL_TRANSFORMED:
        raise AssertionError(f"rows do not follow the vertex permutation (relative difference "
                             f"{diff:.2e} > {TOL_TRANSFORMED:g})")
    return f"relative difference {diff:.1e}"


def check_rigid_motion(ctx: _Context) -> str:
    inv = set(ctx.info.invariances)
    if not inv & {"rigid", "isometry"}:
        raise _Skip("not applicable: claims no rigid or isometry invariance")
    rot, shift = random_rigid_motion(ctx.seed)
    shape = ctx.data.shape
    moved = shape.with_vertices(shape.vertices @ rot.T + shift)
    diff = relative_difference(ctx.output(), ctx.fitted().compute(moved))
    if diff > TOL_TRANSFORMED:
        raise AssertionError(f"output changes under a rotation + translation (relative "
                             f"difference {diff:.2e} > {TOL_TRANSFORMED:g})")
    return f"relative difference {diff:.1e}"


def check_scale(ctx: _Context) -> str:
    if "scale" not in ctx.info.invariances:
        raise _Skip("not applicable: claims no scale invariance")
    shape = ctx.data.shape
    diff = relative_difference(ctx.output(), ctx.fitted().compute(shape.scaled(2.5)))
    if diff > TOL_TRANSFORMED:
        raise AssertionError(f"output changes when the shape is scaled by 2.5 (relative "
                             f"difference {diff:.2e} > {TOL_TRANSFORMED:g})")
    return f"x2.5: relative difference {diff:.1e}"


def check_nearest_neighbour(ctx: _Context) -> str:
    if "isometry" not in ctx.info.invariances:
        raise _Skip("not applicable: claims no isometry invariance")
    pair = ctx.data.pose_pair
    d = ctx.fitted()
    xa, xb = d.compute(pair.a), d.compute(pair.b)
    gt = np.asarray(pair.gt, dtype=np.int64)
    if len(gt) > NN_MAX_PAIRS:
        rng = np.random.default_rng(ctx.seed)
        gt = gt[np.sort(rng.choice(len(gt), size=NN_MAX_PAIRS, replace=False))]
    n_b = pair.b.n_vertices
    k = max(1, int(round(NN_FRACTION * n_b)))
    chance = k / n_b
    rate = hit_rates(xa, xb, gt, ks=(k,))[f"top{k}"]
    message = (f"{pair.source}: true match in top-{k} of {n_b} for {rate:.1%} of {len(gt)} "
               f"pairs; chance {chance:.1%}, need >= {NN_FACTOR:g}x = {NN_FACTOR * chance:.1%}")
    if rate < NN_FACTOR * chance:
        raise AssertionError(message)
    return message


CHECKS: dict[str, Check] = {
    "metadata": check_metadata,
    "constructor": check_constructor,
    "get_params": check_get_params,
    "not_fitted": check_not_fitted,
    "fit": check_fit,
    "output": check_output,
    "deterministic": check_deterministic,
    "pickle": check_pickle,
    "save_load": check_save_load,
    "cache": check_cache,
    "permutation": check_permutation,
    "rigid_motion": check_rigid_motion,
    "scale": check_scale,
    "nearest_neighbour": check_nearest_neighbour,
}


# -- entry points ----------------------------------------------------------------------
def _resolve(descriptor: Any, params: dict[str, Any] | None, use_conformance_params: bool
             ) -> tuple[type[Descriptor], dict[str, Any], str, Descriptor | None]:
    if isinstance(descriptor, Descriptor):
        if params:
            raise ValueError("pass params with a name or class, not with an instance")
        return type(descriptor), descriptor.get_params(), repr(descriptor), descriptor
    if isinstance(descriptor, str):
        from shapebench.descriptors.registry import get_descriptor_class

        cls = get_descriptor_class(descriptor)
        label = descriptor
    elif isinstance(descriptor, type) and issubclass(descriptor, Descriptor):
        cls = descriptor
        label = f"{cls.__module__}:{cls.__qualname__}"
    else:
        raise TypeError(f"expected a Descriptor, a Descriptor class or a name, got {descriptor!r}")
    base = dict(cls.conformance_params()) if use_conformance_params else {}
    return cls, {**base, **(params or {})}, label, None


def check_descriptor(descriptor: Descriptor | type[Descriptor] | str, *,
                     params: dict[str, Any] | None = None,
                     fit_data: Any = None, quick: bool = False, seed: int = 0,
                     checks: Sequence[str] | None = None,
                     test_data: CheckData | None = None,
                     use_conformance_params: bool = True) -> ConformanceReport:
    """Run the conformance checks on one descriptor.

    Parameters
    ----------
    descriptor : Descriptor instance, Descriptor subclass, registry name or "module:Class"
        An instance is checked as it is (and fitted in place when learned and unfitted);
        otherwise an instance is built with ``params``.
    params : dict, optional
        Constructor parameters (with a name or class), on top of the class's
        :meth:`~shapebench.descriptors.base.Descriptor.conformance_params` (small
        training budgets that keep the suite fast).
    fit_data : Dataset or (shapes, correspondences), optional
        Training data for ``fit`` (default: the synthetic dataset's ``"train"`` shapes of
        the pose pair's class). A Dataset gives its whole ``"train"`` split.
    quick : bool
        Use a smaller test mesh (642 instead of 2,562 vertices).
    seed : int
        Seed of the permutation, rigid motion and pair subsampling.
    checks : sequence of str, optional
        Run only these (names of :data:`CHECKS`); ``fit`` always runs for learned ones.
    test_data : CheckData, optional
        Replace the default meshes entirely.
    use_conformance_params : bool
        ``False`` starts from the constructor's defaults instead.

    Returns
    -------
    ConformanceReport
    """
    cls, params, label, instance = _resolve(descriptor, params, use_conformance_params)
    data = test_data or default_test_data(quick=quick)
    if fit_data is not None:
        if hasattr(fit_data, "shapes") and hasattr(fit_data, "correspondences"):
            shapes, corr = fit_data.shapes("train"), fit_data.correspondences("train")
        else:
            shapes, corr = fit_data
        data = CheckData(data.shape, data.pose_pair, list(shapes),
                        None if corr is None else list(corr))
    report = ConformanceReport(label, params, kind="descriptor")
    names = list(CHECKS) if checks is None else list(checks)
    unknown = [n for n in names if n not in CHECKS]
    if unknown:
        raise ValueError(f"unknown checks {unknown}; available: {list(CHECKS)}")
    try:
        d = instance if instance is not None else cls(**copy.deepcopy(params))
    except Exception as exc:
        report.results.append(CheckResult("constructor", False,
                                          f"{cls.__name__}(**{params}) raised "
                                          f"{type(exc).__name__}: {exc}"))
        return report
    ctx = _Context(d, cls, d.get_params() if instance is not None else params, data, quick, seed)
    if cls.info.learned and "fit" not in names:
        names.insert(0, "fit")
    for name in (n for n in CHECKS if n in names):  # canonical order
        report.run(name, lambda name=name: CHECKS[name](ctx))
    return report


def assert_conforms(descriptor: Descriptor | type[Descriptor] | str, **kwargs: Any
                    ) -> ConformanceReport:
    """:func:`check_descriptor`, raising ``AssertionError`` (with the table) on any failure."""
    report = check_descriptor(descriptor, **kwargs)
    if not report.passed:
        failed = ", ".join(r.name for r in report.failures)
        raise AssertionError(f"{report.target} fails {failed}\n{report.format_table()}")
    return report
