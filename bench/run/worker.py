"""The worker: the only entry points the executors call (in process, spawned pool, Dask).

:func:`execute_fit`, :func:`execute_cell` and :func:`write_failed_cell` take plain,
picklable arguments (the configuration as a dict, the planned cell or fit as a dict,
the run directory as a string), so they run in this process, a local worker process or
on a Dask worker alike. A cell carries what the plan resolved for it: its fit (if any),
the dataset its learned parts are trained on, and the plugins to register.

A cell never raises: a failure (a broken plugin, a bad mesh) becomes a row of the
``errors`` table and the cell is written with status ``"error"``; rows already computed
for earlier pairs are kept.
"""

from __future__ import annotations

import inspect
import json
import logging
import shutil
import tempfile
import time
import traceback
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from filelock import FileLock

from shapebench.core.paths import confined_path, follow_umask
from shapebench.core.plugins import UnknownPluginError
from shapebench.datasets.base import global_template_correspondences
from shapebench.datasets.registry import dataset_names, register_dataset
from shapebench.descriptors.registry import (
    UnknownDescriptorError,
    get_descriptor_class,
    make_descriptor,
    register_descriptor,
    resolve,
)
from shapebench.evaluation import cell as protocol
from shapebench.evaluation import stages as protocol_runs
from shapebench.evaluation.config import BenchmarkConfig, ComponentSpec, DatasetSpec
from shapebench.evaluation.methods import REGISTRY as METHOD_REGISTRY
from shapebench.evaluation.metrics import REGISTRY as METRIC_REGISTRY
from shapebench.evaluation.pair import load_dataset_spec
from shapebench.evaluation.seeds import component_params, pair_seed, replicate_seeds
from shapebench.evaluation.timings import CPU_TIME, Timings, fit_timing_rows, uses_cuda
from shapebench.geometry.cache import default_cache_dir
from shapebench.geometry.jsonable import jsonable
from shapebench.matching.registry import REGISTRY as MATCHER_REGISTRY
from shapebench.run.results import (
    checksum_problem,
    folder_checksums,
    replace_dir,
    write_cell,
    write_json_atomic,
)
from shapebench.run.tasks import CellSpec, FitSpec

logger = logging.getLogger(__name__)

# -- fits ----------------------------------------------------------------------------
def _model_dir(run_dir: Path, fit_id: str) -> Path:
    return run_dir / "models" / fit_id


def _load_fitted(cls, params: dict, path: Path):
    """Load a saved learned descriptor, whether ``load`` is a classmethod or a method."""
    loader = inspect.getattr_static(cls, "load", None)
    if isinstance(loader, (classmethod, staticmethod)):
        return cls.load(path)
    instance = cls(**params)
    result = instance.load(path)
    return result if result is not None else instance


def load_fitted_model(cls, params: dict, folder: Path, info: dict):
    """The model a ``fit.json`` names, confined to its folder and checked against its hash.

    ``info["model_file"]`` must be a relative name inside ``folder`` (the fit's folder in
    the run directory); the loaded model's ``weights_hash()`` must equal the recorded
    ``info["weights_hash"]``, so a swapped or edited model file is refused.
    """
    where = f"{folder / 'fit.json'}: model_file"
    path = confined_path(folder, info.get("model_file", "model"), where)
    model = _load_fitted(cls, params, path)
    recorded = info.get("weights_hash")
    if recorded is not None and model.weights_hash() != recorded:
        raise ValueError(f"{path}: the model's weights hash {model.weights_hash()} differs from "
                         f"the {recorded} recorded in {folder / 'fit.json'}; the model file was "
                         "replaced or edited (delete the folder to refit)")
    return model


def install_registrations(registrations: dict | None) -> None:
    """Register, in this (worker) process, the plugins a planned cell or fit needs.

    ``registrations`` is what the plan recorded: ``{"datasets": {name: entry},
    "descriptors": {name: "module:Class"}, "metrics": {...}, "methods": {...}}``. Names
    already known here are left alone, so built-ins and entry points are unaffected;
    names registered at run time in the planning process (``--plugin``,
    ``register_dataset``, ``register_metric``) become known.
    """
    registrations = registrations or {}
    known = set(dataset_names())
    for name, entry in registrations.get("datasets", {}).items():
        if name not in known:
            register_dataset(name, entry["loader"], entry.get("summary", ""), entry.get("locate"),
                             **entry.get("defaults", {}))
    for name, target in registrations.get("descriptors", {}).items():
        try:
            resolve(name)
        except UnknownDescriptorError:
            register_descriptor(name, target)
    for kind, registry in (("metrics", METRIC_REGISTRY), ("methods", METHOD_REGISTRY),
                           ("matchers", MATCHER_REGISTRY)):
        for name, target in registrations.get(kind, {}).items():
            try:
                registry.resolve(name)
            except UnknownPluginError:
                registry.register(name, target)


def shared_fit_dir(fit_id: str) -> Path | None:
    """Where the cache keeps a fit for other run directories (``None``: cache disabled)."""
    root = default_cache_dir()
    return None if root is None else root / "fits" / fit_id


def fit_problem(folder: Path, fit_id: str) -> str | None:
    """Why ``folder`` does not hold a verified fit ``fit_id``, or ``None`` when it does."""
    path = folder / "fit.json"
    if not path.is_file():
        return f"{path}: missing"
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return f"{path}: unreadable ({exc})"
    if info.get("fit_id") != fit_id:
        return f"{path}: records fit {info.get('fit_id')!r}, not {fit_id!r}"
    if not info.get("files"):
        return f"{path}: no checksums (written by an older shapebench)"
    return checksum_problem(folder, info["files"])


def _copy_fit(source: Path, destination: Path) -> None:
    """Copy a fit folder atomically (a temp copy beside ``destination``, then a rename)."""
    destination.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{destination.name}-", dir=destination.parent))
    follow_umask(tmp, directory=True)
    try:
        shutil.copytree(source, tmp, dirs_exist_ok=True)
        replace_dir(tmp, destination)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def find_fit(fit_id: str, run_dir: Path) -> dict | None:
    """``fit.json`` of a verified fit in ``run_dir/models`` (copied there from the cache's
    verified copy when only that exists), else ``None``; never fits."""
    folder = _model_dir(run_dir, fit_id)
    if fit_problem(folder, fit_id) is None:
        return json.loads((folder / "fit.json").read_text())
    shared = shared_fit_dir(fit_id)
    if shared is not None and fit_problem(shared, fit_id) is None:
        _copy_fit(shared, folder)
        logger.info("fit %s reused from %s", fit_id, shared)
        return json.loads((folder / "fit.json").read_text())
    return None


def fit_is_ready(fit_id: str, run_dir: Path) -> bool:
    """Whether a verified fit ``fit_id`` is in ``run_dir/models`` or in the cache (so that
    :func:`execute_fit` only copies it); nothing is copied or fitted."""
    if fit_problem(_model_dir(run_dir, fit_id), fit_id) is None:
        return True
    shared = shared_fit_dir(fit_id)
    return shared is not None and fit_problem(shared, fit_id) is None


def execute_fit(config: BenchmarkConfig, fit: FitSpec, run_dir: str, overwrite: bool = False
                ) -> dict:
    """Fit one learned descriptor on its training split and save it under ``models/``.

    An existing ``models/<fit_id>`` is returned only when its ``fit.json`` names this
    fit and its files match their checksums; otherwise (logged) the fit is copied from
    the cache (``<cache>/fits/<fit_id>``, shared by all run directories) when a verified
    copy is there, else computed and stored in both places. A file lock per fit id makes
    concurrent runs wait for one fit instead of fitting twice.

    Returns the fit's record (``fit.json``); one that was found rather than fitted here
    carries ``"reused": True`` besides (not written to the file).
    """
    install_registrations(fit.registrations)
    run_dir = Path(run_dir)
    fit_id = fit.fit_id
    folder = _model_dir(run_dir, fit_id)
    if not overwrite:
        problem = fit_problem(folder, fit_id)
        if problem is None:
            return {**json.loads((folder / "fit.json").read_text()), "reused": True}
        if folder.exists():
            logger.warning("fit %s in %s is not usable (%s): refitting", fit_id, run_dir, problem)
    shared = shared_fit_dir(fit_id)
    lock_dir = (shared.parent if shared is not None else folder.parent) / ".locks"
    lock_dir.mkdir(parents=True, exist_ok=True)
    with FileLock(str(lock_dir / f"{fit_id}.lock")):
        if not overwrite:  # another process of this run made it, or the cache holds it
            found = find_fit(fit_id, run_dir)
            if found is not None:
                return {**found, "reused": True}
        dataset_spec = config.dataset(fit.dataset)
        desc_spec = config.component("descriptors", fit.descriptor)
        dataset = load_dataset_spec(dataset_spec)
        descriptor = make_descriptor(desc_spec.name, **seeded(desc_spec, fit.seed))
        train = dataset.split(dataset_spec.train_split)
        val = dataset.split(dataset_spec.val_split) if dataset.splits.get(dataset_spec.val_split) else []
        # one template space over all groups (classes), so mixed-class training is well defined
        corr = global_template_correspondences(train + val)
        kwargs: dict[str, Any] = {}
        if val and descriptor.fit_takes_validation:
            kwargs["val_shapes"] = [r.shape for r in val]
            kwargs["val_correspondences"] = corr[len(train):]
        t0, c0 = time.perf_counter(), time.process_time()
        descriptor.fit([r.shape for r in train], corr[:len(train)], **kwargs)
        seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0
        record = descriptor.fit_record()  # declared by the descriptor, never sniffed
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{fit_id}-", dir=folder.parent))
        follow_umask(tmp, directory=True)
        try:
            saved = descriptor.save(tmp / "model")  # may add a suffix; returns what it wrote
            model_file = Path(saved).name if saved is not None else "model"
            info = {"fit_id": fit_id, "model_file": model_file, "dataset": fit.dataset,
                    "descriptor": fit.descriptor, "provenance": fit.provenance,
                    "seconds": seconds, "cpu_seconds": cpu_seconds, "n_train": len(train),
                    "seed": fit.seed,
                    "train_shapes": [r.name for r in train],
                    "val_shapes": [r.name for r in val] if "val_shapes" in kwargs else [],
                    "weights_hash": descriptor.weights_hash(),
                    "history": record.history, "metadata": record.metadata,
                    "files": folder_checksums(tmp)}
            write_json_atomic(tmp / "fit.json", info)
            replace_dir(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if shared is not None:
            try:
                _copy_fit(folder, shared)
            except OSError as exc:  # the run's own copy is enough to go on
                logger.warning("could not store fit %s in the cache (%s)", fit_id, exc)
    return info


def seeded(spec: ComponentSpec, seed: int) -> dict[str, Any]:
    """``spec.params`` with the component seed (:mod:`shapebench.evaluation.seeds`) of a descriptor."""
    return component_params(get_descriptor_class(spec.name), spec.params, seed)


def build_descriptor(config: BenchmarkConfig, dataset_spec: DatasetSpec, desc_spec: ComponentSpec,
                     run_dir: Path, fit: dict | None = None):
    """A ready-to-compute descriptor: built-in/hand-crafted, or a learned one loaded from
    ``models/``. The cell never fits: the run's fit tasks (:func:`execute_fit`) come first,
    and a fit that is not there failed (its error is the run's)."""
    cls = get_descriptor_class(desc_spec.name)
    if not cls.info.learned:
        return cls(**desc_spec.params), None
    if desc_spec.weights:  # a saved model named by the configuration: loaded, not fitted
        path = Path(str(desc_spec.weights)).expanduser().resolve()
        return _load_fitted(cls, desc_spec.params, path), None
    if fit is None:
        raise RuntimeError(f"no fit planned for {desc_spec.label} on {dataset_spec.label}")
    info = find_fit(fit["fit_id"], run_dir)
    if info is None:
        raise RuntimeError(f"the fit {fit['fit_id']} of {desc_spec.label} on {fit['dataset']} "
                           "is not there: its fit task failed or did not run (see the run's "
                           "log); the cell loads fits, it does not make them")
    folder = _model_dir(run_dir, fit["fit_id"])
    return load_fitted_model(cls, desc_spec.params, folder, info), info


# -- the cell -------------------------------------------------------------------------
def _cell_state(config: BenchmarkConfig, cell: CellSpec, run_dir: Path, rows: dict[str, list[dict]],
                timings: Timings, extra: dict[str, Any], stage: list[str]):
    """Load a cell's dataset and pairs and build what it evaluates with.

    Returns ``(dataset, pairs, state, params)``: the dataset, the entry's evaluation pairs,
    the :class:`~shapebench.evaluation.cell.CellState` and the descriptor's or method's
    parameters. ``stage[0]`` follows the step being done (for the error row of a
    failure); the fit's record, if any, goes into ``extra["fit"]``.
    """
    pairs_seed = pair_seed(config)  # the evaluation pairs are the same in every replicate
    seed = int(cell.seed)  # the replicate seed: what components get
    dataset_spec = config.dataset(cell.dataset)
    stage[0] = "dataset"
    dataset = load_dataset_spec(dataset_spec)
    pairs = protocol_runs.entry_pairs(config, dataset, dataset_spec)
    if not pairs:
        raise ValueError(f"dataset {dataset_spec.label}: no evaluation pairs in split "
                         f"{dataset_spec.split!r}")
    descriptor = matcher = method = None
    cuda = False
    stage[0] = "descriptor_fit"
    if cell.kind == "method":
        method_spec = config.component("methods", cell.matcher)
        train_spec = config.dataset(cell.train_dataset)
        train = load_dataset_spec(train_spec).split(train_spec.train_split)
        method = protocol.fit_method(method_spec, train, seed, timings)
        params = method_spec.params
    else:
        desc_spec = config.component("descriptors", cell.descriptor)
        descriptor, fit_info = build_descriptor(config, dataset_spec, desc_spec, run_dir,
                                                cell.fit)
        params = desc_spec.params
        cuda = uses_cuda(descriptor)
        if fit_info:
            timings.rows.extend(fit_timing_rows(fit_info))
            extra["fit"] = fit_info
        if cell.kind == "match":
            matcher = config.component("matchers", cell.matcher)
    stage[0] = "metrics"
    state = protocol.CellState(
        config=config, dataset_spec=dataset_spec, kind=cell.kind, label=cell.matcher,
        timings=timings, rows=rows, metrics=protocol.metrics_for(config, cell.kind, seed),
        descriptor=descriptor, cuda=cuda, matcher=matcher, method=method,
        query_seed=pairs_seed, seed=seed)
    return dataset, pairs, state, params


def execute_cell(config: BenchmarkConfig, cell: CellSpec, run_dir: str) -> dict:
    """Run one cell and write it to ``RUN_DIR/cells/<cell_id>``; never raises.

    A cell whose pairs were matched by shards first (``cell.map_shards``, see
    :func:`execute_map_shard`) reads their maps and adds their ``timings`` rows
    (``cell.shard_timings``, each with its ``shard``) to its own; without
    ``export_maps`` it then removes the shards' maps folder.
    """
    install_registrations(cell.registrations)
    run_dir = Path(run_dir)
    rows: dict[str, list[dict]] = {"scores": [], "curves": [], "pairs": [], "timings": [],
                                   "errors": []}
    timings = Timings()
    stage = ["setup"]
    status = "ok"
    extra: dict[str, Any] = {}
    context = None
    sharded = int(cell.map_shards) > 1
    t_cell, c_cell = time.perf_counter(), time.process_time()
    try:
        dataset, pairs, context, params = _cell_state(config, cell, run_dir, rows, timings,
                                                      extra, stage)
        descriptor_params = json.dumps(jsonable(params), sort_keys=True)
        if cell.kind != "descriptor":  # match every pair once, then score the maps
            stage[0] = "pairs (match, then score)"
            protocol_runs.evaluate_cell(context, dataset, pairs,
                                        protocol_runs.maps_dir(run_dir, cell.cell_id, cell.provenance,
                                                               cell.maps_seeded),
                                        keep_maps=config.export_maps or sharded
                                        or _maps_shared(config, cell))
        else:  # descriptor cells score descriptors (CMC, ROC), not maps
            for source_name, target_name in pairs:
                stage[0] = f"pair {source_name}->{target_name}"
                protocol.evaluate_pair(context, dataset[source_name], dataset[target_name])
            stage[0] = "aggregate"
            protocol.aggregate(context)
        rows["scores"] = [{"descriptor_params": descriptor_params, **row} for row in rows["scores"]]
        if context.metric_failures:
            status = "partial"  # the failed metrics are rows of errors; the rest is kept
    except Exception as exc:  # noqa: BLE001 - every failure becomes an error row
        status = "error"
        rows["errors"].append({"stage": stage[0], "error_type": type(exc).__name__,
                               "message": str(exc), "traceback": traceback.format_exc()})
        logger.error("cell %s failed at %s: %s", cell.cell_id, stage[0], exc)
    timings.rows.extend(timings.shared_rows())
    timings.rows.extend(cell.shard_timings)
    timings.rows.append({"stage": "cell_total", "seconds": time.perf_counter() - t_cell,
                         "device": "cpu-wall"})
    timings.rows.append({"stage": "cell_total", "seconds": time.process_time() - c_cell,
                         "device": CPU_TIME})
    rows["timings"] = timings.rows
    extra["wall_seconds"] = round(time.perf_counter() - t_cell, 3)  # the run's progress estimate
    artifacts = context.artifacts if context is not None else {}
    seed = int(cell.seed)  # the replicate seed
    info = _write_cell_tables(run_dir, cell, seed, rows, status, extra, artifacts)
    # a shard's maps go with its cell, but a seed-free cell's stay for its replicates
    if sharded and not config.export_maps and not _maps_shared(config, cell) and status != "error":
        shutil.rmtree(protocol_runs.maps_dir(run_dir, cell.cell_id, cell.provenance), ignore_errors=True)
    return info


def _maps_shared(config: BenchmarkConfig, cell: CellSpec) -> bool:
    """Whether the cell's maps serve other replicates too (a seed-free cell of a
    configuration with several replicate seeds): then they stay in the run directory."""
    return not cell.maps_seeded and len(replicate_seeds(config)) > 1


def execute_map_shard(config: BenchmarkConfig, cell: CellSpec, run_dir: str, shard: int,
                      n_shards: int, overwrite: bool = False) -> dict:
    """Match one shard of a cell's pairs into its maps folder (before the cell runs).

    A cell of many pairs is split into ``n_shards`` shards
    (:func:`shapebench.evaluation.stages.shard_pairs`) that run side by side on the run's
    workers; each matches its pairs with the cell's descriptor and matcher or method and
    writes the maps to ``RUN_DIR/maps/<map id>/`` (:func:`~shapebench.evaluation.stages.maps_dir`).
    The cell then reads them and only scores. The maps are those the cell itself would
    compute (same components, seeds and queries). Never raises: a pair that fails is left
    to the cell, which records it.

    Returns
    -------
    dict
        ``cell_id``, ``shard``, ``n_shards``, the counts of
        :func:`~shapebench.evaluation.stages.match_shard` (or ``error``), ``wall_seconds`` and
        the shard's ``timings`` rows (each with its ``shard``).
    """
    install_registrations(cell.registrations)
    timings = Timings()
    out: dict[str, Any] = {"cell_id": cell.cell_id, "shard": shard, "n_shards": n_shards}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        rows: dict[str, list[dict]] = {t: [] for t in ("scores", "curves", "pairs", "errors")}
        dataset, pairs, state, _ = _cell_state(config, cell, Path(run_dir), rows, timings, {},
                                               ["setup"])
        union, _ = protocol_runs.cell_pairs(config, dataset, state.dataset_spec, pairs)
        mine = protocol_runs.shard_pairs(union, shard, n_shards)
        own = set(pairs) if "shapebench" in config.protocols else set()
        folder = protocol_runs.maps_dir(Path(run_dir), cell.cell_id, cell.provenance,
                                        cell.maps_seeded)
        out.update(protocol_runs.match_shard(state, dataset, mine, folder,
                                             overwrite=overwrite, warm=own))
    except Exception as exc:  # noqa: BLE001 - the cell meets the same failure and records it
        out["error"] = f"{type(exc).__name__}: {exc}"
        logger.warning("shard %d/%d of cell %s failed: %s", shard + 1, n_shards, cell.cell_id,
                       exc)
    timings.rows.extend(timings.shared_rows())
    timings.rows.append({"stage": "map_shard_total", "seconds": time.perf_counter() - t0,
                         "device": "cpu-wall"})
    timings.rows.append({"stage": "map_shard_total", "seconds": time.process_time() - c0,
                         "device": CPU_TIME})
    out["timings"] = [{**row, "shard": shard} for row in jsonable(timings.rows)]
    out["wall_seconds"] = round(time.perf_counter() - t0, 3)
    return out


def _write_cell_tables(run_dir: Path, cell: CellSpec, seed: int, rows: dict[str, list[dict]],
                       status: str, extra: dict[str, Any],
                       artifacts: dict[str, dict[str, np.ndarray]]) -> dict:
    labels = {"dataset": cell.dataset, "descriptor": cell.descriptor, "matcher": cell.matcher}
    tables = {}
    for name, items in rows.items():
        frame = pd.DataFrame(items)
        if len(frame):
            for key, value in labels.items():
                frame.insert(0, key, value)
            frame.insert(0, "seed", seed)
            frame.insert(0, "cell_id", cell.cell_id)
        tables[name] = frame
    record = asdict(cell)
    if not cell.map_shards:  # cell.json names shards only where there were some
        record.pop("map_shards")
    info = {**{k: v for k, v in record.items() if k not in ("fit", "registrations", "shard_timings")},
            "status": status, "seed": seed, **extra}
    write_cell(run_dir, cell.cell_id, info, tables, artifacts)
    return info


def write_failed_cell(config: BenchmarkConfig, cell: CellSpec, run_dir: str, exc: BaseException
                      ) -> dict:
    """Record a cell that could not run to its end (its worker died or timed out).

    The cell is written with status ``"error"`` and one ``errors`` row whose stage is
    ``"worker"`` and whose message is the cause, so a resumed run computes it again.
    """
    message = str(exc) or type(exc).__name__
    rows: dict[str, list[dict]] = {"errors": [{
        "stage": "worker", "error_type": type(exc).__name__, "message": message,
        "traceback": "".join(traceback.format_exception(exc))}]}
    logger.error("cell %s failed: %s", cell.cell_id, message)
    seed = int(cell.seed)
    return _write_cell_tables(Path(run_dir), cell, seed, rows, "error", {}, {})
