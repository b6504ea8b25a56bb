"""The runs' tables concatenated for a report (shapebench.reports.inputs)."""

from __future__ import annotations

from types import SimpleNamespace

import pandas as pd

from shapebench.reports.inputs import ReportInputs
from shapebench.reports.tables import protocol_table


def _results(scores: pd.DataFrame) -> SimpleNamespace:
    empty = pd.DataFrame()
    return SimpleNamespace(scores=scores, curves=empty, timings=empty, errors=empty, pairs=empty)


def test_a_run_without_rows_leaves_the_other_runs_numbers_numeric():
    # A run resumed under a new plan has no rows yet; its empty, object-typed columns must
    # not turn the other runs' values into objects (the tables would print 8.583721618159485).
    rows = pd.DataFrame({
        "cell_id": ["c"] * 2, "seed": [0, 0], "dataset": ["SMAL_r"] * 2,
        "descriptor": ["wks"] * 2, "matcher": ["fmap+zoomout"] * 2,
        "metric": ["mean_error"] * 2, "value": [0.266582123, 0.266509876],
        "n": [10, 10], "normalization": ["sqrt_area_target", "none"],
        "protocol": ["attentivefmaps", "ulrssm"], "extra": ["a", "b"]})
    resumed = pd.DataFrame({c: pd.Series(dtype=object) for c in [*rows.columns, "only_here"]})
    inputs = ReportInputs([("done", _results(rows)), ("resumed", _results(resumed))])
    scores = inputs.tables()["scores"]
    assert scores["value"].dtype == float and len(scores) == 2
    assert "only_here" in scores.columns  # the empty run's columns are kept
    assert set(scores["run"]) == {"done"}
    table = protocol_table(scores, "SMAL_r")
    assert table.loc[0, "attentivefmaps"] == 26.658 and table.loc[0, "ulrssm"] == 26.651
    # every run empty: still one (empty) table with all the columns
    both = ReportInputs([("a", _results(resumed)), ("b", _results(resumed))]).tables()["scores"]
    assert both.empty and "only_here" in both.columns
