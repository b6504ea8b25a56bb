"""Run directories: what a benchmark run leaves on disk, and how to read it back.

Layout of a run directory::

    RUN_DIR/
      run.json                 configuration, seed, versions, machine, git commit, times
      cells/<cell_id>/         one folder per finished cell (written atomically)
        cell.json              the cell's identity and status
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
- ``timings``: dataset, descriptor, matcher, stage, seconds, device
- ``errors``: dataset, descriptor, matcher, stage, error_type, message, traceback

Every table also carries ``cell_id`` and ``seed``. A cell folder is moved into place
only when the cell has finished, so a killed run never leaves half a cell, and
re-running never duplicates rows.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

TABLES = ("scores", "curves", "pairs", "timings", "errors")

COLUMNS: dict[str, tuple[str, ...]] = {
    "scores": ("cell_id", "seed", "dataset", "descriptor", "descriptor_params", "matcher",
               "metric", "value", "n", "normalization", "geodesic_solver"),
    "curves": ("cell_id", "seed", "dataset", "descriptor", "matcher", "curve", "x", "y",
               "normalization", "geodesic_solver"),
    "pairs": ("cell_id", "seed", "dataset", "descriptor", "matcher", "source", "target",
              "metric", "value", "geodesic_solver"),
    "timings": ("cell_id", "seed", "dataset", "descriptor", "matcher", "stage", "seconds",
                "device"),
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
        json.dump(payload, handle, indent=2, sort_keys=True, default=str)
    os.replace(tmp, path)


def write_cell(run_dir: Path, cell_id: str, info: Mapping[str, Any],
               tables: Mapping[str, pd.DataFrame],
               artifacts: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> Path:
    """Write one finished cell atomically: build it in a temp folder, then rename.

    ``artifacts`` maps a name to arrays saved as ``<name>.npz`` (no pickle), e.g. the
    similarity maps and drawn matches the report shows.
    """
    cells = Path(run_dir) / "cells"
    cells.mkdir(parents=True, exist_ok=True)
    final = cells / cell_id
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{cell_id}-", dir=cells))
    try:
        for name, frame in tables.items():
            if name not in COLUMNS:
                raise ValueError(f"unknown table {name!r}")
            if frame is not None and len(frame):
                frame.to_parquet(tmp / f"{name}.parquet", index=False)
        for name, arrays in (artifacts or {}).items():
            np.savez_compressed(tmp / f"{name}.npz", **{k: np.asarray(v) for k, v in arrays.items()})
        write_json_atomic(tmp / "cell.json", info)
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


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


def collect_tables(run_dir: Path) -> dict[str, pd.DataFrame]:
    """Concatenate the tables of all finished cells."""
    run_dir = Path(run_dir)
    parts: dict[str, list[pd.DataFrame]] = {name: [] for name in TABLES}
    for cell_id in finished_cells(run_dir):
        folder = run_dir / "cells" / cell_id
        for name in TABLES:
            path = folder / f"{name}.parquet"
            if path.is_file():
                parts[name].append(pd.read_parquet(path))
    out = {}
    for name in TABLES:
        frames = [f for f in parts[name] if len(f)]
        out[name] = pd.concat(frames, ignore_index=True) if frames else empty_table(name)
    return out


def consolidate(run_dir: Path) -> dict[str, pd.DataFrame]:
    """Write the run-level tables (``RUN_DIR/<table>.parquet``) from the finished cells."""
    run_dir = Path(run_dir)
    tables = collect_tables(run_dir)
    for name, frame in tables.items():
        path = run_dir / f"{name}.parquet"
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".parquet", dir=run_dir)
        os.close(fd)
        frame.to_parquet(tmp, index=False)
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

    Reads the consolidated tables when present, else collects the finished cells
    (so a run that was killed can still be inspected).
    """
    run_dir = Path(run_dir)
    meta_path = run_dir / "run.json"
    if not meta_path.is_file():
        raise RunDirError(f"{run_dir}: not a shapebench run directory (no run.json)")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise RunDirError(f"{meta_path}: corrupt run.json ({exc})") from exc
    if all((run_dir / f"{name}.parquet").is_file() for name in TABLES) and meta.get("finished"):
        tables = {name: pd.read_parquet(run_dir / f"{name}.parquet") for name in TABLES}
    else:
        tables = collect_tables(run_dir)
    return RunResults(path=run_dir, meta=meta, **tables)


def load_artifact(run_dir: str | os.PathLike, cell_id: str, name: str) -> dict[str, np.ndarray] | None:
    """Arrays of ``cells/<cell_id>/<name>.npz``, or ``None`` when the cell has none."""
    path = Path(run_dir) / "cells" / cell_id / f"{name}.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}
