"""The report's tables: summary tables per dataset, per-pair tables, leaderboards.

Pure functions of the runs' tidy tables (:mod:`shapebench.run.results`), each rendered as HTML
and as a Markdown pipe table. Columns come from the registered metrics' declarations
(:func:`shapebench.evaluation.metrics.report_columns`), plugins included.
"""

from __future__ import annotations

import html
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shapebench.evaluation.metrics import DEFAULT_METRICS, Column, report_columns
from shapebench.run.results import RunResults


# Columns of the summary tables: (metric, label, higher is better, normalization, unit),
# from the metrics' own column info (shapebench.evaluation.metrics), plugins included.
def descriptor_columns() -> tuple[Column, ...]:
    """Columns of the descriptor tables: every registered descriptor metric's."""
    return report_columns("descriptor")


def match_columns() -> tuple[Column, ...]:
    """Columns of the correspondence tables: every registered correspondence metric's."""
    return report_columns("match")


_GD = "geodesic_diameter"

#: The default metrics' columns (what a run that names no metrics shows).
DESCRIPTOR_COLUMNS = report_columns("descriptor", list(DEFAULT_METRICS))
MATCH_COLUMNS = report_columns("match", list(DEFAULT_METRICS))


def own_protocol(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows of the harness's own protocol: rows without a ``protocol`` column, or whose
    protocol is empty or ``shapebench``. Rows scored under another named protocol are
    tabled apart (:func:`protocol_table`), never mixed into these columns."""
    if "protocol" not in frame:
        return frame
    protocol = frame["protocol"].fillna("")
    return frame[(protocol == "") | (protocol == "shapebench")]


def protocol_table(scores: pd.DataFrame, dataset: str) -> pd.DataFrame:
    """Mean geodesic error x100 of each correspondence series under each protocol of the
    run (one column per protocol; empty when the run names none but ``shapebench``)."""
    from shapebench.reports.figures import series_name
    from shapebench.reports.published import our_mean_errors

    if "protocol" not in scores or not (scores["protocol"].fillna("shapebench")
                                        .replace("", "shapebench") != "shapebench").any():
        return pd.DataFrame()
    ours = our_mean_errors(scores, dataset, series_name)
    if ours.empty:
        return pd.DataFrame()
    table = ours.pivot_table(index="series", columns="protocol", values="value", aggfunc="mean")
    table.columns.name = None
    return table.round(3).reset_index()


def summary_table(scores: pd.DataFrame, dataset: str, columns: tuple, kind: str) -> pd.DataFrame:
    """One row per series, one column per metric (as stored in ``scores``).

    ``kind="descriptor"`` takes descriptor cells (no matcher), ``"match"`` matcher and
    method cells. A value is the ``value`` of the score row of that series, metric and
    normalization (the mean if a series somehow has several).
    """
    from shapebench.reports.figures import series_name
    from shapebench.reports.stats import seed_spread

    frame = own_protocol(scores[scores["dataset"] == dataset])
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    cells: dict[str, dict[str, dict[Any, list[float]]]] = {}
    for metric, label, _, normalization, _ in columns:
        sub = frame[frame["metric"] == metric]
        if normalization is not None and "normalization" in sub:
            sub = sub[sub["normalization"].fillna("") == normalization]
        for _, row in sub.iterrows():
            seed = row.get("seed") if "seed" in row and not pd.isna(row.get("seed")) else None
            (cells.setdefault(series_name(row), {}).setdefault(label, {})
             .setdefault(seed, []).append(float(row["value"])))
    spread = {(s, k): seed_spread(v) for s, d in cells.items() for k, v in d.items()}
    table = pd.DataFrame.from_dict({s: {k: spread[(s, k)][0] for k in d} for s, d in cells.items()},
                                   orient="index")
    ordered = [label for _, label, *_ in columns if label in table.columns]
    table = table[ordered].sort_index() if len(table) else table
    # mean +- std over seeds, where a series has several (learned descriptors)
    table.attrs["seeds"] = {key: (std, n) for key, (_, std, n) in spread.items() if n > 1}
    return table


def attach_cis(table: pd.DataFrame, pairs: pd.DataFrame, dataset: str, columns: tuple, kind: str
               ) -> pd.DataFrame:
    """Store the bootstrap CIs over pairs of ``table``'s cells in ``table.attrs["ci"]``."""
    from shapebench.reports.figures import series_name
    from shapebench.reports.stats import pair_cis, pair_metric

    frame = pairs[pairs["dataset"] == dataset]
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    metrics = {label: pair_metric(metric, normalization) for metric, label, _, normalization, _ in columns}
    table.attrs["ci"] = pair_cis(frame, metrics, series_name)
    return table


def pairs_table(pairs: pd.DataFrame, dataset: str, kind: str) -> pd.DataFrame:
    """Per-pair values of one dataset, one row per series and pair, worst pair first.

    Sorted by the first per-pair key the registered metrics of that kind declare
    (``MetricInfo.pair_sort``: mean geodesic error ÷ geodesic diameter descending for
    matches, CMC@10 ascending for descriptors, a plugin's after the built-ins); the
    columns are the stored per-pair metrics.
    """
    from shapebench.reports.figures import series_name

    frame = own_protocol(pairs[pairs["dataset"] == dataset])
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    if frame.empty:
        return pd.DataFrame()
    frame = frame.assign(series=frame.apply(series_name, axis=1))
    wide = frame.pivot_table(index=["series", "source", "target"], columns="metric", values="value",
                             aggfunc="mean").reset_index()
    wide.columns.name = None
    from shapebench.evaluation.metrics import report_pair_sorts

    for metric, higher in report_pair_sorts(kind):  # the registered metrics' declarations
        if metric in wide:
            wide = wide.sort_values(metric, ascending=higher, kind="stable")
            break
    return wide.reset_index(drop=True)


def _best(table: pd.DataFrame, columns: tuple) -> dict[str, float]:
    best = {}
    for _, label, higher, *_ in columns:
        if label in table and table[label].notna().any():
            best[label] = table[label].max() if higher else table[label].min()
    return best


def _units(columns: tuple) -> dict[str, str]:
    return {label: unit for _, label, _, _, unit in columns}


def _fmt(value: float, unit: str) -> str:
    if pd.isna(value):
        return "–"
    return f"{100 * value:.1f}" if unit == "%" else f"{value:.3f}"


def decimals_text(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with its numeric columns as the tables' text (:func:`_fmt`: three
    decimals, so 1.900 beside 1.899 rather than 1.9; '–' for a missing value)."""
    out = frame.copy()
    for column in frame.columns:
        if pd.api.types.is_numeric_dtype(frame[column]):
            out[column] = [_fmt(v, "") for v in frame[column]]
    return out


def header(label: str, columns: tuple) -> str:
    for _, lab, higher, _, unit in columns:
        if lab == label:
            return f"{label}{' (%)' if unit == '%' else ''} {'↑' if higher else '↓'}"
    return label


def _spread_text(value: float, unit: str) -> str:
    return f"{100 * value:.1f}" if unit == "%" else f"{value:.3f}"


def _table_cells(table: pd.DataFrame, columns: tuple, bold: Callable[[str], str],
                 is_baseline: Callable[[str], bool]) -> list[tuple[str, list[str]]]:
    """Cell texts: ``value [± std over seeds] [low, high]`` (bootstrap CI over pairs),
    the best value of a column in bold."""
    best, units = _best(table, columns), _units(columns)
    cis, seeds = table.attrs.get("ci", {}), table.attrs.get("seeds", {})
    rows = []
    for name, row in table.iterrows():
        cells = []
        for col in table.columns:
            unit = units.get(col, "")
            text = _fmt(row[col], unit)
            if col in best and not pd.isna(row[col]) and np.isclose(row[col], best[col]):
                text = bold(text)
            if (name, col) in seeds and not pd.isna(row[col]):
                std, n = seeds[(name, col)]
                text += f" ± {_spread_text(std, unit)} ({n} seeds)"
            low, high, _ = cis.get((name, col), (np.nan, np.nan, 0))
            if not pd.isna(row[col]) and not pd.isna(low):
                text += f" [{_spread_text(low, unit)}, {_spread_text(high, unit)}]"
            cells.append(text)
        rows.append((f"{name} †" if is_baseline(str(name)) else str(name), cells))
    return rows


def table_html(table: pd.DataFrame, columns: tuple, is_baseline: Callable[[str], bool] = lambda _: False
               ) -> str:
    """The summary table as HTML: best per column in bold, arrows for the better direction."""
    if table.empty:
        return "<p><em>no results</em></p>"
    head = "".join(f"<th>{html.escape(header(c, columns))}</th>" for c in table.columns)
    body = "".join(
        f"<tr><th>{html.escape(name)}</th>{''.join(f'<td>{c}</td>' for c in cells)}</tr>"
        for name, cells in _table_cells(table, columns, lambda t: f"<b>{t}</b>", is_baseline))
    return f"<table><thead><tr><th>series</th>{head}</tr></thead><tbody>{body}</tbody></table>"


def table_markdown(table: pd.DataFrame, columns: tuple,
                   is_baseline: Callable[[str], bool] = lambda _: False) -> str:
    """The summary table as a Markdown pipe table (best in bold)."""
    if table.empty:
        return "_no results_\n"
    lines = ["| series | " + " | ".join(header(c, columns) for c in table.columns) + " |",
             "|---|" + "---:|" * len(table.columns)]
    for name, cells in _table_cells(table, columns, lambda t: f"**{t}**", is_baseline):
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def frame_html(frame: pd.DataFrame, text: bool = False) -> str:
    """A DataFrame as an HTML table (``text``: left-aligned cells, for non-numeric tables)."""
    return frame.to_html(index=False, border=0, na_rep="–", escape=True,
                         classes="text" if text else None)


def frame_markdown(frame: pd.DataFrame) -> str:
    """A DataFrame as a Markdown pipe table (no optional dependency)."""
    def cell(v: Any) -> str:
        text = "–" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)
        return text.replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(str, frame.columns)) + " |",
             "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def leaderboard(tables: Mapping[str, pd.DataFrame], columns: tuple) -> pd.DataFrame:
    """The best value of each series over all runs, per metric, with the run that gave it.

    ``tables`` maps a dataset to its summary table (series ``"run: label + matcher"``).
    Series of different runs that differ only in their parameters (``wks[k=30]``,
    ``wks[k=60]``) are one row. Columns: dataset, series, then one per metric with text
    ``"82.3 (b: wks[k=60])"``.
    """
    from shapebench.reports.figures import _base, matcher_of

    units = _units(columns)
    higher = {label: h for _, label, h, *_ in columns}
    rows = []
    for dataset, table in tables.items():
        if table.empty:
            continue
        keys = {name: _base(name) + (" + " + _base(matcher_of(name)) if matcher_of(name) else "")
                for name in table.index}
        for key in sorted(set(keys.values())):
            sub = table.loc[[n for n, k in keys.items() if k == key]]
            row: dict[str, Any] = {"dataset": dataset, "series": key}
            for col in table.columns:
                values = sub[col].dropna()
                if not len(values):
                    row[col] = "–"
                    continue
                best = values.idxmax() if higher.get(col, True) else values.idxmin()
                row[col] = f"{_fmt(values[best], units.get(col, ''))} ({best.split(' + ')[0]})"
            rows.append(row)
    return pd.DataFrame(rows)


def console_summary(run_dirs: Sequence[str | Path] | RunResults) -> str:
    """The report's two summary tables per dataset as plain text (for the end of ``run``).

    Descriptors (CMC, ROC) and correspondences (correct-match rates, mean error) are
    separate tables, so no cell is empty for want of a metric; a value the run lacks is
    "–". CMC and correct-match columns in %.
    """
    if isinstance(run_dirs, RunResults):
        scores = run_dirs.scores.assign(run="")
    else:
        from shapebench.reports.inputs import ReportInputs

        scores = ReportInputs.load(run_dirs).tables()["scores"]
    blocks = []
    for dataset in sorted(set(scores["dataset"].dropna())):
        for title, columns, kind in (("descriptors", descriptor_columns(), "descriptor"),
                                     ("correspondences", match_columns(), "match")):
            table = summary_table(scores, dataset, columns, kind)
            if table.empty:
                continue
            units = _units(columns)
            text = pd.DataFrame({header(c, columns): [_fmt(v, units.get(c, "")) for v in table[c]]
                                 for c in table.columns}, index=table.index)
            text.index.name = None
            blocks.append(f"{dataset}: {title}\n{text.to_string()}")
    return "\n\n".join(blocks) + ("\n" if blocks else "")
