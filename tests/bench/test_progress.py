"""One run-level progress line with an estimate from history and this run (issue 27)."""

from __future__ import annotations

import io

from shapebench.evaluation.config import config_from_dict
from shapebench.run.progress import (
    RunProgress,
    label_key,
    load_history,
    progress_mode,
    save_history,
    shard_key,
)
from shapebench.run.runner import run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}


def _cells(n):
    return [{"cell_id": f"c{i}", "kind": "match", "dataset": "d", "descriptor": "hks",
             "matcher": f"m{i}", "seed": 0} for i in range(n)]


def test_estimate_scales_history_by_this_runs_speed():
    cells = _cells(4)
    history = {"cells": {"c0": 10.0, "c1": 10.0, "c2": 20.0, "c3": 40.0}, "fits": {}}
    bar = RunProgress(cells, 0, [], mode="off", history=history)
    assert bar.remaining_seconds() == 80.0
    bar.cell_done(cells[0], "ok", 20.0)  # this machine is twice as slow as the history's
    assert bar.remaining_seconds() == 2 * (10 + 20 + 40)
    bar2 = RunProgress(cells, 0, [], jobs=2, mode="off", history=history)
    assert bar2.remaining_seconds() == 40.0  # two workers share what is left


def test_cells_without_history_count_as_this_runs_mean():
    cells = _cells(3)
    bar = RunProgress(cells, 0, [], mode="off", history={"cells": {}, "fits": {}})
    assert bar.remaining_seconds() is None  # nothing known yet
    bar.cell_done(cells[0], "ok", 6.0)
    assert bar.remaining_seconds() == 12.0
    # across versions the labels still find an earlier run's time
    other = dict(cells[1], cell_id="new-version")
    bar3 = RunProgress([other], 0, [], mode="off",
                       history={"cells": {label_key(cells[1]): 5.0}, "fits": {}})
    assert bar3.remaining_seconds() == 5.0


def test_an_item_without_history_counts_as_its_own_kinds_mean():
    """A fit reused from the cache (1 s) says nothing about a shard of pairs or a cell: a
    run whose shards and cells have no history says "estimating", then, once a shard has
    finished, counts the others as it and marks the cells still unknown ("+")."""
    cells = _cells(2)
    bar = RunProgress(cells, 0, ["fitA"], jobs=2, mode="off", history={"cells": {}, "fits": {}})
    bar.fit_done("fitA", 1.0)
    bar.add_shards([(cells[0], 0, 2), (cells[0], 1, 2), (cells[1], 0, 2), (cells[1], 1, 2)])
    assert bar.estimate() == (None, False)
    assert "estimating" in bar.line()
    bar.shard_done(cells[0], 1, 2, 30.0)
    assert bar.estimate() == (3 * 30.0 / 2, False)  # the cells (scoring only) still unknown
    assert bar.line().endswith("~0m45s+ left")
    for shard in (0, 1):
        bar.shard_done(cells[1], shard, 2, 20.0)
    bar.shard_done(cells[0], 0, 2, 40.0)
    bar.cell_done(cells[0], "ok", 2.0)
    assert bar.estimate() == (1.0, True)
    assert bar.line().endswith("~0m01s left")


def test_a_fit_found_made_is_no_time_and_no_history(tmp_path, monkeypatch):
    """A fit the cache holds (its history: the 30 minutes it once took) is copied in a
    second: it neither counts as 30 minutes left nor scales the estimate of the rest by
    1/1800, nor overwrites its history."""
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path))
    cells = _cells(1)
    history = {"cells": {"c0": 10.0}, "fits": {"fitA": 1800.0, "fitB": 600.0}}
    bar = RunProgress(cells, 0, ["fitA", "fitB"], mode="off", history=history,
                      ready_fits={"fitA"})
    assert bar.estimate() == (610.0, True)
    bar.fit_done("fitA", 1.0)
    assert bar.estimate() == (610.0, True)
    bar.fit_done("fitB", 1200.0)  # a real fit, twice the history's time: the rest scales
    assert bar.estimate() == (20.0, True)
    bar.close()
    assert load_history()["fits"] == {"fitB": 1200.0}


def test_shards_are_recorded_and_estimate_the_next_run(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path))
    cells = _cells(1)
    bar = RunProgress(cells, 0, [], mode="off", history={"cells": {}, "fits": {}})
    bar.add_shards([(cells[0], 0, 2), (cells[0], 1, 2)])
    bar.shard_done(cells[0], 0, 2, 30.0)
    bar.shard_done(cells[0], 1, 2, 50.0)
    bar.cell_done(cells[0], "ok", 3.0)
    bar.close()
    history = load_history()
    assert history["shards"] == {shard_key(cells[0], 2): 40.0}  # the mean of its shards
    again = RunProgress(cells, 0, [], mode="off")  # reads the saved history
    again.add_shards([(cells[0], 0, 2), (cells[0], 1, 2)])
    assert again.estimate() == (40.0 + 40.0 + 3.0, True)
    assert shard_key(cells[0], 2) != shard_key(cells[0], 4)  # another split is another time


def test_cells_mode_prints_one_line_per_finished_cell():
    stream = io.StringIO()
    cells = _cells(2)
    bar = RunProgress(cells, 3, ["fitA"], mode="cells", stream=stream,
                      history={"cells": {}, "fits": {}})
    bar.begin()
    bar.fit_done("fitA", 4.0)
    bar.cell_done(cells[0], "ok", 1.0)
    bar.cell_done(cells[1], "error", 2.0)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 3
    assert lines[-1].startswith("run: fits 1/1, cells 2/2 (+3 reused), 1 failed")
    assert "error" in lines[-1] and "\r" not in stream.getvalue()


def test_line_mode_rewrites_one_line():
    stream = io.StringIO()
    cells = _cells(2)
    bar = RunProgress(cells, 0, [], mode="line", stream=stream, history={"cells": {}, "fits": {}})
    bar.begin()
    bar.cell_done(cells[0], "ok", 1.0)
    bar.cell_done(cells[1], "ok", 1.0)
    bar.close()
    text = stream.getvalue()
    assert text.count("\n") == 1 and text.count("\r") == 3
    assert progress_mode(True, io.StringIO()) == "cells"  # not a terminal
    assert progress_mode("cells") == "cells" and progress_mode(False) == "off"


def test_history_round_trip(tmp_path):
    path = tmp_path / "h.json"
    save_history({"cells": {"a": 1.5}, "fits": {"f": 3.0}}, path)
    save_history({"cells": {"b": 2.0}}, path)
    assert load_history(path) == {"cells": {"a": 1.5, "b": 2.0}, "fits": {"f": 3.0}, "shards": {}}
    path.write_text("not json")
    assert load_history(path) == {"cells": {}, "fits": {}, "shards": {}}


def test_a_run_prints_a_line_per_cell_and_the_next_run_estimates(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
                               "matchers": [{"name": "nn"}], "max_queries": 50})
    run_benchmark(config, tmp_path / "run1", progress="cells")
    first = [line for line in capsys.readouterr().err.splitlines() if line.startswith("run: ")]
    assert len(first) == 2  # a descriptor cell and a match cell
    assert "estimating" in first[0] or "left" in first[0]
    run_benchmark(config, tmp_path / "run2", progress="cells")  # a fresh --out: all to run
    second = [line for line in capsys.readouterr().err.splitlines() if line.startswith("run: ")]
    assert len(second) == 2 and all("left" in line for line in second)


def test_each_fit_reports_its_own_time_when_workers_finish_out_of_order(tmp_path, monkeypatch):
    """With two workers the fits end in any order; the time between two ends is not any
    fit's time. Each fit's line and history give the seconds its task measured, and a fit
    found made (copied) gives none."""
    import json
    import time

    from shapebench.run import runner, worker

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "osd"}],
                               "matchers": [], "metrics": ["cmc"], "max_queries": 50,
                               "seeds": [0, 1]})
    real = runner.run_tasks

    def late_and_reversed(fn, tasks, **kwargs):
        finished = list(real(fn, tasks, **kwargs))
        if fn is not worker.execute_fit:
            yield from finished
            return
        for item in reversed(finished):  # the other worker ends long after
            time.sleep(0.4)
            yield item

    monkeypatch.setattr(runner, "run_tasks", late_and_reversed)
    run_benchmark(config, tmp_path / "run1", progress=False)
    fits = {p.name: json.loads((p / "fit.json").read_text())["seconds"]
            for p in (tmp_path / "run1" / "models").iterdir()}
    assert len(fits) == 2
    assert load_history()["fits"] == fits  # not the 0.4 s between two ends
    # copied from the cache, found only inside the fit task (as when another run made
    # them meanwhile): no seconds, so the history keeps what it had (here a sentinel)
    save_history({"fits": dict.fromkeys(fits, 1.0)})
    before = load_history()["fits"]
    monkeypatch.setattr(worker, "fit_is_ready", lambda fit_id, run_dir: False)
    run_benchmark(config, tmp_path / "run2", progress=False)
    assert load_history()["fits"] == before
    assert sorted(p.name for p in (tmp_path / "run2" / "models").iterdir()) == sorted(fits)


def test_a_fit_tasks_seconds_are_its_own_fit_or_none():
    from shapebench.run.runner import _fit_seconds

    assert _fit_seconds({"seconds": 761.0}) == 761.0
    assert _fit_seconds({"seconds": 761.0, "reused": True}) is None  # copied, not fitted
    assert _fit_seconds(None) is None and _fit_seconds({"seconds": "x"}) is None
