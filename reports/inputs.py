"""What a report reads: the run directories, their configurations and what was left out.

:class:`ReportInputs` loads the runs (:func:`shapebench.run.results.load_run`) and reads their
configurations for the series' registry names, baselines and the parameters that differ
between runs; :func:`omissions` lists every planned cell that is not in the tables
(broken files, never finished, failed), for the report's "Not included" section.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from shapebench.geometry.jsonable import jsonable
from shapebench.run.results import RunResults, finished_cells, load_run


def run_names(paths: Sequence[Path]) -> list[str]:
    """Short, unique names of run directories (folder name, with its parent if needed)."""
    base = [p.name or str(p) for p in paths]
    names = [f"{p.parent.name}/{n}" if base.count(n) > 1 else n for p, n in zip(paths, base, strict=True)]
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 and names.count(name) == 1 else f"{name}#{seen[name]}")
    return out


def _descriptor_kind(name: str) -> tuple[str, bool]:
    """``(info.kind, info.learned)`` of a registered descriptor (``("", False)`` for an
    unknown or unloadable one)."""
    try:
        from shapebench.descriptors.registry import get_descriptor_class

        info = get_descriptor_class(name, check_requirements=False).info
        return str(info.kind), bool(info.learned)
    except Exception:  # noqa: BLE001 - a plugin missing here only loses its dashes
        return "", False


def _param_text(value: Any) -> str:
    return json.dumps(jsonable(value), sort_keys=True) if isinstance(value, (list, dict)) else str(value)


def differing_params(specs: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """``run -> "[k=60]"``: the parameters of one label that differ between runs.

    ``specs`` maps a run to the label's spec in that run's configuration (``name`` and
    ``params``). A run whose spec agrees with every other gets ``""``.
    """
    if len(specs) < 2:
        return {run: "" for run in specs}
    flat = {run: {"name": spec.get("name"), **{str(k): _param_text(v) for k, v in
                                               (spec.get("params") or {}).items()}}
            for run, spec in specs.items()}
    keys = sorted(set().union(*flat.values()))
    differ = [k for k in keys if len({f.get(k, "default") for f in flat.values()}) > 1]
    out = {}
    for run, f in flat.items():
        parts = [f"{k}={f.get(k, 'default')}" for k in differ]
        out[run] = f"[{','.join(parts)}]" if parts else ""
    return out


@dataclass
class ReportInputs:
    """The runs of a report, and what their configurations say about the series.

    With several runs, a descriptor, method or matcher label whose parameters differ
    between the runs is shown with them (``wks[k=60]``; see :meth:`relabel`). Baselines
    are the configurations' ``methods`` (correspondence baselines) and descriptors whose
    class declares ``kind = "baseline"``; ``learned`` the descriptors whose class declares
    ``learned`` (supervised by ground truth).
    """

    runs: list[tuple[str, RunResults]]
    baselines: set[str] = field(default_factory=set)
    matchers: dict[str, str] = field(default_factory=dict)
    descriptor_names: dict[str, str] = field(default_factory=dict)  # label -> registry name
    dataset_names: dict[str, str] = field(default_factory=dict)  # label -> loader name
    #: label -> the loader name of the dataset its learned parts were fitted on (``fit_on``)
    dataset_train: dict[str, str] = field(default_factory=dict)
    labels: dict[tuple[str, str, str], str] = field(default_factory=dict)  # (run, column, label)
    method_names: dict[str, str] = field(default_factory=dict)  # method label -> registry name
    learned: set[str] = field(default_factory=set)  # descriptor labels whose class learns

    @classmethod
    def load(cls, run_dirs: Sequence[str | Path]) -> ReportInputs:
        paths = [Path(p) for p in run_dirs]
        if not paths:
            raise ValueError("write_report: no run directory given")
        runs = list(zip(run_names(paths), (load_run(p) for p in paths), strict=True))
        out = cls(runs)
        specs: dict[tuple[str, str], dict[str, Mapping]] = {}  # (column, label) -> run -> spec
        kinds: dict[str, tuple[str, bool]] = {}
        for run_name, res in runs:
            cfg = res.meta.get("config") or {}
            for section, column in (("descriptors", "descriptor"), ("methods", "matcher"),
                                    ("matchers", "matcher")):
                for spec in cfg.get(section) or []:
                    label = spec.get("label") or spec.get("name")
                    specs.setdefault((column, label), {})[run_name] = spec
                    if section == "descriptors":
                        out.descriptor_names[label] = spec.get("name", label)
                        name = str(spec.get("name", label))
                        if name not in kinds:
                            kinds[name] = _descriptor_kind(name)
                        if kinds[name][0] == "baseline":
                            out.baselines.add(label)
                        if kinds[name][1]:
                            out.learned.add(label)
                    elif section == "methods":
                        out.baselines.add(label)
                        out.method_names[label] = spec.get("name", label)
                    else:
                        out.matchers[label] = spec.get("name")
            entries = cfg.get("datasets") or []
            by_label = {spec.get("label") or spec.get("name"): spec for spec in entries}
            for label, spec in by_label.items():
                out.dataset_names[label] = spec.get("name", "")
                source = by_label.get(spec.get("fit_on") or label, spec)
                out.dataset_train[label] = source.get("name", "")
        if len(runs) > 1:
            for (column, label), by_run in specs.items():
                for run_name, suffix in differing_params(by_run).items():
                    if suffix:
                        out.labels[(run_name, column, label)] = f"{label}{suffix}"
        return out

    def relabel(self, frame: pd.DataFrame, run_name: str) -> pd.DataFrame:
        """``frame`` with its descriptor/matcher labels carrying the differing parameters."""
        if not self.labels or frame.empty:
            return frame
        frame = frame.copy()
        for column in ("descriptor", "matcher"):
            if column in frame:
                frame[column] = frame[column].map(
                    lambda v, c=column: self.labels.get((run_name, c, v), v))
        return frame

    @property
    def several(self) -> bool:
        return len(self.runs) > 1

    def tables(self) -> dict[str, pd.DataFrame]:
        """The runs' tables concatenated, with a ``run`` column ("" for a single run)."""
        out = {}
        for name in ("scores", "curves", "timings", "errors", "pairs"):
            frames = []
            for run_name, results in self.runs:
                frame = self.relabel(getattr(results, name).copy(), run_name)
                frame["run"] = run_name if self.several else ""
                frames.append(frame)
            # a run without rows (one resumed under a new plan, its cells not yet run) adds
            # its columns but no rows: concatenated, its empty object columns would turn
            # every run's numbers into objects
            columns = list(dict.fromkeys(c for frame in frames for c in frame.columns))
            kept = [frame for frame in frames if len(frame)] or frames
            out[name] = pd.concat(kept, ignore_index=True).reindex(columns=columns)
        return out

    def view_name(self, dataset: str) -> str:
        """Dataset label and loader name together (the mesh views key on the name)."""
        return f"{dataset} {self.dataset_names.get(dataset, '')}".strip()


def _flatten(prefix: str, value: Any, out: dict[str, str]) -> None:
    """Leaves of a configuration by key path: ``descriptors[wks].params.k`` (list items
    that are tables are keyed by their ``label``, else ``name``, else position)."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        for i, item in enumerate(value):
            key = item.get("label") or item.get("name") or i
            _flatten(f"{prefix}[{key}]", item, out)
    else:
        out[prefix] = json.dumps(jsonable(value), sort_keys=True)


def config_differences(inputs: ReportInputs) -> pd.DataFrame:
    """Configuration entries that differ between the runs: one row per key path, one
    column per run ("–" where a run lacks that entry)."""
    flat = []
    for _, res in inputs.runs:
        out: dict[str, str] = {}
        _flatten("", res.meta.get("config") or {}, out)
        flat.append(out)
    keys = sorted(set().union(*flat))
    rows = [{"setting": k, **{name: f.get(k, "–") for (name, _), f in zip(inputs.runs, flat, strict=True)}}
            for k in keys if len({f.get(k) for f in flat}) > 1]
    return pd.DataFrame(rows)


def run_row(name: str, res: RunResults) -> dict[str, Any]:
    meta = res.meta
    machine = meta.get("machine") or {}
    return {"run": name, "path": str(res.path), "shapebench": meta.get("shapebench"),
            "git": (meta.get("git_commit") or "unknown")[:10], "seed": meta.get("seed"),
            "started": meta.get("started"), "finished": meta.get("finished") or "not finished",
            "wall s": "–" if meta.get("wall_seconds") is None else meta["wall_seconds"],
            "jobs": meta.get("jobs"), "cores": machine.get("cores"),
            "GPU": machine.get("gpu") or "none", "python": machine.get("python"),
            "platform": machine.get("platform")}


#: Columns of :func:`omissions`.
OMISSION_COLUMNS = ("run", "dataset", "series", "reason", "detail", "cell")


def _cell_names(run_dir: Path, cell_id: str) -> tuple[str, str]:
    """``(dataset, series)`` of a cell from its ``cell.json`` ("?" where unreadable)."""
    try:
        info = json.loads((run_dir / "cells" / cell_id / "cell.json").read_text())
    except (OSError, ValueError):
        return "?", "?"
    from shapebench.reports.figures import series_name

    if not isinstance(info, dict) or not {"descriptor", "matcher"} <= set(info):
        return str(info.get("dataset", "?")) if isinstance(info, dict) else "?", "?"
    return str(info.get("dataset", "?")), series_name({"descriptor": info["descriptor"],
                                                        "matcher": info["matcher"]})


def omissions(inputs: ReportInputs) -> pd.DataFrame:
    """Every planned cell of the runs that the report's tables leave out, and why.

    Reasons: ``corrupt`` (a file does not match its checksum or cannot be read: the
    cell is skipped by :func:`~shapebench.run.results.load_run`), ``unfinished`` (planned in
    ``run.json`` but no finished cell folder: the run was stopped or is still running),
    ``failed`` (the cell ran and recorded an error; its error rows are in the Errors
    section). Columns :data:`OMISSION_COLUMNS`.
    """
    rows = []
    for run_name, res in inputs.runs:
        run_dir = Path(res.path)
        for cell_id, problem in sorted(res.skipped.items()):
            dataset, series = _cell_names(run_dir, cell_id)
            rows.append({"run": run_name, "dataset": dataset, "series": series, "reason": "corrupt",
                         "detail": str(problem)[:300], "cell": cell_id})
        planned = res.meta.get("cells")
        if planned is not None:
            done = finished_cells(run_dir)
            state = ("the run is not finished (stopped, or still running)" if not res.meta.get("finished")
                     else "the run finished without it")
            tabled = set(res.scores.get("cell_id", ())) | set(res.errors.get("cell_id", ()))
            for cell_id in planned:
                if cell_id not in done and cell_id not in res.skipped and cell_id not in tabled:
                    rows.append({"run": run_name, "dataset": "?", "series": "?", "reason": "unfinished",
                                 "detail": f"planned in run.json, no finished cell folder: {state}",
                                 "cell": cell_id})
        errors = res.errors
        if len(errors):
            from shapebench.reports.figures import series_name

            failed = [c for c in (res.meta.get("failed_cells") or []) if c not in res.skipped]
            failed_ids = set(failed) | set(errors["cell_id"].dropna())
            for cell_id in sorted(failed_ids):
                err = errors[errors["cell_id"] == cell_id]
                if err.empty:
                    dataset, series = _cell_names(run_dir, cell_id)
                    detail = "recorded as failed in run.json"
                else:
                    first = err.iloc[0]
                    dataset, series = str(first["dataset"]), series_name(first)
                    detail = f"{first['stage']}: {first['error_type']}: {str(first['message'])[:200]}"
                scored = res.scores["cell_id"].eq(cell_id).any() if len(res.scores) else False
                rows.append({"run": run_name, "dataset": dataset, "series": series,
                             "reason": "failed" + (" (partly scored)" if scored else ""),
                             "detail": detail, "cell": cell_id})
    return pd.DataFrame(rows, columns=list(OMISSION_COLUMNS))
