"""Run-directory tables: atomic cells, concatenation, loading."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from shapebench.run.results import (
    COLUMNS,
    RunDirError,
    collect_tables,
    consolidate,
    finished_cells,
    load_artifact,
    load_run,
    write_cell,
    write_json_atomic,
)


def _scores(cell_id, value):
    return pd.DataFrame([{"cell_id": cell_id, "seed": 0, "dataset": "d", "descriptor": "hks",
                          "descriptor_params": "{}", "matcher": "-", "metric": "cmc@1",
                          "value": value, "n": 10, "normalization": "", "geodesic_solver": ""}])


def test_cells_concatenate_and_rewrite_without_duplicates(tmp_path):
    write_cell(tmp_path, "a", {"status": "ok"}, {"scores": _scores("a", 0.5)})
    write_cell(tmp_path, "b", {"status": "ok"}, {"scores": _scores("b", 0.7)},
               artifacts={"similarity": {"x": np.arange(3)}})
    write_cell(tmp_path, "a", {"status": "ok"}, {"scores": _scores("a", 0.6)})  # rewrite
    tables = collect_tables(tmp_path)
    assert sorted(tables["scores"]["cell_id"]) == ["a", "b"]
    assert tables["scores"].set_index("cell_id").loc["a", "value"] == 0.6
    assert list(tables["curves"].columns) == list(COLUMNS["curves"])  # empty but typed
    assert np.array_equal(load_artifact(tmp_path, "b", "similarity")["x"], np.arange(3))
    assert load_artifact(tmp_path, "a", "similarity") is None


def test_half_written_cell_is_not_finished(tmp_path):
    write_cell(tmp_path, "a", {"status": "ok"}, {"scores": _scores("a", 0.5)})
    (tmp_path / "cells" / ".tmp-b-xyz").mkdir()  # a killed writer's leftovers
    (tmp_path / "cells" / "c").mkdir()  # no cell.json: not finished
    (tmp_path / "cells" / "d").mkdir()
    (tmp_path / "cells" / "d" / "cell.json").write_text("{trunc")
    assert list(finished_cells(tmp_path)) == ["a"]


def test_failed_write_leaves_previous_cell(tmp_path, monkeypatch):
    write_cell(tmp_path, "a", {"status": "ok"}, {"scores": _scores("a", 0.5)})
    with pytest.raises(ValueError):
        write_cell(tmp_path, "a", {"status": "ok"}, {"nonsense": _scores("a", 0.9)})
    assert collect_tables(tmp_path)["scores"]["value"].tolist() == [0.5]
    assert not [p for p in (tmp_path / "cells").iterdir() if p.name.startswith(".tmp-")]


def test_load_run(tmp_path):
    with pytest.raises(RunDirError, match="no run.json"):
        load_run(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps({"seed": 3, "finished": "now"}))
    write_cell(tmp_path, "a", {"status": "ok"}, {"scores": _scores("a", 0.5)})
    consolidate(tmp_path)
    run = load_run(tmp_path)
    assert run.meta["seed"] == 3
    assert run.score_table().loc[("d", "hks", "-"), "cmc@1"] == 0.5
    (tmp_path / "run.json").write_text("{bad")
    with pytest.raises(RunDirError, match="corrupt run.json"):
        load_run(tmp_path)


def test_json_files_write_numpy_numbers_as_numbers(tmp_path):
    write_json_atomic(tmp_path / "x.json", {"f": np.float32(0.5), "n": np.int64(3),
                                            "a": np.arange(2), 4: "key"})
    back = json.loads((tmp_path / "x.json").read_text())
    assert back == {"f": 0.5, "n": 3, "a": [0, 1], "4": "key"}  # old code wrote "0.5", "3"
