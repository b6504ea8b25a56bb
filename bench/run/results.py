"""Run directories: what a benchmark run leaves on disk, and how to read it back.

Layout of a run directory::

    RUN_DIR/
      run.json                 configuration, seed, versions, machine, git commit, times,
                               the ids of the planned cells
      cells/<cell_id>/         one folder per finished cell (written atomically)
        cell.json              the cell's identity, status, provenance (data hashes,
                               versions) and the sha256 of every other file of the cell
        similarity.npz / matches.npz   arrays for the report's mesh figures
        scores.parquet  curves.parquet  pairs.parquet  timings.parquet  [errors.parquet]
      models/                  fitted learned descriptors / baselines
      scores.parquet curves.parquet pairs.parquet timings.parquet errors.parquet
                               the tables of all cells, concatenated at the end of a run

All tables are tidy (long) pandas DataFrames:

- ``scores``: dataset, descriptor, descriptor_params, matcher, metric, value, n,
  normalization, geodesic_solver
- ``curves``: dataset, descriptor, matcher, curve, x, y, normalization, geodesic_solver
- ``pairs``: dataset, descriptor, matcher, source, target, metric, value, geodesic_solver
  (empty for metrics that use no geodesics)
- ``timings``: dataset, descriptor, matcher, stage, seconds, device, shape; stages
  ``shared:<kind>`` (``spectrum``, ``geodesic_rows``, ``descriptor`` ...) are per-shape
  work shared by all cells (``shape`` is its content hash), reported by the cell that
  computed it and not included in that cell's other stages (``cell_total`` is wall time)
- ``errors``: dataset, descriptor, matcher, stage, error_type, message, traceback

Every table also carries ``cell_id`` and ``seed``. A cell folder is moved into place
only when the cell has finished, so a killed run never leaves half a cell, and
re-running never duplicates rows. A cell whose files do not match the checksums in its
``cell.json`` (a truncated or edited file) is *broken*: :func:`load_run` skips it with a
warning and lists it in :attr:`RunResults.skipped`, and the runner recomputes it.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import tempfile
import uuid
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shapebench.core.paths import file_sha256, follow_umask
from shapebench.geometry.jsonable import jsonable

logger = logging.getLogger(__name__)

TABLES = ("scores", "curves", "pairs", "timings", "errors")

COLUMNS: dict[str, tuple[str, ...]] = {
    "scores": ("cell_id", "seed", "dataset", "descriptor", "descriptor_params", "matcher",
               "metric", "value", "n", "normalization", "geodesic_solver"),
    "curves": ("cell_id", "seed", "dataset", "descriptor", "matcher", "curve", "x", "y",
               "normalization", "geodesic_solver"),
    "pairs": ("cell_id", "seed", "dataset", "descriptor", "matcher", "source", "target",
              "metric", "value", "geodesic_solver"),
    "timings": ("cell_id", "seed", "dataset", "descriptor", "matcher", "stage", "seconds",
                "device", "shape"),
    "errors": ("cell_id", "seed", "dataset", "descriptor", "matcher", "stage", "error_type",
               "message", "traceback"),
}


class RunDirError(ValueError):
    """A run directory is missing or malformed (the message names the path)."""


def empty_table(name: str) -> pd.DataFrame:
    return pd.DataFrame({column: pd.Series(dtype="object") for column in COLUMNS[name]})


def write_json_atomic(path: Path, payload: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".json", dir=path.parent)
    with os.fdopen(fd, "w") as handle:
        json.dump(jsonable(payload), handle, indent=2, sort_keys=True)
    follow_umask(tmp)
    os.replace(tmp, path)


def folder_checksums(folder: Path, exclude: tuple[str, ...] = ()) -> dict[str, str]:
    """``file name -> sha256`` of the plain files of ``folder`` (not recursive)."""
    return {p.name: file_sha256(p) for p in sorted(Path(folder).iterdir())
            if p.is_file() and p.name not in exclude and not p.name.startswith(".tmp-")}


def checksum_problem(folder: Path, expected: Mapping[str, str]) -> str | None:
    """Why ``folder``'s files do not match ``expected`` checksums, or ``None`` when they do."""
    for name, sha in sorted(expected.items()):
        path = Path(folder) / name
        if not path.is_file():
            return f"{path}: missing"
        if file_sha256(path) != sha:
            return f"{path}: checksum mismatch (truncated or modified)"
    return None


def replace_dir(tmp: Path, final: Path) -> None:
    """Move the finished folder ``tmp`` to ``final``, replacing what is there.

    Safe against other writers doing the same at the same time: the old folder is first
    renamed aside (an atomic rename), so ``os.replace`` never meets a non-empty folder
    that another process is deleting; when another writer wins the race its folder is
    moved aside in turn (last writer wins; both wrote the same cell).
    """
    for _ in range(100):
        try:
            os.replace(tmp, final)
            return
        except OSError as exc:
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.EISDIR):
                raise
        trash = final.with_name(f".tmp-old-{final.name}-{uuid.uuid4().hex[:8]}")
        try:
            os.replace(final, trash)
        except FileNotFoundError:
            continue
        shutil.rmtree(trash, ignore_errors=True)
    raise OSError(f"{final}: could not replace it (other writers kept recreating it)")


def write_cell(run_dir: Path, cell_id: str, info: Mapping[str, Any],
               tables: Mapping[str, pd.DataFrame],
               artifacts: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> Path:
    """Write one finished cell atomically: build it in a temp folder, then rename.

    ``artifacts`` maps a name to arrays saved as ``<name>.npz`` (no pickle), e.g. the
    similarity maps and drawn matches the report shows. ``cell.json`` gets ``info`` plus
    ``files``: the sha256 of every other file, checked when the cell is read back.
    Concurrent writers of the same cell do not fail (see :func:`replace_dir`).
    """
    cells = Path(run_dir) / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    final = cells / cell_id
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{cell_id}-", dir=cells))
    follow_umask(tmp, directory=True)
    try:
        for name, frame in tables.items():
            if name not in COLUMNS:
                raise ValueError(f"unknown table {name!r}")
            if frame is not None and len(frame):
                frame.to_parquet(tmp / f"{name}.parquet", index=False)
        for name, arrays in (artifacts or {}).items():
            np.savez_compressed(tmp / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})
        write_json_atomic(tmp / "cell.json", {**info, "files": folder_checksums(tmp)})
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def cell_problem(folder: Path, info: Mapping[str, Any] | None = None) -> str | None:
    """Why a finished cell folder cannot be trusted, or ``None`` when it can.

    Checks the files against the checksums in ``cell.json``. Cells written before
    checksums were recorded (no ``files`` key) are checked by reading their tables.
    """
    folder = Path(folder)
    if info is None:
        try:
            info = json.loads((folder / "cell.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            return f"{folder / 'cell.json'}: unreadable ({exc})"
    files = info.get("files")
    if files is not None:
        return checksum_problem(folder, files)
    for name in TABLES:
        path = folder / f"{name}.parquet"
        if path.is_file():
            try:
                pd.read_parquet(path)
            except Exception as exc:  # noqa: BLE001 - any unreadable file makes the cell broken
                return f"{path}: unreadable ({type(exc).__name__}: {exc})"
    return None


def finished_cells(run_dir: Path) -> dict[str, dict]:
    """``cell_id -> cell.json`` of every finished cell of a run."""
    cells = Path(run_dir) / "cells"
    done: dict[str, dict] = {}
    if not cells.is_dir():
        return done
    for folder in sorted(cells.iterdir()):
        if folder.name.startswith(".tmp-") or not (folder / "cell.json").is_file():
            continue
        try:
            done[folder.name] = json.loads((folder / "cell.json").read_text())
        except json.JSONDecodeError:
            continue  # treated as unfinished: it will be recomputed
    return done


def collect_tables(run_dir: Path, skipped: dict[str, str] | None = None,
                   only: Collection[str] | None = None) -> dict[str, pd.DataFrame]:
    """Concatenate the tables of all finished cells that pass :func:`cell_problem`.

    A broken cell is left out with a warning and recorded in ``skipped``
    (``cell_id -> problem``) when that dict is given. ``only`` restricts the result to
    those cell ids (the cells of the run's latest plan).
    """
    run_dir = Path(run_dir)
    parts: dict[str, list[pd.DataFrame]] = {name: [] for name in TABLES}
    for cell_id, info in finished_cells(run_dir).items():
        if only is not None and cell_id not in only:
            continue
        folder = run_dir / "cells" / cell_id
        problem = cell_problem(folder, info)
        frames: dict[str, pd.DataFrame] = {}
        if problem is None:
            for name in TABLES:
                path = folder / f"{name}.parquet"
                if path.is_file():
                    try:
                        frames[name] = pd.read_parquet(path)
                    except Exception as exc:  # noqa: BLE001 - checksum matched, file still bad
                        problem = f"{path}: unreadable ({type(exc).__name__}: {exc})"
                        break
        if problem is not None:
            logger.warning("skipping broken cell %s: %s", cell_id, problem)
            if skipped is not None:
                skipped[cell_id] = problem
            continue
        for name, frame in frames.items():
            parts[name].append(frame)
    out = {}
    for name in TABLES:
        frames = [f for f in parts[name] if len(f)]
        out[name] = pd.concat(frames, ignore_index=True) if frames else empty_table(name)
    return out


def consolidate(run_dir: Path, skipped: dict[str, str] | None = None,
                only: Collection[str] | None = None) -> dict[str, pd.DataFrame]:
    """Write the run-level tables (``RUN_DIR/<table>.parquet``) from the finished cells."""
    run_dir = Path(run_dir)
    tables = collect_tables(run_dir, skipped, only)
    for name, frame in tables.items():
        path = run_dir / f"{name}.parquet"
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".parquet", dir=run_dir)
        os.close(fd)
        frame.to_parquet(tmp, index=False)
        follow_umask(tmp)
        os.replace(tmp, path)
    return tables


@dataclass
class RunResults:
    """A run loaded into DataFrames (see the module docstring for the columns)."""

    path: Path
    meta: dict
    scores: pd.DataFrame
    curves: pd.DataFrame
    pairs: pd.DataFrame
    timings: pd.DataFrame
    errors: pd.DataFrame
    #: ``cell_id -> problem`` of the broken cells left out (see :func:`cell_problem`)
    skipped: dict[str, str] = field(default_factory=dict)

    def score_table(self, metrics: list[str] | None = None,
                    normalization: str = "geodesic_diameter") -> pd.DataFrame:
        """Scores pivoted to one row per (dataset, descriptor, matcher), one column per metric.

        Geodesic-error metrics are taken with the given ``normalization``.
        """
        frame = self.scores
        if "normalization" in frame:
            norm = frame["normalization"].fillna("")
            frame = frame[(norm == "") | (norm == normalization)]
        if metrics is not None:
            frame = frame[frame["metric"].isin(metrics)]
        return frame.pivot_table(index=["dataset", "descriptor", "matcher"], columns="metric",
                                 values="value", aggfunc="mean")


def load_run(run_dir: str | os.PathLike) -> RunResults:
    """Load a run directory into :class:`RunResults`.

    Reads the consolidated tables of a finished run, else collects the tables of the
    finished cells (so a run that was killed can still be inspected). Every cell is
    verified against its checksums: a broken cell is skipped with a warning and listed
    in :attr:`RunResults.skipped` (the tables are then rebuilt from the good cells),
    never an exception. When
    ``run.json`` lists the planned ``cells``, only those are read: cells left by an
    earlier plan (other data or versions) stay on disk but are not mixed in.
    """
    run_dir = Path(run_dir)
    meta_path = run_dir / "run.json"
    if not meta_path.is_file():
        raise RunDirError(f"{run_dir}: not a shapebench run directory (no run.json)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{meta_path}: corrupt run.json ({exc})") from exc
    from shapebench.evaluation.metrics import remember_columns

    remember_columns(meta.get("metric_columns"))  # plugin metrics' report columns
    skipped: dict[str, str] = {}
    planned = None if meta.get("cells") is None else set(meta["cells"])
    tables = None
    if meta.get("finished") and all((run_dir / f"{name}.parquet").is_file() for name in TABLES):
        # the consolidated tables of a finished run, unless one of its cells broke since
        for cell_id, info in finished_cells(run_dir).items():
            if planned is None or cell_id in planned:
                problem = cell_problem(run_dir / "cells" / cell_id, info)
                if problem is not None:
                    skipped[cell_id] = problem
        if not skipped:
            try:
                tables = {name: pd.read_parquet(run_dir / f"{name}.parquet") for name in TABLES}
            except Exception as exc:  # noqa: BLE001 - unreadable: rebuild from the cells
                logger.warning("%s: consolidated tables unreadable (%s); reading the cells",
                               run_dir, exc)
    if tables is None:
        skipped = {}
        tables = collect_tables(run_dir, skipped, planned)
    if skipped:
        logger.warning("%s: %d broken cell(s) skipped (%s); re-run to recompute them", run_dir,
                       len(skipped), ", ".join(sorted(skipped)))
    return RunResults(path=run_dir, meta=meta, skipped=skipped, **tables)


def load_artifact(run_dir: str | os.PathLike, cell_id: str, name: str) -> dict[str, np.ndarray] | None:
    """Arrays of ``cells/<cell_id>/<name>.npz``, or ``None`` when the cell has none."""
    path = Path(run_dir) / "cells" / cell_id / f"{name}.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}
