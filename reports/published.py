"""The field's published results as data, and where the report sets them beside ours.

The table is ``references/published.toml`` (versioned with the package; its header says
what every key means and where each value comes from): one row per published number, with
the method, the benchmark (a registered dataset name: ``faust_r``, ``scape_r``, ...; or the
seed paper's ``FAUST`` / ``SCAPE`` / ``TOSCA``), its training set, supervision, protocol
facts (in the vocabulary of :mod:`shapebench.evaluation.protocols`; a row naming a protocol, e.g. the
ULRSSM family's ``ulrssm``, takes that protocol's facts; unknown facts are empty),
test-time adaptation, split, value (x100), source and grade. :func:`load_published` reads
and checks it into a DataFrame; :func:`published_beside` sets one benchmark's published
rows beside the run's own, each published row marked **same protocol** or
**differs: pairs, geodesics, ...** against the protocol of our rows.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shapebench.datasets.field import field_benchmarks, records
from shapebench.evaluation.protocols import FACTS, UnknownProtocolError, get_protocol

PUBLISHED = "published.toml"
VERSION = 1

#: The seed paper's datasets (its rows are in ``references/published.toml``); the field's
#: benchmarks are their records' (:func:`shapebench.datasets.field.field_benchmarks`).
PAPER_BENCHMARKS = ("FAUST", "SCAPE", "TOSCA")
SUPERVISION = ("supervised", "unsupervised", "axiomatic", "")
TTA = ("yes", "no", "")
GRADES = ("P", "Q", "N")

#: Short source names of the table, in full.
SOURCES = {
    "MDND": "MDND: Unsupervised Learning Guided by Non-Differentiable Refinement for Shape "
            "Correspondence",
    "TM": "TokenMatch: 3D Mesh Correspondence Transformer with Curvature-Guided Tokenisation",
    "SSC": "Spatial-Spectral Coupling as Attention: Scaling Shape Correspondence to "
           "High-Resolution Surfaces",
}

#: Columns of :func:`load_published` (text columns are "" where the table leaves them out).
COLUMNS = ("method", "benchmark", "train", "supervision", "protocol", *FACTS, "tta", "split",
           "metric", "value", "spread", "source", "grade", "note", "ours", "ours_matcher", "label")
_REQUIRED = ("method", "benchmark", "value", "source", "grade")
_TEXT = tuple(c for c in COLUMNS if c not in ("value", "spread"))


class PublishedTableError(ValueError):
    """A row of the published-results table is malformed (the message names the row)."""


def _check_row(i: int, row: Mapping[str, Any], where: str) -> dict[str, Any]:
    name = f"{where} row {i + 1} ({row.get('method', '?')!r}, {row.get('benchmark', '?')!r})"
    if not isinstance(row, Mapping):
        raise PublishedTableError(f"{where} row {i + 1}: not a table ({row!r})")
    unknown = sorted(set(row) - set(COLUMNS))
    if unknown:
        raise PublishedTableError(f"{name}: unknown key(s) {', '.join(unknown)}; keys: "
                                  f"{', '.join(COLUMNS)}")
    missing = [k for k in _REQUIRED if row.get(k) in (None, "")]
    if missing:
        raise PublishedTableError(f"{name}: missing {', '.join(missing)}")
    out: dict[str, Any] = {c: "" for c in _TEXT}
    for key, value in row.items():
        if key in ("value", "spread"):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
                raise PublishedTableError(f"{name}: {key} must be a number, got {value!r}")
            out[key] = float(value)
        elif not isinstance(value, str):
            raise PublishedTableError(f"{name}: {key} must be text, got {value!r}")
        else:
            out[key] = value
    out.setdefault("spread", np.nan)
    out["metric"] = out["metric"] or "mean_error"
    benchmarks = field_benchmarks() + PAPER_BENCHMARKS
    for key, choices in (("benchmark", benchmarks), ("supervision", SUPERVISION), ("tta", TTA)):
        if out[key] not in choices:
            raise PublishedTableError(f"{name}: {key} = {out[key]!r} is not one of "
                                      f"{', '.join(repr(c) for c in choices)}")
    grades = [g.strip() for g in out["grade"].split(",")]
    if not grades or any(g not in GRADES for g in grades):
        raise PublishedTableError(f"{name}: grade = {out['grade']!r}: give P, Q or N (or several, "
                                  "comma-separated), as the reference grades the value")
    if out["protocol"]:
        try:
            facts = get_protocol(out["protocol"]).facts()
        except UnknownProtocolError as exc:
            raise PublishedTableError(f"{name}: {exc}") from None
        for fact, value in facts.items():
            if out[fact] and out[fact] != value:
                raise PublishedTableError(f"{name}: {fact} = {out[fact]!r} contradicts protocol "
                                          f"{out['protocol']!r} ({fact} = {value!r})")
            out[fact] = value
    else:
        from shapebench.evaluation.protocols import _CHOICES

        for fact in FACTS:
            if out[fact] and out[fact] not in _CHOICES[fact]:
                raise PublishedTableError(f"{name}: {fact} = {out[fact]!r} is not one of "
                                          f"{', '.join(_CHOICES[fact])}")
    return out


def check_published(rows: Sequence[Mapping[str, Any]], where: str = PUBLISHED) -> pd.DataFrame:
    """The rows as a DataFrame (:data:`COLUMNS`), each checked: required keys, vocabulary,
    numbers, a protocol's facts. Raises :class:`PublishedTableError` naming the bad row."""
    checked = [_check_row(i, row, where) for i, row in enumerate(rows)]
    frame = pd.DataFrame(checked, columns=list(COLUMNS))
    dup = frame.duplicated(["method", "benchmark", "train", "split", "metric"], keep=False)
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[1])
        raise PublishedTableError(f"{where} row {i + 1} ({frame.loc[i, 'method']!r}, "
                                  f"{frame.loc[i, 'benchmark']!r}): a second value for the same "
                                  "method, benchmark, training set, split and metric")
    return frame


def load_published(path: str | Path | None = None) -> pd.DataFrame:
    """The published-results table: by default the rows of every benchmark record
    (:mod:`shapebench.datasets.field`, in column order), then the seed paper's rows of the
    package's ``references/published.toml``; else the table at ``path`` alone.

    Returns
    -------
    DataFrame
        One row per published number, columns :data:`COLUMNS`; ``value`` x100 (mean
        geodesic error, or % for the seed paper's ``cmc@50`` / ``correct@0.3`` rows).

    Raises
    ------
    PublishedTableError
        A malformed row (named by its position, method and benchmark), or a table of
        another version.
    """
    frames: list[pd.DataFrame] = []
    if path is None:  # a record's rows are checked alone (their errors name the record):
        for record in records().values():  # a duplicate needs one benchmark, so one record
            own = [{**row, "benchmark": record.name} for row in record.published]
            frames.append(check_published(own, f"datasets/{record.source}"))
        where = PUBLISHED
        text = resources.files("shapebench.reports").joinpath("references", PUBLISHED).read_text(
            encoding="utf-8")
    else:
        where = str(path)
        text = Path(path).read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PublishedTableError(f"{where}: not valid TOML ({exc})") from None
    if data.get("version") != VERSION:
        raise PublishedTableError(f"{where}: version {data.get('version')!r}; this shapebench "
                                  f"reads version {VERSION}")
    frames.append(check_published(data.get("rows") or [], where))
    return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]


def benchmarks_of(dataset_name: str) -> list[str]:
    """The benchmarks of the published table a run's dataset counts for.

    ``dataset_name`` is the dataset's registered (loader) name, not its label: a field
    benchmark's own name (``faust_r`` -> ``faust_r``) and the seed paper's dataset whose
    name it contains (``faust_r`` -> ``FAUST``, ``tosca_r`` -> ``TOSCA``).
    """
    name = str(dataset_name)
    out = [name] if name in field_benchmarks() else []
    low = name.lower()
    out += [key for key in PAPER_BENCHMARKS if key.lower() in low]
    return out


# -- beside our rows --------------------------------------------------------------------------
#: The ``normalization`` of a protocol's ``mean_error`` score rows; rows without a
#: ``protocol`` column are the built-in geodesic_error metric's (``sqrt_area``).
def _our_protocols(scores: pd.DataFrame) -> pd.Series:
    if "protocol" not in scores:
        return pd.Series("shapebench", index=scores.index)
    return scores["protocol"].fillna("shapebench").replace("", "shapebench")


def our_mean_errors(scores: pd.DataFrame, dataset: str, series: Any) -> pd.DataFrame:
    """Our mean geodesic errors on ``dataset``, one row per series and protocol.

    A row scored under a named protocol (``protocol`` column) counts under it; rows
    without it are the harness's own (``shapebench``: the built-in metric's
    ``mean_error / sqrt_area``). Columns: series, protocol, value (x100), seeds.
    """
    frame = scores[(scores["dataset"] == dataset) & (scores["metric"] == "mean_error")
                   & (scores["matcher"] != "-")]
    frame = frame.assign(protocol=_our_protocols(frame))
    norm = frame["normalization"].fillna("") if "normalization" in frame else pd.Series("", frame.index)

    def wanted(protocol: str) -> str:
        """The normalisation of a protocol's mean_error rows (its fact, as the runner
        writes it); the harness's own rows are the built-in metric's ``sqrt_area``."""
        if protocol == "shapebench":
            return "sqrt_area"
        try:
            return get_protocol(protocol).normalization
        except UnknownProtocolError:
            return ""
    frame = frame[[n == wanted(p) or (wanted(p) == "" and n != "geodesic_diameter")
                   for n, p in zip(norm, frame["protocol"], strict=True)]]
    if frame.empty:
        return pd.DataFrame(columns=["series", "protocol", "value", "seeds"])
    frame = frame.assign(series=frame.apply(series, axis=1))
    # mean and standard deviation over a series' seeds (one cell per seed)
    out = frame.groupby(["series", "protocol"], as_index=False).agg(
        value=("value", "mean"), std=("value", "std"), seeds=("value", "size"))
    out["value"] = 100 * out["value"]
    out["std"] = 100 * out["std"]  # NaN with one seed
    return out


def field_table(scores: pd.DataFrame, columns: Mapping[str, tuple[str, str]], series: Any,
                table: pd.DataFrame | None = None,
                supervision: Mapping[str, str] | None = None) -> pd.DataFrame:
    """The field's table: benchmarks as columns, pipelines as rows, mean ± std x100.

    Parameters
    ----------
    scores : DataFrame
        The runs' scores.
    columns : mapping
        ``dataset label -> (benchmark, trained on)``, loader names (``("scape_r",
        "faust_r")`` for SCAPE_r scored with fits on FAUST_r), for the field benchmarks of
        the runs, in column order.
    series : callable
        Row -> series name (the report's).
    table : DataFrame, optional
        The published rows (default :func:`load_published`).
    supervision : mapping, optional
        Our series -> ``supervised`` / ``axiomatic`` (:func:`series_supervision`).

    Returns
    -------
    DataFrame
        One row per pipeline of ours and protocol (``PIPELINE [protocol]``: the runs'
        rows of one pipeline merged where each column has it from one run, a ``runs``
        column naming them; see :func:`_merged_pipelines`), then one per published
        method; a column ``supervision`` and one per dataset label. Our cells:
        ``mean ± std`` over seeds (``mean (1 seed)`` with one, ``mean (the same in 3
        seeds)`` where every seed gave the same value: a seed-free pipeline, such as WKS +
        fmap+zoomout, whose replicates score one set of maps); published cells: their
        value (± their spread), marked ``[protocol; grade]`` (``?``: not stated; ``TTA``
        where it used test-time adaptation); a row whose source states its split names it
        (DeepFAFM's two SMAL_r splits are two rows), so that
        only cells of the same protocol are read side by side. Published rows appear in
        the columns of their benchmark trained where they were (a row without ``train``
        only in the column trained on the benchmark itself).
    """
    table = load_published() if table is None else table
    rows: dict[str, dict[str, str]] = {}
    order: list[str] = []

    def cell(name: str) -> dict[str, str]:
        if name not in rows:
            rows[name] = {}
            order.append(name)
        return rows[name]

    ours = [(label, r) for label in columns
            for r in our_mean_errors(scores, label, series).itertuples()]
    merged = _merged_pipelines([(label, r.series, r.protocol) for label, r in ours])
    for label, r in ours:
        if r.seeds > 1 and r.std == 0:  # a seed-free pipeline: its replicates share maps
            text = f"{r.value:.2f} (the same in {r.seeds} seeds)"
        elif r.seeds > 1 and pd.notna(r.std):
            text = f"{r.value:.2f} ± {r.std:.2f}"
        else:
            text = f"{r.value:.2f} (1 seed)"
        name, run = merged[(r.series, r.protocol)]
        row = cell(f"{name} [{r.protocol}]")
        row[label] = text
        row["supervision"] = (supervision or {}).get(r.series, "")
        if run and run not in row.get("runs", "").split(", "):
            row["runs"] = ", ".join(filter(None, [row.get("runs", ""), run]))
    for label, (benchmark, trained) in columns.items():
        pub = table[(table["benchmark"] == benchmark) & (table["metric"] == "mean_error")]
        for r in pub.itertuples():
            train = str(r.train or "")
            if not (train == trained or (train == "" and trained == benchmark)):
                continue
            spread = "" if pd.isna(r.spread) else f" ± {r.spread:g}"
            split = str(getattr(r, "split", "") or "")  # where the source states it
            tta = "; TTA" if getattr(r, "tta", "") == "yes" else ""
            mark = f"[{r.protocol or '?'}; {r.grade or '?'}{tta}]"
            row = cell(f"{r.method} (split {split})" if split else str(r.method))
            row["supervision"] = str(r.supervision or "?")
            row[label] = f"{float(r.value):.2f}{spread} {mark}"
    frame = pd.DataFrame([{"pipeline": name, **rows[name]} for name in order])
    if frame.empty:
        return frame
    keep = ["pipeline", *(["runs"] if "runs" in frame else []), "supervision",
            *[c for c in columns if c in frame]]
    return frame.reindex(columns=keep).fillna("")


def _merged_pipelines(cells: list[tuple[str, str, str]]) -> dict[tuple[str, str], tuple[str, str]]:
    """``(series, protocol) -> (row name, run)`` for the field table's rows of ours.

    ``cells`` are ``(column, series, protocol)``. Series of several runs (``run: pipeline``,
    :func:`~shapebench.reports.figures.series_name`) that are the same pipeline under the
    same protocol share one row, named by the pipeline, when no column has it from more
    than one run (FAUST_r's run and SMAL_r's run of ``wks + fmap+zoomout``); where two runs
    give the same column, each keeps its own row, named with its run.
    """
    from shapebench.reports.figures import run_of

    def pipeline(name: str) -> str:
        return name.split(": ", 1)[1] if run_of(name) else name

    groups: dict[tuple[str, str], list[tuple[str, str]]] = {}
    for column, name, protocol in cells:
        groups.setdefault((pipeline(name), protocol), []).append((column, name))
    out = {}
    for (base, protocol), members in groups.items():
        columns = [column for column, _ in members]
        shared = len(columns) == len(set(columns))
        for _, name in members:
            out[(name, protocol)] = ((base, run_of(name)) if shared else (name, ""))
    return out


def protocol_mark(row: Mapping[str, Any], ours: str) -> str:
    """``"same protocol"`` or ``"differs: pairs, geodesics, ..."``: a published row's facts
    against protocol ``ours`` (an unknown fact differs), and TTA where it used some."""
    try:
        protocol = get_protocol(ours)
    except UnknownProtocolError:
        return f"differs: unknown protocol {ours}"
    from shapebench.evaluation.protocols import differences

    diff = differences({f: row.get(f, "") for f in FACTS}, protocol)
    if row.get("tta") == "yes":
        diff.append("test-time adaptation")
    return "same protocol" if not diff else "differs: " + ", ".join(diff)


def _grade_text(grade: str) -> str:
    return "".join(f"[{g.strip()}]" for g in str(grade).split(","))


def published_beside(benchmark: str, ours: pd.DataFrame, supervision: Mapping[str, str],
                     table: pd.DataFrame | None = None) -> pd.DataFrame:
    """One benchmark's published rows and ours in one table, ranked by value (lower first).

    ``ours`` is :func:`our_mean_errors`; ``supervision`` maps our series to
    ``supervised`` / ``axiomatic``. Every published row carries its source and grade and,
    for each protocol of our rows, its mark (:func:`protocol_mark`); ours are marked
    ``this report``. Columns: rank, method / series, value (x100), train, supervision,
    TTA, split, protocol, one ``vs <protocol>`` column per protocol of ours, source.
    """
    table = load_published() if table is None else table
    pub = table[(table["benchmark"] == benchmark) & (table["metric"] == "mean_error")]
    protocols = sorted(set(ours["protocol"])) if len(ours) else ["shapebench"]
    rows = []
    for _, r in ours.iterrows():
        rows.append({"method / series": r["series"], "value (x100)": float(r["value"]),
                     "±": np.nan, "train": "this run", "supervision": supervision.get(r["series"], ""),
                     "TTA": "no", "split": "", "protocol": r["protocol"],
                     **{f"vs {p}": ("this report" if p == r["protocol"] else "") for p in protocols},
                     "source": "this report" + (f" ({int(r['seeds'])} seeds)" if r["seeds"] > 1 else "")})
    for _, r in pub.iterrows():
        rows.append({"method / series": r["method"], "value (x100)": float(r["value"]),
                     "±": r["spread"], "train": r["train"] or "?", "supervision": r["supervision"] or "?",
                     "TTA": r["tta"] or "?", "split": r["split"], "protocol": r["protocol"] or "?",
                     **{f"vs {p}": protocol_mark(r, p) for p in protocols},
                     "source": f"published: {r['source']} {_grade_text(r['grade'])}"
                               + (f"; {r['note']}" if r["note"] else "")})
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    frame = frame.sort_values("value (x100)", kind="stable").reset_index(drop=True)
    frame.insert(0, "rank", np.arange(1, len(frame) + 1))
    return frame


#: Methods that read another codebase's output (``shapebench score``, ``[[methods]] name =
#: "maps"``): how those maps were trained is not known to the run.
FILE_METHODS = ("maps",)
UNKNOWN_SUPERVISION = "unknown (maps read from files)"


def series_supervision(series: Sequence[str], learned: set[str], methods: set[str],
                       external: set[str] = frozenset()) -> dict[str, str]:
    """``supervised`` for a series whose descriptor learns from ground-truth correspondences
    (its class declares ``info.learned``: OSD, triplet CNN, DiffusionNet) or that is an
    end-to-end method (RF, CN), :data:`UNKNOWN_SUPERVISION` for a method in ``external``
    (maps read from files: :data:`FILE_METHODS`), ``axiomatic`` otherwise (labels in
    ``learned``, ``methods`` and ``external``)."""
    from shapebench.reports.figures import _base

    def kind(name: str) -> str:
        if _base(name) in external:
            return UNKNOWN_SUPERVISION
        return "supervised" if _base(name) in learned | methods else "axiomatic"
    return {name: kind(name) for name in series}
