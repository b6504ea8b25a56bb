"""The benchmark-matrix runner: plan cells, fit learned parts once, run cells, collect tables.

A run is a list of independent *cells*, each written atomically to the run directory
(:mod:`shapebench.results`), so re-running skips finished cells, a killed run resumes,
and ``overwrite=True`` recomputes everything. Three kinds of cell:

``descriptor``  (dataset, descriptor): descriptor-only metrics, CMC and ROC, plus the
                similarity-map arrays of the first pair (the paper's Fig. 5).
``match``       (dataset, descriptor, matcher): the matcher's correspondences and their
                geodesic-error curves (Figs. 7 and 9).
``method``      (dataset, method): an end-to-end baseline (``rf``, ``cn``) fitted on the
                training split and scored with the same geodesic-error curves (Fig. 8).

Learned descriptors are fitted before the cells that need them, once per (dataset or
transfer source, descriptor configuration), and saved under ``RUN_DIR/models``.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import inspect
import json
import logging
import os
import platform
import re
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from shapebench._version import __version__
from shapebench.config import (
    BenchmarkConfig,
    ComponentSpec,
    ConfigError,
    DatasetSpec,
    config_from_dict,
)
from shapebench.parallel import available_cores, run_tasks, threads_per_job
from shapebench.plugins import did_you_mean
from shapebench.results import (
    RunDirError,
    RunResults,
    cell_problem,
    consolidate,
    finished_cells,
    load_run,
    write_json_atomic,
)

logger = logging.getLogger(__name__)


#: Bump when what a cell computes from its inputs changes (evaluate.py / protocol.py):
#: it enters every cell id, so old cells are recomputed instead of reused.
PROTOCOL_VERSION = 2


@dataclass(frozen=True)
class CellSpec:
    """One cell of the matrix (labels refer to the configuration's entries).

    ``provenance`` is what the cell id was hashed from besides the configuration: the
    content hashes of the data it reads, the shapebench and protocol versions, and each
    component's version (recorded in ``cell.json`` and checked on resume). ``fit_id`` is
    the learned fit the cell needs, if any; ``registrations`` the plugins it needs, as
    importable targets, so that spawned and Dask workers can load them.
    """

    kind: str  # "descriptor" | "match" | "method"
    dataset: str
    descriptor: str  # descriptor label, "-" for methods
    matcher: str  # matcher or method label, "-" for descriptor cells
    cell_id: str
    provenance: dict = field(default_factory=dict, compare=False, hash=False)
    fit_id: str | None = None
    registrations: dict = field(default_factory=dict, compare=False, hash=False)


@dataclass(frozen=True)
class FitSpec:
    """A learned descriptor to fit on a dataset's training split.

    ``fit_id`` is hashed from what the fit reads only (training and validation shapes'
    and ground truth's content hashes, the descriptor's name, params and versions, the
    seed): evaluation options never enter it, so identical fits share one id across
    run directories (and are reused through the cache).
    """

    dataset: str  # the dataset label whose training split is used
    descriptor: str
    fit_id: str
    provenance: dict = field(default_factory=dict, compare=False, hash=False)
    registrations: dict = field(default_factory=dict, compare=False, hash=False)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "x"


def _digest(payload: Any, n: int = 10) -> str:
    return hashlib.sha1(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:n]


def find_by_label(items: list, label: str):
    """The dataset/descriptor/matcher spec with this label (KeyError if none)."""
    for item in items:
        if item.label == label:
            return item
    raise KeyError(label)


def fit_source(config: BenchmarkConfig, dataset: DatasetSpec) -> DatasetSpec:
    """The dataset whose training split fits learned parts for ``dataset`` (transfer)."""
    return find_by_label(config.datasets, dataset.fit_on) if dataset.fit_on else dataset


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


@dataclass
class _DatasetFacts:
    eval_hash: str  # the evaluation pairs and every record they read
    train_hash: str  # the training and validation records (what fits read)
    registration: dict  # how a worker registers the dataset's name


def _dataset_facts(config: BenchmarkConfig) -> dict[str, _DatasetFacts]:
    """Load each dataset once and hash what its cells and fits read."""
    from shapebench.datasets.registry import get_entry
    from shapebench.evaluate import load_dataset_spec

    facts = {}
    for spec in config.datasets:
        dataset = load_dataset_spec(spec)
        pairs = dataset.pairs(split=spec.split, mode=spec.pairs, n=spec.n_pairs, seed=config.seed)
        names = sorted({name for pair in pairs for name in pair})
        eval_hash = _digest({"pairs": pairs, "records": records_hash([dataset[n] for n in names])}, 16)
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
    from shapebench.descriptors.registry import get_descriptor_class, resolve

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


def _method_facts(spec: ComponentSpec) -> dict:
    from shapebench.matching.template_classifiers import METHODS

    cls = METHODS.get(spec.name)
    return {"name": spec.name, "params": spec.params,
            "version": str(getattr(cls, "version", "1")),
            "distribution": distribution_version(cls) if cls is not None else "unknown"}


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
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _matcher_params(name: str) -> tuple[list[str], bool]:
    """Valid parameters of a matcher or chain (``"nn+zoomout"``); PlanError for unknown names."""
    from shapebench.matching.registry import resolve_matcher

    try:
        classes = resolve_matcher(name)
    except Exception as exc:  # noqa: BLE001 - unknown name, broken plugin: stop the run
        raise PlanError(f"matcher {name!r}: {exc}") from exc
    allowed: list[str] = []
    open_ended = False
    for cls in classes:
        names, var_kw = _keyword_names(cls)
        allowed += names
        open_ended = open_ended or var_kw
    return allowed, open_ended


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
    from shapebench.config import METHODS, METRIC_PARAM_KEYS, METRICS
    from shapebench.datasets.registry import dataset_names, get_entry
    from shapebench.descriptors.registry import get_descriptor_class

    for spec in config.datasets:
        if spec.name not in dataset_names():
            raise PlanError(f"dataset {spec.label!r}: unknown dataset {spec.name!r}"
                            f".{did_you_mean(spec.name, dataset_names())} "
                            f"(known: {', '.join(dataset_names())})")
        loader = _load_target(get_entry(spec.name).loader)
        names, open_ended = _keyword_names(loader)
        _check_params(f"dataset {spec.label!r} ({spec.name}) options", spec.options, names, open_ended)
    for spec in config.descriptors:
        try:
            cls = get_descriptor_class(spec.name)
        except Exception as exc:  # noqa: BLE001 - unknown, missing requirement, broken plugin
            raise PlanError(f"descriptor {spec.label!r}: {exc}") from exc
        names, open_ended = _keyword_names(cls)
        _check_params(f"descriptor {spec.label!r} ({spec.name})", spec.params, names, open_ended)
    for spec in config.matchers:
        names, open_ended = _matcher_params(spec.name)
        _check_params(f"matcher {spec.label!r} ({spec.name})", spec.params, names, open_ended)
    for spec in config.methods:
        from shapebench.matching.template_classifiers import METHODS as METHOD_CLASSES

        if spec.name not in METHODS or spec.name not in METHOD_CLASSES:
            raise PlanError(f"unknown method {spec.name!r}.{did_you_mean(spec.name, list(METHODS))} "
                            f"(known: {sorted(METHODS)})")
        names, open_ended = _keyword_names(METHOD_CLASSES[spec.name])
        _check_params(f"method {spec.label!r} ({spec.name})", spec.params, names, open_ended)
    for metric in config.metrics:
        if metric not in METRICS:
            raise PlanError(f"unknown metric {metric!r}.{did_you_mean(metric, list(METRICS))} "
                            f"(known: {list(METRICS)})")
    _check_params("metric_params", config.metric_params, list(METRIC_PARAM_KEYS), False)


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
    descriptors = {d.label: _descriptor_facts(d) for d in config.descriptors}
    fits: dict[str, FitSpec] = {}
    cells = []
    for ds in config.datasets:
        source = fit_source(config, ds)
        regs = {"datasets": {ds.name: data[ds.label].registration,
                             source.name: data[source.label].registration}, "descriptors": {}}
        eval_facts = {"dataset": asdict(ds), "data": data[ds.label].eval_hash,
                      "seed": config.seed, "geodesic_method": config.geodesic_method,
                      "max_queries": config.max_queries, **versions}
        for desc in config.descriptors:
            facts, desc_reg, learned = descriptors[desc.label]
            cell_regs = {**regs, "descriptors": desc_reg}
            fit_id = None
            if learned:
                fit_facts = {"data": data[source.label].train_hash, "descriptor": facts,
                             "seed": config.seed, "shapebench": __version__}
                fit_id = f"{_slug(desc.name)}__{_digest(fit_facts, 16)}"
                fits.setdefault(fit_id, FitSpec(source.label, desc.label, fit_id, fit_facts,
                                                cell_regs))
            base = {**eval_facts, "descriptor": facts, "fit_id": fit_id,
                    "metrics": config.metrics, "metric_params": config.metric_params}
            cid = f"{_slug(ds.label)}__{_slug(desc.label)}__desc__{_digest(base)}"
            cells.append(CellSpec("descriptor", ds.label, desc.label, "-", cid, base, fit_id,
                                  cell_regs))
            for matcher in config.matchers:
                payload = {**base, "matcher": {"name": matcher.name, "params": matcher.params,
                                               "version": __version__}}
                cid = f"{_slug(ds.label)}__{_slug(desc.label)}__{_slug(matcher.label)}__{_digest(payload)}"
                cells.append(CellSpec("match", ds.label, desc.label, matcher.label, cid, payload,
                                      fit_id, cell_regs))
        for method in config.methods:
            payload = {**eval_facts, "train_data": data[source.label].train_hash,
                       "method": _method_facts(method)}
            cid = f"{_slug(ds.label)}__{_slug(method.label)}__method__{_digest(payload)}"
            cells.append(CellSpec("method", ds.label, "-", method.label, cid, payload, None, regs))
    return Plan(cells, list(fits.values()))


def plan_cells(config: BenchmarkConfig) -> list[CellSpec]:
    """Every cell of the matrix, in a stable order (see :func:`make_plan`)."""
    return make_plan(config).cells


def plan_fits(config: BenchmarkConfig) -> list[FitSpec]:
    """The learned descriptors to fit, one per (training data, descriptor configuration)."""
    return make_plan(config).fits


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def machine_info() -> dict[str, Any]:
    from shapebench.info import package_versions

    info: dict[str, Any] = {"hostname": socket.gethostname(), "platform": platform.platform(),
                            "python": platform.python_version(), "cores": available_cores(),
                            "processor": platform.processor() or platform.machine()}
    info["packages"] = package_versions()
    try:
        import torch

        info["cuda"] = torch.cuda.is_available()
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        info["cuda"] = False
    return info


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _normalised(payload: Any) -> Any:
    return json.loads(json.dumps(payload, sort_keys=True, default=str))


def _reusable(run_dir: Path, cell: CellSpec, info: dict | None) -> bool | str:
    """``True`` when a finished cell can be reused, else why not (``False``: not finished).

    A cell is reused only when it finished ``ok``, records the provenance it was planned
    with (data hashes and versions) and its files match their checksums; otherwise it is
    recomputed, with a warning saying why.
    """
    if info is None or info.get("status") != "ok":
        return False
    problem = cell_problem(run_dir / "cells" / cell.cell_id, info)
    if problem is None and info.get("provenance") != _normalised(cell.provenance):
        problem = "recorded data hashes or versions differ from the plan"
    if problem is None:
        return True
    logger.warning("cell %s is not reusable (%s): recomputing it", cell.cell_id, problem)
    return problem


class RunDirLocked(RunDirError):
    """Another run holds the run directory's lock."""


@contextlib.contextmanager
def run_dir_lock(run_dir: Path, timeout: float | None = 0) -> Iterator[None]:
    """Hold ``RUN_DIR/.lock`` for the duration of a run.

    Parameters
    ----------
    timeout : float or None
        Seconds to wait for another run to finish; ``0`` fails at once, ``None`` waits
        as long as it takes.

    Raises
    ------
    RunDirLocked
        The lock is held by another run (the message names it).
    """
    from filelock import FileLock, Timeout

    run_dir.mkdir(parents=True, exist_ok=True)
    lock = FileLock(str(run_dir / ".lock"))
    owner_path = run_dir / ".lock.owner"
    try:
        lock.acquire(timeout=-1 if timeout is None else timeout)
    except Timeout:
        try:
            owner = json.loads(owner_path.read_text())
            who = f"pid {owner['pid']} on {owner['host']}, started {owner['started']}"
        except (OSError, ValueError, KeyError):
            who = "another process"
        raise RunDirLocked(f"{run_dir} is in use by another shapebench run ({who}); wait for it "
                           "to finish, use another --out, or pass --wait to wait for it") from None
    try:
        write_json_atomic(owner_path, {"pid": os.getpid(), "host": socket.gethostname(),
                                       "started": _now()})
        yield
    finally:
        lock.release()


def run_benchmark(config: BenchmarkConfig, run_dir: str | Path, *, overwrite: bool = False,
                  jobs: int | None = None, scheduler: str | None = None,
                  progress: bool = True, cell_timeout: float | None = None,
                  lock_timeout: float | None = 0) -> RunResults:
    """Run (or resume) the benchmark matrix of ``config`` into ``run_dir``.

    Parameters
    ----------
    config : BenchmarkConfig
    run_dir : path
        Created if needed. Finished cells found there are skipped unless ``overwrite``.
    jobs : int, optional
        Local worker processes (default: ``config.jobs``); each caps its threads so that
        ``jobs x threads <= cores``.
    scheduler : str, optional
        Dask scheduler address, or ``"local"`` for an in-process Dask cluster.
        Plugins (``config.plugins``, entry points, run-time registrations) reach the
        workers as importable targets recorded in the plan.
    cell_timeout : float, optional
        Seconds a cell may run (default: ``config.cell_timeout``); a cell past it, or
        whose worker process dies, becomes an error row with the cause and the other
        cells go on. With a timeout, cells run in worker processes even for ``jobs=1``.
        Applies to local workers (not to ``scheduler``) and to cells, not to the fits
        run before them.
    lock_timeout : float or None
        Seconds to wait when another run holds ``run_dir`` (see :func:`run_dir_lock`);
        ``0`` (default) raises :class:`RunDirLocked` at once, ``None`` waits.

    Raises
    ------
    PlanError
        An unknown component name or parameter (:func:`validate_config`), before any work.
    RunDirLocked
        Another run holds ``run_dir``.

    Returns
    -------
    RunResults
        The run's tables (also written as parquet files in ``run_dir``). ``run.json``
        lists the planned ``cells`` and the ``failed_cells`` (status ``"error"``).
    """
    from shapebench.descriptors.registry import register_plugin

    for target in config.plugins:  # the plan records them as targets for the workers
        register_plugin(target)
    validate_config(config)  # unknown names and parameters stop the run before any work
    run_dir = Path(run_dir)
    with run_dir_lock(run_dir, lock_timeout):
        return _run_locked(config, run_dir, overwrite, jobs, scheduler, progress, cell_timeout)


def _run_locked(config: BenchmarkConfig, run_dir: Path, overwrite: bool, jobs: int | None,
                scheduler: str | None, progress: bool, cell_timeout: float | None) -> RunResults:
    from tqdm.auto import tqdm

    from shapebench.evaluate import (
        clear_dataset_cache,
        execute_cell,
        execute_fit,
        write_failed_cell,
    )

    t0 = time.perf_counter()
    clear_dataset_cache()  # plan from the data as it is now, not as an earlier run saw it
    jobs = jobs or config.jobs
    scheduler = scheduler or config.scheduler
    cell_timeout = cell_timeout or config.cell_timeout
    config_dict = config.to_dict()
    meta_path = run_dir / "run.json"
    previous = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    if previous and previous.get("config") != json.loads(json.dumps(config_dict, default=str)):
        logger.warning("%s holds a run of another configuration; cells are keyed by their "
                       "own parameters, so only matching cells are reused", run_dir)
    meta = {
        "shapebench": __version__, "config": config_dict, "seed": config.seed,
        "started": previous.get("started", _now()) if not overwrite else _now(),
        "resumed": bool(previous) and not overwrite, "finished": None,
        "git_commit": git_commit(), "machine": machine_info(),
        "jobs": jobs, "threads_per_job": threads_per_job(jobs), "scheduler": scheduler,
    }
    write_json_atomic(meta_path, meta)

    plan = make_plan(config)
    cells = plan.cells
    meta["cells"] = [c.cell_id for c in cells]
    write_json_atomic(meta_path, meta)
    fits_by_id = {f.fit_id: f for f in plan.fits}
    done = {} if overwrite else finished_cells(run_dir)
    todo = [c for c in cells if _reusable(run_dir, c, done.get(c.cell_id)) is not True]
    logger.info("%d cells, %d finished, %d to run", len(cells), len(cells) - len(todo), len(todo))

    # Fit the learned descriptors that unfinished cells need (each once).
    wanted = {c.fit_id for c in todo if c.fit_id}
    fit_tasks = [(config_dict, asdict(f), str(run_dir), overwrite) for f in plan.fits
                 if f.fit_id in wanted]
    if fit_tasks:
        bar = tqdm(total=len(fit_tasks), desc="fit", disable=not progress)
        for task, _, exc in run_tasks(execute_fit, fit_tasks, jobs=jobs, scheduler=scheduler):
            if exc is not None:  # recorded by the cells that need the model
                logger.error("fitting %s failed: %s", task[1]["fit_id"], exc)
            bar.update()
        bar.close()

    bar = tqdm(total=len(todo), desc="cells", disable=not progress)
    cell_tasks = [(config_dict, {**asdict(c), "fit": asdict(fits_by_id[c.fit_id]) if c.fit_id else None},
                   str(run_dir)) for c in todo]
    to_run = {c.cell_id for c in todo}
    status = {c.cell_id: "ok" for c in cells if c.cell_id not in to_run}
    for task, result, exc in run_tasks(execute_cell, cell_tasks, jobs=jobs, scheduler=scheduler,
                                       timeout=cell_timeout):
        cell_id = task[1]["cell_id"]
        if exc is not None:  # the worker died, timed out, or the cell crashed while writing
            result = write_failed_cell(config_dict, task[1], str(run_dir), exc)
        elif result and result.get("status") != "ok":
            logger.warning("cell %s: %s", cell_id, result.get("status"))
        status[cell_id] = (result or {}).get("status", "error")
        bar.update()
    bar.close()

    failed = sorted(cid for cid, value in status.items() if value != "ok")
    meta["failed_cells"] = failed
    if failed:
        logger.warning("%d of %d cells failed (see errors.parquet in %s)", len(failed), len(cells),
                       run_dir)
    consolidate(run_dir, only=set(meta["cells"]))
    meta["finished"] = _now()
    meta["wall_seconds"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(meta_path, meta)
    return load_run(run_dir)


def run_from_dict(data: dict, run_dir: str | Path, **kwargs: Any) -> RunResults:
    """:func:`run_benchmark` from a plain configuration mapping."""
    return run_benchmark(config_from_dict(data), run_dir, **kwargs)


__all__ = ["PROTOCOL_VERSION", "PlanError", "validate_config", "RunDirLocked", "run_dir_lock",
           "CellSpec", "FitSpec", "Plan", "make_plan", "plan_cells", "plan_fits",
           "run_benchmark", "run_from_dict", "ComponentSpec", "DatasetSpec"]
