"""The benchmark-matrix runner: validate and plan (:mod:`shapebench.run.plan`), fit learned parts
once and run the cells through the executors (:mod:`shapebench.core.parallel`) calling the
worker's entry points (:mod:`shapebench.run.worker`), collect the tables.

A run is a list of independent *cells*, each written atomically to the run directory
(:mod:`shapebench.run.results`), so re-running skips finished cells, a killed run resumes,
and ``overwrite=True`` recomputes everything. Three kinds of cell:

``descriptor``  (dataset, descriptor): descriptor-only metrics, CMC and ROC, plus the
                similarity-map arrays of the first pair (the paper's Fig. 5).
``match``       (dataset, descriptor, matcher): the matcher's correspondences and their
                geodesic-error curves (Figs. 7 and 9).
``method``      (dataset, method): an end-to-end baseline (``rf``, ``cn``) fitted on the
                training split and scored with the same geodesic-error curves (Fig. 8).

Learned descriptors are fitted before the cells that need them, once per (dataset or
transfer source, descriptor configuration), and saved under ``RUN_DIR/models``. A match
or method cell whose maps are files (named protocols, ``export_maps``) and that has at
least ``2 * MIN_PAIRS_PER_SHARD`` pairs is then matched in shards of its pairs on all the
workers (:func:`shapebench.run.worker.execute_map_shard`; ``run.json``'s ``map_shards``), and
the cell itself reads the maps and scores them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import platform
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from shapebench._version import __version__
from shapebench.core.parallel import (
    available_cores,
    capped_threads,
    dask_worker_count,
    run_tasks,
    thread_plan,
    thread_state,
)
from shapebench.evaluation import stages as protocol_runs
from shapebench.evaluation.config import BenchmarkConfig, ComponentSpec, DatasetSpec, config_from_dict
from shapebench.evaluation.metrics import plugin_columns
from shapebench.evaluation.pair import clear_dataset_cache
from shapebench.geometry.jsonable import jsonable
from shapebench.kinds.table import register_plugin
from shapebench.run import worker
from shapebench.run.availability import drop_absent
from shapebench.run.environment import package_versions
from shapebench.run.plan import (
    PROTOCOL_VERSION,
    CellSpec,
    FitSpec,
    Plan,
    PlanError,
    make_plan,
    plan_cells,
    plan_fits,
    validate_config,
)
from shapebench.run.progress import RunProgress, progress_mode, silenced_bars
from shapebench.run.results import (
    RunDirError,
    RunResults,
    cell_problem,
    consolidate,
    finished_cells,
    load_run,
    write_json_atomic,
)

logger = logging.getLogger(__name__)


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {"hostname": socket.gethostname(), "platform": platform.platform(),
                            "python": platform.python_version(), "cores": available_cores(),
                            "processor": platform.processor() or platform.machine()}
    info["packages"] = package_versions()
    try:
        import torch  # heavy optional dependency: imported only to describe the machine

        info["cuda"] = torch.cuda.is_available()
        if torch.cuda.is_available():
            info["gpu"] = torch.cuda.get_device_name(0)
    except ImportError:
        info["cuda"] = False
    return info


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _normalised(payload: Any) -> Any:
    return json.loads(json.dumps(jsonable(payload), sort_keys=True))


def _fit_seconds(info: Any) -> float | None:
    """The fitting time a finished fit task reports: its own ``seconds`` when it was
    fitted by the task, None when it was only copied (or failed). Never the time between
    two tasks' ends, which with several workers is not any one fit's time."""
    if not isinstance(info, dict) or info.get("reused"):
        return None
    seconds = info.get("seconds")
    return float(seconds) if isinstance(seconds, (int, float)) else None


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
                  progress: bool | str = True, cell_timeout: float | None = None,
                  lock_timeout: float | None = 0, fits_only: bool = False) -> RunResults:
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
    progress : bool or "cells"
        ``True``: one run-level progress line with an estimate of the time left on a
        terminal, one line per finished fit and cell elsewhere; ``"cells"``: the latter
        always; ``False``: nothing (:mod:`shapebench.run.progress`).
    fits_only : bool
        Train the fits that the unfinished cells need (into the fit cache), then stop
        without running any cell: long trainings ahead of the runs that use them.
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
    for target in config.plugins:  # the plan records them as targets for the workers
        register_plugin(target)
    config, absent = drop_absent(config)  # optional datasets whose loader or data is missing
    validate_config(config)  # unknown names and parameters stop the run before any work
    run_dir = Path(run_dir)
    # every process runs on its share of the free cores: this one too (it runs the cells
    # itself with jobs=1), capped for the run and restored after
    threads = thread_plan(jobs or config.jobs)
    with (run_dir_lock(run_dir, lock_timeout), capped_threads(threads["threads_per_job"]) as state,
          silenced_bars(progress_mode(progress) != "off")):  # one progress line, not nested bars
        threads["this_process"] = state
        return _run_locked(config, run_dir, overwrite, jobs, scheduler, progress, cell_timeout,
                           threads, absent, fits_only)


def _run_locked(config: BenchmarkConfig, run_dir: Path, overwrite: bool, jobs: int | None,
                scheduler: str | None, progress: bool | str, cell_timeout: float | None,
                threads: dict, absent: list | None = None, fits_only: bool = False
                ) -> RunResults:
    t0 = time.perf_counter()
    clear_dataset_cache()  # plan from the data as it is now, not as an earlier run saw it
    jobs = jobs or config.jobs
    scheduler = scheduler or config.scheduler
    cell_timeout = cell_timeout or config.cell_timeout
    config_dict = config.to_dict()
    meta_path = run_dir / "run.json"
    previous = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    if previous and previous.get("config") != json.loads(json.dumps(jsonable(config_dict))):
        logger.warning("%s holds a run of another configuration; cells are keyed by their "
                       "own parameters, so only matching cells are reused", run_dir)
    meta = {
        "shapebench": __version__, "config": config_dict, "seed": config.seed,
        "started": previous.get("started", _now()) if not overwrite else _now(),
        "resumed": bool(previous) and not overwrite, "finished": None,
        "git_commit": git_commit(), "machine": machine_info(),
        "jobs": jobs, "threads_per_job": threads["threads_per_job"], "threads": threads,
        "scheduler": scheduler, "absent_datasets": list(absent or []),
    }
    # run.json is written only once the plan (and so every dataset) has loaded: a re-run
    # that fails there leaves the finished run's run.json as it was
    plan = make_plan(config)
    cells = plan.cells
    meta["cells"] = [c.cell_id for c in cells]
    meta["metric_columns"] = plugin_columns(config.metrics)  # the report ranks plugin metrics
    write_json_atomic(meta_path, meta)
    done = {} if overwrite else finished_cells(run_dir)
    todo = [c for c in cells if _reusable(run_dir, c, done.get(c.cell_id)) is not True]
    logger.info("%d cells, %d finished, %d to run", len(cells), len(cells) - len(todo), len(todo))

    # Local workers get this machine's share per job; Dask workers divide their own host's
    # free cores among the workers on it (parallel._cap_worker_share), unless SHAPEBENCH_THREADS
    # fixes the count.
    remote = bool(scheduler) and scheduler not in ("local", "inproc")
    task_threads = None if remote and threads["source"] != "env" else threads["threads_per_job"]
    if remote:
        threads["dask_workers"] = ("threads_per_job" if task_threads else
                                   "each worker process: its host's free cores / the workers on that host")

    # Fit the learned descriptors that unfinished cells need (each once).
    wanted = {c.fit_id for c in todo if c.fit_id}
    fit_tasks = [(config, f, str(run_dir), overwrite) for f in plan.fits if f.fit_id in wanted]
    ready = set() if overwrite else {t[1].fit_id for t in fit_tasks
                                     if worker.fit_is_ready(t[1].fit_id, run_dir)}
    bar = RunProgress([asdict(c) for c in todo], len(cells) - len(todo),
                      [t[1].fit_id for t in fit_tasks], jobs=jobs, mode=progress_mode(progress),
                      ready_fits=ready)
    bar.begin()
    meta["fits"] = {f.fit_id: "not needed" for f in plan.fits if f.fit_id not in wanted}
    if fit_tasks:
        for task, info, exc in run_tasks(worker.execute_fit, fit_tasks, jobs=jobs,
                                         scheduler=scheduler, threads=task_threads):
            if exc is not None:  # recorded by the cells that need the model
                logger.error("fitting %s failed: %s", task[1].fit_id, exc)
            meta["fits"][task[1].fit_id] = "ok" if exc is None else f"failed: {exc}"
            bar.fit_done(task[1].fit_id, _fit_seconds(info), ok=exc is None)

    meta["kernels"] = _fit_kernels(run_dir, [f.fit_id for f in plan.fits])
    write_json_atomic(meta_path, meta)
    if fits_only:
        logger.info("--fits-only: %d fits done, no cell run", len(fit_tasks))
        bar.close()
        return load_run(run_dir)

    # The named protocols' full distance matrices (one per target shape) are built on all
    # the local workers before any cell, into the cache, where the cells' score stage
    # finds them: not one after another on the one core of a cell.
    if jobs > 1 and not remote and any(c.kind != "descriptor" for c in todo):
        meta["protocol_matrices"] = _warm_protocol_matrices(
            config, {c.dataset for c in todo if c.kind != "descriptor"}, jobs, task_threads)
        write_json_atomic(meta_path, meta)

    # Cells of many pairs whose maps are files (named protocols, export_maps) have their
    # pairs matched first in shards on all the workers; the cells then only score.
    shards: dict[str, int] = {}
    if any(c.kind != "descriptor" for c in todo):  # else no Dask round trip
        workers = dask_worker_count(scheduler, jobs) if scheduler else jobs
        shards = {c.cell_id: n for c in todo if (n := protocol_runs.n_shards(
            config, c.kind, config.dataset(c.dataset), workers)) > 1}
    meta["map_shards"] = shards
    shard_timings = _match_in_shards(config, [c for c in todo if c.cell_id in shards], shards,
                                     run_dir, overwrite, jobs, scheduler, cell_timeout,
                                     task_threads, bar) if shards else {}
    cell_tasks = [(config, replace(c, map_shards=shards[c.cell_id],
                                   shard_timings=tuple(shard_timings.get(c.cell_id, [])))
                   if c.cell_id in shards else c, str(run_dir)) for c in todo]
    to_run = {c.cell_id for c in todo}
    status = {c.cell_id: "ok" for c in cells if c.cell_id not in to_run}
    for task, result, exc in run_tasks(worker.execute_cell, cell_tasks, jobs=jobs, scheduler=scheduler,
                                       timeout=cell_timeout, threads=task_threads):
        cell_id = task[1].cell_id
        if exc is not None:  # the worker died, timed out, or the cell crashed while writing
            result = worker.write_failed_cell(config, task[1], str(run_dir), exc)
        elif result and result.get("status") != "ok":
            logger.warning("cell %s: %s", cell_id, result.get("status"))
        status[cell_id] = (result or {}).get("status", "error")
        bar.cell_done(asdict(task[1]), status[cell_id], (result or {}).get("wall_seconds"))

    failed = sorted(cid for cid, value in status.items() if value != "ok")
    meta["failed_cells"] = failed
    if failed:
        partial = sum(status[cid] == "partial" for cid in failed)
        logger.warning("%d of %d cells %s (see errors.parquet in %s)", len(failed), len(cells),
                       "failed" if not partial else f"incomplete: {len(failed) - partial} failed, "
                       f"{partial} partial (some pairs or metrics missing, the rest kept)", run_dir)
    consolidate(run_dir, only=set(meta["cells"]))
    threads["this_process_end"] = thread_state()  # torch's pool, if the cells imported it
    meta["finished"] = _now()
    meta["wall_seconds"] = round(time.perf_counter() - t0, 3)
    write_json_atomic(meta_path, meta)
    bar.close()
    return load_run(run_dir)


def _warm_protocol_matrices(config: BenchmarkConfig, labels: set[str], jobs: int,
                            threads: int | None) -> dict[str, Any]:
    """The full distance matrices of the named protocols of ``config`` on the datasets
    ``labels``, ``jobs`` at a time, into the cache (:func:`shapebench.evaluation.map_scoring.warm_distances`;
    none without a disk cache or without a protocol that uses them). Returns
    ``{"seconds", "problems"}`` for ``run.json``."""
    from shapebench.evaluation.map_scoring import ScoringOptions, warm_distances
    from shapebench.evaluation.pair import load_dataset_spec
    from shapebench.evaluation.seeds import pair_seed
    from shapebench.geometry.cache import default_cache_dir

    named = [p for p in config.protocols if p != "shapebench"]
    if not named or default_cache_dir() is None:
        return {"seconds": 0.0, "problems": []}
    t0 = time.perf_counter()
    problems: list[str] = []
    for spec in (d for d in config.datasets if d.label in labels):
        dataset = load_dataset_spec(spec)
        options = ScoringOptions(split=spec.split,
                                 config_pairs=spec.evaluation_pairs(dataset, pair_seed(config)))
        problems += warm_distances(named, dataset, options, jobs=jobs, threads=threads)
    for problem in problems:  # the cells' score stage records them per pair
        logger.warning("protocol distance matrix: %s", problem)
    return {"seconds": round(time.perf_counter() - t0, 3), "problems": problems}


def _match_in_shards(config: BenchmarkConfig, cells: list[CellSpec], shards: dict[str, int],
                     run_dir: Path, overwrite: bool, jobs: int, scheduler: str | None,
                     timeout: float | None, threads: int | None, bar: RunProgress
                     ) -> dict[str, list[dict]]:
    """Run every shard of ``cells`` (:func:`shapebench.run.worker.execute_map_shard`) on the
    workers; returns each cell's shards' ``timings`` rows. A shard that fails or dies
    only leaves its pairs to its cell, which matches them itself and records any error."""
    tasks = [(config, c, str(run_dir), i, shards[c.cell_id], overwrite)
             for c in cells for i in range(shards[c.cell_id])]
    logger.info("matching the pairs of %d cells in %d shards", len(cells), len(tasks))
    bar.add_shards([(asdict(task[1]), task[3], task[4]) for task in tasks])
    rows: dict[str, list[dict]] = {}
    for task, result, exc in run_tasks(worker.execute_map_shard, tasks, jobs=jobs,
                                       scheduler=scheduler, timeout=timeout, threads=threads):
        cell_id, shard = task[1].cell_id, task[3]
        if exc is not None:
            logger.warning("shard %d of cell %s did not finish (%s): the cell matches its pairs",
                           shard + 1, cell_id, exc)
        rows.setdefault(cell_id, []).extend((result or {}).get("timings", []))
        bar.shard_done(asdict(task[1]), shard, task[4], (result or {}).get("wall_seconds"),
                       ok=exc is None and "error" not in (result or {}))
    return rows


def _fit_kernels(run_dir: Path, fit_ids: list[str]) -> dict[str, Any]:
    """The kernel choices each fit made on its machine (``fit.json``'s
    ``metadata.kernels``: float32 or a faster path, and the probe that decided), by fit."""
    out = {}
    for fit_id in fit_ids:
        path = run_dir / "models" / fit_id / "fit.json"
        try:
            kernels = (json.loads(path.read_text()).get("metadata") or {}).get("kernels")
        except (OSError, json.JSONDecodeError):
            continue
        if kernels:
            out[fit_id] = kernels
    return out


def run_from_dict(data: dict, run_dir: str | Path, **kwargs: Any) -> RunResults:
    """:func:`run_benchmark` from a plain configuration mapping."""
    return run_benchmark(config_from_dict(data), run_dir, **kwargs)


__all__ = ["PROTOCOL_VERSION", "PlanError", "validate_config", "RunDirLocked", "run_dir_lock",
           "CellSpec", "FitSpec", "Plan", "make_plan", "plan_cells", "plan_fits",
           "run_benchmark", "run_from_dict", "ComponentSpec", "DatasetSpec"]
