"""Conformance suites of metrics, methods and datasets, and :func:`check_component` for all five.

``shapebench check KIND NAME`` runs :func:`check_component`: descriptors go to
:func:`shapebench.kinds.testing.check_descriptor`, matchers to
:func:`shapebench.matching.conformance.check_matcher`, the other kinds to the suites here.
Each runs on the built-in synthetic dataset's ``tiny`` preset (no files, a second or two).

metric
    ``contract`` (``info`` is a :class:`~shapebench.evaluation.metrics.MetricInfo`, parameters
    round-trip and pass their ``param_schema``), ``update`` (per-pair rows with a
    ``metric`` and a finite ``value``), ``compute`` (``scores`` / ``curves`` tables only,
    score rows with ``metric``, ``value``, ``n``), ``columns`` (every column the report
    shows names a metric the scores have: a metric without columns is ranked nowhere),
    ``deterministic``.
method
    ``contract``, ``fit`` (returns ``self``), ``output`` (``(n_queries,) int64`` targets in
    range or ``-1``), ``identity`` (a shape matched to itself: at least half the queries
    land within 10 % of the bounding-box diagonal of themselves),
    ``deterministic``.
dataset
    ``contract`` (a :class:`~shapebench.core.plugins.DatasetInfo`), ``load`` (a
    :class:`~shapebench.datasets.base.Dataset` with records, its ground truth in range),
    ``pairs`` (evaluation pairs of the test split that share ground truth),
    ``deterministic`` (a second load has the same shape hashes).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.core.checks import ConformanceReport, Skip
from shapebench.core.plugins import DatasetInfo, target_string
from shapebench.kinds.table import KINDS, get_kind

IDENTITY_MIN = 0.50  # methods: share of queries matched near themselves on the same shape
NEAR = 0.10  # ... within this fraction of the bounding-box diagonal


def _label(target: Any) -> str:
    return target if isinstance(target, str) else target_string(target)


def _skipped(reason: str):
    """A check body that does not apply (an earlier check it needs failed)."""
    def body() -> str:
        raise Skip(reason)

    return body


def _tiny():
    from shapebench.datasets.synthetic import load_synthetic

    return load_synthetic(preset="tiny")


def _contract(cls: Any, params: dict, info_type: type) -> Any:
    if not isinstance(getattr(cls, "info", None), info_type):
        raise AssertionError(f"info is not a {info_type.__name__}")
    cls.check_params(params, f"{cls.__name__}")
    instance = cls(**copy.deepcopy(params))
    got = instance.get_params()
    instance.set_params(**got)
    if instance.get_params() != got:
        raise AssertionError("set_params(**get_params()) changed the parameters")
    return instance


# -- metrics -----------------------------------------------------------------------------
def check_metric(target: Any, params: dict[str, Any] | None = None, seed: int = 0
                 ) -> ConformanceReport:
    """Run the metric suite on a registry name, ``module:Class`` or class."""
    from shapebench.evaluation.metrics import MetricInfo, get_metric_class
    from shapebench.evaluation.pair import Pair, PairCorrespondence
    from shapebench.evaluation.timings import Timings

    params = dict(params or {})
    report = ConformanceReport(_label(target), params, kind="metric")
    state: dict[str, Any] = {}

    def contract() -> str:
        cls = get_metric_class(target)
        state["cls"] = cls
        _contract(cls, params, MetricInfo)
        return f"{cls.info.name}, {cls.info.cells} cells, {len(cls.info.columns)} report columns"

    if not report.run("contract", contract).passed:
        return report
    cls = state["cls"]
    data = _tiny()
    a, b = (data[n] for n in data.pairs(split="test", n=1, seed=seed)[0])

    def one_run() -> tuple[list[dict], dict]:
        metric = cls(**copy.deepcopy(params))
        rows: list[dict] = []
        for source, other in ((a, b), (b, a)):
            descriptor = None
            if cls.info.cells == "descriptor":
                from shapebench.descriptors.baselines import XYZ
                descriptor = XYZ()
            pair = Pair(source, other, "heat", Timings(), max_queries=50, seed=seed,
                        descriptor=descriptor)
            corr = None
            if cls.info.cells == "match":  # the ground truth at half the queries, else off
                q = pair.queries
                predicted = pair.ground_truth[q, 1].copy()
                predicted[1::2] = (predicted[1::2] + 7) % other.shape.n_vertices
                corr = PairCorrespondence(q, predicted)
            rows += list(metric.update(pair, corr) or [])
        return rows, metric.compute() or {}

    def update() -> str:
        rows, out = one_run()
        state["rows"], state["out"] = rows, out
        for row in rows:
            if "metric" not in row or not np.isfinite(float(row["value"])):
                raise AssertionError(f"a pair row needs 'metric' and a finite 'value': {row}")
        return f"{len(rows)} pair rows over 2 pairs"

    def compute() -> str:
        out = state["out"]
        unknown = set(out) - {"scores", "curves"}
        if unknown:
            raise AssertionError(f"compute() returned tables {sorted(unknown)}; expected "
                                 "'scores' and 'curves'")
        scores = out.get("scores", [])
        if not scores:
            raise AssertionError("compute() returned no score rows")
        for row in scores:
            if not {"metric", "value", "n"} <= set(row):
                raise AssertionError(f"a score row needs metric, value and n: {row}")
        return f"{len(scores)} scores, {len(out.get('curves', []))} curve points"

    def columns() -> str:
        names = {row["metric"] for row in state["out"].get("scores", [])}
        if not cls.info.columns:
            raise AssertionError("info.columns is empty: the report ranks the metric nowhere")
        missing = [c.metric for c in cls.info.columns if c.metric not in names]
        if missing:
            raise AssertionError(f"columns {missing} name no score row (scores: {sorted(names)})")
        return ", ".join(c.label for c in cls.info.columns)

    def deterministic() -> str:
        again = one_run()[1]
        if again != state["out"]:
            raise AssertionError("two runs on the same pairs differ")
        return "same pairs, same scores"

    for name, body in (("update", update), ("compute", compute), ("columns", columns),
                       ("deterministic", deterministic)):
        if "out" not in state and name != "update":
            report.run(name, _skipped("update failed"))
            continue
        report.run(name, body)
    return report


# -- methods -----------------------------------------------------------------------------
def check_method(target: Any, params: dict[str, Any] | None = None, seed: int = 0
                 ) -> ConformanceReport:
    """Run the method suite on a registry name, ``module:Class`` or class."""
    from shapebench.evaluation.methods import MethodInfo, get_method_class

    params = dict(params or {})
    report = ConformanceReport(_label(target), params, kind="method")
    state: dict[str, Any] = {}

    def contract() -> str:
        cls = get_method_class(target)
        state["cls"] = cls
        _contract(cls, params, MethodInfo)
        return cls.info.name

    if not report.run("contract", contract).passed:
        return report
    cls = state["cls"]
    data = _tiny()
    template = data.records[0].template
    train = [r for r in data.split("train") if r.template == template]
    test = [r for r in data.split("test") if r.template == template] or train
    shape = test[0].shape
    queries = np.arange(0, shape.n_vertices, max(1, shape.n_vertices // 100), dtype=np.int64)
    fixture = getattr(cls, "conformance_fixture", None)  # a method that reads files
    if fixture is not None:
        import tempfile

        folder = Path(tempfile.mkdtemp(prefix="shapebench-method-check-"))
        params = {**fixture(folder, [shape]), **params}

    def fitted():
        method = cls(**copy.deepcopy(params))
        out = method.fit([r.shape for r in train], [r.template_to_vertex for r in train])
        if out is not method:
            raise AssertionError("fit() must return self")
        return method

    def fit() -> str:
        state["method"] = fitted()
        return f"fitted on {len(train)} shapes"

    def output() -> str:
        got = np.asarray(state["method"].match(shape, shape, queries))
        if got.shape != queries.shape or got.dtype.kind not in "iu":
            raise AssertionError(f"match() returned {got.dtype} {got.shape}, expected int64 "
                                 f"{queries.shape}")
        if ((got < -1) | (got >= shape.n_vertices)).any():
            raise AssertionError("targets out of range (valid: -1 or a target vertex)")
        state["identity"] = got
        return f"{int((got >= 0).sum())} of {len(queries)} queries matched"

    def identity() -> str:
        got = state["identity"]
        v = np.asarray(shape.vertices)
        radius = NEAR * float(np.linalg.norm(v.max(0) - v.min(0)))
        ok = got >= 0
        near = np.zeros(len(got), dtype=bool)
        near[ok] = np.linalg.norm(v[got[ok]] - v[queries[ok]], axis=1) <= radius
        rate = float(near.mean())
        if rate < IDENTITY_MIN:
            raise AssertionError(f"a shape matched to itself: {rate:.1%} of the queries within "
                                 f"{NEAR:.0%} of the diagonal of themselves < {IDENTITY_MIN:.0%}")
        return f"{rate:.1%} within {NEAR:.0%} of the diagonal, {np.mean(got == queries):.1%} exact"

    def deterministic() -> str:
        again = np.asarray(fitted().match(shape, shape, queries))
        if not np.array_equal(again, state["identity"]):
            raise AssertionError("two fits with the same parameters match differently")
        return "same parameters, same map"

    for name, body, needs in (("fit", fit, None), ("output", output, "method"),
                              ("identity", identity, "identity"),
                              ("deterministic", deterministic, "identity")):
        if needs and needs not in state:
            report.run(name, _skipped(f"no {needs} (an earlier check failed)"))
            continue
        report.run(name, body)
    return report


# -- datasets ----------------------------------------------------------------------------
def check_dataset(target: Any, params: dict[str, Any] | None = None, seed: int = 0
                  ) -> ConformanceReport:
    """Run the dataset suite on a registered name, a ``module:loader`` target or a loader."""
    from shapebench.datasets import registry
    from shapebench.datasets.base import Dataset

    options = dict(params or {})
    report = ConformanceReport(_label(target) if not callable(target) else
                               f"{target.__module__}:{target.__qualname__}", options,
                               kind="dataset")
    state: dict[str, Any] = {}

    def contract() -> str:
        info = None
        if callable(target):
            loader = target
        elif ":" in target:
            loader = registry.REGISTRY.load_target(target)
        else:  # a registered name: its entry says what it is, and binds its options
            entry = registry.get_entry(target)
            loader = registry.REGISTRY.load_target(entry.loader, target)
            info = entry.info
            options.update({k: v for k, v in entry.defaults.items() if k not in options})
        state["loader"] = loader
        info = getattr(loader, "info", None) or info
        if not isinstance(info, DatasetInfo):
            raise AssertionError("the loader has no DatasetInfo: mark it with "
                                 "@shapebench.datasets.registry.dataset_loader(name)")
        return f"{info.name}, version {info.version}"

    if not report.run("contract", contract).passed:
        return report

    def load() -> str:
        data = state["loader"](**options)
        if not isinstance(data, Dataset):
            raise AssertionError(f"the loader returned {type(data).__name__}, not a Dataset")
        if not data.records:
            raise AssertionError("no records")
        for record in data.records:
            t = np.asarray(record.template_to_vertex)
            if t.dtype.kind not in "iu" or ((t < -1) | (t >= record.shape.n_vertices)).any():
                raise AssertionError(f"{record.name}: template_to_vertex must be int, -1 or a "
                                     "vertex index")
        state["data"] = data
        return f"{len(data.records)} records, splits {sorted(data.splits)}"

    def pairs() -> str:
        data = state["data"]
        found = data.pairs(split="test", n=5, seed=seed)
        if not found:
            raise AssertionError("no evaluation pairs in the test split")
        from shapebench.datasets.base import ground_truth_pairs

        for a, b in found:
            if not len(ground_truth_pairs(data[a], data[b])):
                raise AssertionError(f"{a} and {b} share no ground truth")
        return f"{len(found)} test pairs with ground truth"

    def deterministic() -> str:
        again = state["loader"](**options)
        if [r.shape.hash for r in again.records] != [r.shape.hash for r in state["data"].records]:
            raise AssertionError("a second load gives other shapes")
        return "same options, same shapes"

    for name, body in (("load", load), ("pairs", pairs), ("deterministic", deterministic)):
        if "data" not in state and name != "load":
            report.run(name, _skipped("load failed"))
            continue
        report.run(name, body)
    return report


# -- every kind --------------------------------------------------------------------------
def check_component(kind: str, target: Any, params: dict[str, Any] | None = None,
                    seed: int = 0, **options: Any) -> ConformanceReport:
    """The conformance suite of ``kind`` on ``target`` (a name, a target or a class).

    ``options`` go to the descriptor suite (``quick``, ``use_conformance_params``).
    """
    return get_kind(kind).check(target, params=params, seed=seed, **options)


__all__ = ["KINDS", "check_component", "check_dataset", "check_method", "check_metric"]
