"""The plan of a run: its cells and fits, with their ids, versions and importable targets.

:func:`validate_config` resolves every name (datasets, descriptors, matchers, methods,
metrics) and checks every parameter before any work; :func:`make_plan` turns a
configuration into :class:`CellSpec` and :class:`FitSpec` records. Everything a worker
needs is in them: a cell carries its fit (found once here, not re-planned per cell),
the dataset its learned parts train on, and the plugins (``--plugin``, entry points,
run-time registrations) as ``module:attr`` targets that spawned and Dask workers load.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import inspect
import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shapebench._version import __version__
from shapebench.core.paths import file_sha256
from shapebench.core.plugins import (
    ParameterError,
    did_you_mean,
    import_module,
    is_target,
    split_target,
    target_string,
)
from shapebench.datasets.registry import dataset_names, get_entry
from shapebench.descriptors.registry import get_descriptor_class, resolve
from shapebench.evaluation.config import BenchmarkConfig, ComponentSpec, ConfigError
from shapebench.evaluation.methods import REGISTRY as METHOD_REGISTRY
from shapebench.evaluation.methods import get_method_class
from shapebench.evaluation.metrics import REGISTRY as METRIC_REGISTRY
from shapebench.evaluation.metrics import get_metric_class, metric_param_names
from shapebench.evaluation.pair import load_dataset_spec
from shapebench.evaluation.seeds import pair_seed, replicate_seeds, takes_seed
from shapebench.evaluation.stages import protocol_facts
from shapebench.geometry.jsonable import jsonable
from shapebench.matching.registry import REGISTRY as MATCHER_REGISTRY
from shapebench.matching.registry import make_matcher, resolve_matcher, split_chain
from shapebench.run.results import folder_checksums
from shapebench.run.tasks import CellSpec, FitSpec

#: Bump when what a cell computes from its inputs changes (worker.py / protocol.py /
#: pair.py): it enters every cell id, so old cells are recomputed instead of reused.
PROTOCOL_VERSION = 4  # 4: query points drawn with the pair seed in every replicate


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


def _digest(payload: Any, n: int = 10) -> str:
    return hashlib.sha1(json.dumps(jsonable(payload), sort_keys=True).encode()).hexdigest()[:n]


# -- versions and content hashes --------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _module_distributions() -> dict[str, list[str]]:
    return importlib.metadata.packages_distributions()


def distribution_version(obj: Any) -> str:
    """Version of the installed distribution that provides ``obj`` (a class or function).

    ``shapebench``'s own version for built-ins; the sha1 of the source file for a plugin
    loaded from a ``.py`` file (it has no distribution); ``"unknown"`` otherwise.
    """
    module = getattr(obj, "__module__", "") or ""
    top = module.split(".")[0]
    if top == "shapebench":
        return __version__
    dists = _module_distributions().get(top)
    if not dists:  # installed since the table was read (sys.path grew)?
        _module_distributions.cache_clear()
        dists = _module_distributions().get(top)
    if dists:
        try:
            return f"{dists[0]}=={importlib.metadata.version(dists[0])}"
        except importlib.metadata.PackageNotFoundError:
            pass
    try:
        source = Path(inspect.getfile(obj))
        return "file-sha1:" + hashlib.sha1(source.read_bytes()).hexdigest()[:16]
    except (TypeError, OSError):
        return "unknown"


def records_hash(records) -> str:
    """Content hash of dataset records: names, shapes, ground truth and groups, in order."""
    digest = hashlib.sha1()
    for record in records:
        digest.update(record.name.encode() + b"\0" + record.shape.hash.encode() + b"\0")
        digest.update(str(record.group).encode() + b"\0")
        digest.update(np.ascontiguousarray(record.template_to_vertex, dtype=np.int64).tobytes())
        if record.symmetric_to_vertex is not None:
            digest.update(b"sym")
            digest.update(np.ascontiguousarray(record.symmetric_to_vertex, dtype=np.int64).tobytes())
    return digest.hexdigest()[:16]


def links_hash(dataset, pairs) -> str:
    """Content hash of the template links the evaluation pairs read."""
    digest = hashlib.sha1()
    for a, b in pairs:
        link = dataset.link(a, b)
        if link is not None:
            digest.update(f"{a}\0{b}\0".encode())
            digest.update(np.ascontiguousarray(link, dtype=np.int64).tobytes())
    return digest.hexdigest()[:16]


@dataclass
class _DatasetFacts:
    eval_hash: str  # the evaluation pairs and every record they read
    train_hash: str  # the training and validation records (what fits read)
    registration: dict  # how a worker registers the dataset's name


def _dataset_facts(config: BenchmarkConfig) -> dict[str, _DatasetFacts]:
    """Load each dataset once and hash what its cells and fits read."""
    facts = {}
    for spec in config.datasets:
        dataset = load_dataset_spec(spec)
        pairs = spec.evaluation_pairs(dataset, pair_seed(config))
        names = sorted({name for pair in pairs for name in pair})
        evaluated = {"pairs": pairs, "records": records_hash([dataset[n] for n in names])}
        if dataset.template_links:  # cross-template ground truth (absent: ids as before)
            evaluated["links"] = links_hash(dataset, pairs)
        eval_hash = _digest(evaluated, 16)
        # an empty split is an error only where a fit uses it (Dataset.split says why)
        train = dataset.split(spec.train_split) if dataset.splits.get(spec.train_split) else []
        val = dataset.split(spec.val_split) if dataset.splits.get(spec.val_split) else []
        train_hash = _digest({"train": records_hash(train), "val": records_hash(val)}, 16)
        entry = get_entry(spec.name)
        registration = {"loader": entry.loader, "locate": entry.locate, "summary": entry.summary,
                        "defaults": dict(entry.defaults)}
        facts[spec.label] = _DatasetFacts(eval_hash, train_hash, registration)
    return facts


def _descriptor_facts(spec: ComponentSpec) -> tuple[dict, dict, bool]:
    """``(version facts, registration, learned)`` of a descriptor spec (loads its class)."""
    name, target, _ = resolve(spec.name)
    if not isinstance(target, str):
        target = f"{target.__module__}:{target.__qualname__}"
    module, _, attr = target.rpartition(":")
    if module.endswith(".py") or "/" in module:
        target = f"{Path(module).expanduser().resolve()}:{attr}"
    cls = get_descriptor_class(spec.name)
    facts = {"name": name, "target": target, "params": spec.params, "version": cls.info.version,
             "distribution": distribution_version(cls)}
    return facts, {name: target}, bool(cls.info.learned)


def weights_facts(spec: ComponentSpec) -> dict:
    """``{"path", "sha256"}`` of a descriptor's ``weights`` (a saved model: a file, or a
    folder whose plain files are hashed together); :class:`PlanError` naming the entry and
    the path when it is missing."""
    path = Path(str(spec.weights)).expanduser().resolve()
    if path.is_file():
        digest = file_sha256(path)
    elif path.is_dir():
        digest = _digest(folder_checksums(path), 64)
    else:
        raise PlanError(f"descriptors entry {spec.label!r}: weights {spec.weights!r} not found "
                        f"({path})")
    return {"path": str(path), "sha256": digest}


def _method_facts(spec: ComponentSpec) -> dict:
    """Name, params and versions of a method; and, for a method that reads files named by
    its params (``maps``: a class with ``content_digest(params)``), a hash of their bytes,
    so that changed files make a new cell, never a stale one."""
    cls = get_method_class(spec.name)
    facts = {"name": spec.name, "params": spec.params, "version": str(cls.info.version),
             "distribution": distribution_version(cls)}
    if hasattr(cls, "content_digest"):
        facts["content"] = cls.content_digest(spec.params)
    return facts


def component_version(cls: Any) -> dict:
    """What versions a component: its ``info.name`` and ``info.version``, and its
    distribution's version (for a ``.py`` file plugin, the file's content hash)."""
    return {"name": cls.info.name, "version": str(cls.info.version),
            "distribution": distribution_version(cls)}


def _matcher_facts(spec: ComponentSpec) -> dict:
    """What a match cell's id records of its matcher (a name or a chain).

    Built-in matchers are versioned by shapebench's own version (as they always were, so
    their cell ids are unchanged); a chain with a plugin step also records every step's
    :func:`component_version`, so a new plugin version or an edited plugin file is a new
    cell, never a stale one.
    """
    facts = {"name": spec.name, "params": spec.params, "version": __version__}
    steps = [MATCHER_REGISTRY.resolve(part) for part in split_chain(spec.name)]
    if any(origin != "builtin" for _, _, origin in steps):
        facts["steps"] = [component_version(MATCHER_REGISTRY.get_class(part))
                          for part in split_chain(spec.name)]
    return facts


def _plugin_targets(registry, names: list[str]) -> dict[str, str]:
    """``name -> "module:Class"`` of the named plugins that are not built-ins (for workers)."""
    out = {}
    for name in names:
        key, target, origin = registry.resolve(name)
        if origin != "builtin":
            out[key] = target_string(target)
    return out


def _metric_facts(config: BenchmarkConfig) -> list[dict]:
    """Name, version and distribution of each configured metric (they enter cell ids)."""
    facts = []
    for name in config.metrics:
        cls = get_metric_class(name)
        facts.append({"name": name, "cells": cls.info.cells, "version": str(cls.info.version),
                      "distribution": distribution_version(cls)})
    return facts


# -- plan-time validation ----------------------------------------------------------------
class PlanError(ConfigError):
    """A configuration names an unknown component or parameter (found before any work)."""


def _keyword_names(obj: Any) -> tuple[list[str], bool]:
    """Keyword parameters of a class's ``__init__`` or a function, and whether it takes **kwargs."""
    fn = obj.__init__ if isinstance(obj, type) else obj
    params = inspect.signature(fn).parameters.values()
    names = [p.name for p in params if p.name != "self"
             and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    return names, any(p.kind == p.VAR_KEYWORD for p in params)


def _check_params(what: str, params: dict, allowed: list[str], open_ended: bool) -> None:
    unknown = sorted(set(params) - set(allowed))
    if unknown and not open_ended:
        hint = did_you_mean(unknown[0], allowed)
        raise PlanError(f"{what}: unknown parameter(s) {unknown}.{hint} (valid: {sorted(allowed)})")


def _load_target(target: str) -> Any:
    """The object a ``"module:attr"`` or ``"path/to/file.py:attr"`` target names."""
    module, attr = split_target(target)
    obj: Any = import_module(module, target)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _matcher_params(name: str) -> tuple[list[str], bool]:
    """Valid parameters of a matcher or chain (``"nn+zoomout"``); PlanError for unknown names.

    A chain takes each step's parameters plain (routed to every step that has them) and
    prefixed with the step's name (``"zoomout.k_end"``: that step only), as
    :func:`shapebench.matching.registry.make_matcher` does.
    """
    try:
        classes = resolve_matcher(name)
    except Exception as exc:  # noqa: BLE001 - unknown name, broken plugin: stop the run
        raise PlanError(f"matcher {name!r}: {exc}") from exc
    allowed: list[str] = []
    open_ended = False
    for cls in classes:
        names, var_kw = _keyword_names(cls)
        allowed += [n for n in names if n not in allowed]
        if len(classes) > 1:
            allowed += [f"{cls.info.name}.{n}" for n in names]
        open_ended = open_ended or var_kw
    return allowed, open_ended


def _check_schema(cls: Any, params: dict, where: str) -> None:
    """The values of ``params`` against the class's declared ``param_schema`` (types,
    ranges, choices); :class:`PlanError` naming the entry and the parameter."""
    schema = getattr(cls, "param_schema", {}) or {}
    try:
        cls.check_params({k: v for k, v in params.items() if k in schema}, where)
    except ParameterError as exc:
        raise PlanError(str(exc)) from None


def _check_component(kind: str, spec: ComponentSpec, get_class) -> None:
    """Load a descriptor or method class by name and check the spec's parameters against it."""
    try:
        cls = get_class(spec.name)
    except Exception as exc:  # noqa: BLE001 - unknown, missing requirement, broken plugin
        raise PlanError(f"{kind} {spec.label!r}: {exc}") from exc
    names, open_ended = _keyword_names(cls)
    _check_params(f"{kind} {spec.label!r} ({spec.name})", spec.params, names, open_ended)
    _check_schema(cls, spec.params, f"{kind} {spec.label!r} ({spec.name})")


def validate_config(config: BenchmarkConfig) -> None:
    """Resolve every name and check every parameter of ``config`` before any work.

    Datasets, descriptors (plugins included: register them first), matchers, methods
    and metrics must be known, and each ``params`` / ``options`` key must be a parameter
    of the component's constructor (or loader function).

    Raises
    ------
    PlanError
        Naming the component, the bad name or key, close matches and the valid ones.
    """
    for spec in config.datasets:
        known = is_target(spec.name) or spec.name in dataset_names()  # a target loads itself
        if spec.optional and not known:
            continue  # absent, not an error: the runner drops it (shapebench.run.availability)
        if not known:
            raise PlanError(f"dataset {spec.label!r}: unknown dataset {spec.name!r}"
                            f".{did_you_mean(spec.name, dataset_names())} "
                            f"(known: {', '.join(dataset_names())})")
        loader = _load_target(get_entry(spec.name).loader)
        names, open_ended = _keyword_names(loader)
        _check_params(f"dataset {spec.label!r} ({spec.name}) options", spec.options, names, open_ended)
    for spec in config.descriptors:
        _check_component("descriptor", spec, get_descriptor_class)
        if spec.weights:
            if not get_descriptor_class(spec.name).info.learned:
                raise PlanError(f"descriptor {spec.label!r} ({spec.name}) is not learned: it "
                                "has no weights to load (remove 'weights')")
            weights_facts(spec)  # the file must be there
    for spec in config.matchers:
        names, open_ended = _matcher_params(spec.name)
        _check_params(f"matcher {spec.label!r} ({spec.name})", spec.params, names, open_ended)
        for cls in resolve_matcher(spec.name):  # each step's values, plain or "step.param"
            step = {k.rpartition(".")[2]: v for k, v in spec.params.items()
                    if "." not in k or k.rpartition(".")[0] == cls.info.name}
            _check_schema(cls, step, f"matcher {spec.label!r} ({spec.name})")
    for spec in config.methods:
        _check_component("method", spec, get_method_class)
    for metric in config.metrics:
        try:
            get_metric_class(metric)
        except Exception as exc:  # noqa: BLE001 - unknown, missing requirement, broken plugin
            raise PlanError(f"metric {metric!r}: {exc}") from exc
    plain = {k: v for k, v in config.metric_params.items() if "." not in k}
    _check_params("metric_params", plain, sorted(metric_param_names(config.metrics)), False)
    for key in sorted(set(config.metric_params) - set(plain)):
        metric, _, param = key.partition(".")
        if metric not in config.metrics:
            raise PlanError(f"metric_params.{key}: {metric!r} is not one of the configured metrics "
                            f"{config.metrics}.{did_you_mean(metric, config.metrics)}")
        _check_params(f"metric_params of metric {metric!r}", {param: None},
                      get_metric_class(metric)._param_names(), False)


@dataclass
class Plan:
    """The cells and fits of a configuration, with their ids, versions and targets."""

    cells: list[CellSpec]
    fits: list[FitSpec]


def make_plan(config: BenchmarkConfig) -> Plan:
    """Cells and fits of the matrix, in a stable order.

    Loads every dataset (to hash the shapes and ground truth the cells read) and every
    descriptor class (for its versions); call :func:`validate_config` first for clear
    errors about unknown names.
    """
    data = _dataset_facts(config)
    versions = {"shapebench": __version__, "protocol": PROTOCOL_VERSION}
    metrics = _metric_facts(config)
    plugins = {"metrics": _plugin_targets(METRIC_REGISTRY, config.metrics),
               "methods": _plugin_targets(METHOD_REGISTRY, [m.name for m in config.methods]),
               "matchers": _plugin_targets(MATCHER_REGISTRY, [part for m in config.matchers
                                                              for part in split_chain(m.name)])}
    matchers = {m.label: _matcher_facts(m) for m in config.matchers}
    seeded_matchers = {m.label: make_matcher(m.name, **m.params).uses_seed()
                       for m in config.matchers}
    descriptors = {d.label: _descriptor_facts(d) for d in config.descriptors}
    weights = {d.label: weights_facts(d) for d in config.descriptors if d.weights}
    methods = {m.label: _method_facts(m) for m in config.methods}  # files hashed once
    fits: dict[str, FitSpec] = {}
    cells = []
    for ds, seed in ((ds, seed) for ds in config.datasets for seed in replicate_seeds(config)):
        source = config.fit_source(ds)
        regs = {"datasets": {ds.name: data[ds.label].registration,
                             source.name: data[source.label].registration}, "descriptors": {},
                **plugins}
        dataset_facts = {k: v for k, v in asdict(ds).items() if k not in ("matchers", "optional")
                         and not (k == "pair_list" and v is None)}  # ids as before without
        eval_facts = {"dataset": dataset_facts, "data": data[ds.label].eval_hash,
                      "seed": seed, "pair_seed": pair_seed(config),
                      "geodesic_method": config.geodesic_method,
                      "max_queries": config.max_queries, **versions}
        protocols = protocol_facts(config, ds)  # {} by default: the ids stay as they were
        for desc in config.descriptors:
            facts, desc_reg, learned = descriptors[desc.label]
            cell_regs = {**regs, "descriptors": desc_reg}
            fit_id = None
            if desc.label in weights:  # a saved model: loaded, never fitted
                facts = {**facts, "weights": weights[desc.label]}
            elif learned:
                fit_facts = {"data": data[source.label].train_hash, "descriptor": facts,
                             "seed": seed, "shapebench": __version__}
                fit_id = f"{_slug(desc.name)}__{_digest(fit_facts, 16)}"
                fits.setdefault(fit_id, FitSpec(source.label, desc.label, fit_id, fit_facts,
                                                cell_regs, seed))
            fit = asdict(fits[fit_id]) if fit_id else None
            base = {**eval_facts, "descriptor": facts, "fit_id": fit_id,
                    "metrics": metrics, "metric_params": config.metric_params}
            cid = f"{_slug(ds.label)}__{_slug(desc.label)}__desc__{_digest(base)}"
            cells.append(CellSpec("descriptor", ds.label, desc.label, "-", cid, base, fit_id,
                                  cell_regs, source.label, fit, seed))
            for matcher in config.matchers:
                if any(m is not None and matcher.label not in m for m in (ds.matchers, desc.matchers)):
                    continue  # not one of the entry's pipelines
                payload = {**base, "matcher": matchers[matcher.label], **protocols}
                cid = f"{_slug(ds.label)}__{_slug(desc.label)}__{_slug(matcher.label)}__{_digest(payload)}"
                seeded = (learned or takes_seed(get_descriptor_class(desc.name))
                          or seeded_matchers[matcher.label])
                cells.append(CellSpec("match", ds.label, desc.label, matcher.label, cid, payload,
                                      fit_id, cell_regs, source.label, fit, seed,
                                      maps_seeded=seeded))
        for method in config.methods:
            payload = {**eval_facts, "train_data": data[source.label].train_hash,
                       "method": methods[method.label], "metrics": metrics,
                       "metric_params": config.metric_params, **protocols}
            cid = f"{_slug(ds.label)}__{_slug(method.label)}__method__{_digest(payload)}"
            cells.append(CellSpec("method", ds.label, "-", method.label, cid, payload, None, regs,
                                  source.label, seed=seed))
    return Plan(cells, list(fits.values()))


def plan_cells(config: BenchmarkConfig) -> list[CellSpec]:
    """Every cell of the matrix, in a stable order (see :func:`make_plan`)."""
    return make_plan(config).cells


def plan_fits(config: BenchmarkConfig) -> list[FitSpec]:
    """The learned descriptors to fit, one per (training data, descriptor configuration)."""
    return make_plan(config).fits


__all__ = ["PROTOCOL_VERSION", "PlanError", "validate_config", "CellSpec", "FitSpec", "Plan",
           "replicate_seeds", "weights_facts",
           "make_plan", "plan_cells", "plan_fits", "distribution_version", "records_hash"]
