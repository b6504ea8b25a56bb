"""Figures drawn in worker processes (:mod:`shapebench.reports.render`).

Checks (the whole report drawn both ways: ``test_report.py``'s
``test_figure_workers_draw_the_same_files_as_this_process``): a figure whose
drawing fails in a worker raises when the pool closes; literal tick labels survive the
pickling (the formatter is a class, not a closure); the worker count's variable.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle

import pytest

from shapebench.reports import figures, render

pytestmark = pytest.mark.skipif("fork" not in mp.get_all_start_methods(),
                                reason="figure workers are forked")


def _fail(fig, path):
    raise RuntimeError(f"cannot draw {path}")


def test_a_worker_error_is_raised_when_the_pool_closes(tmp_path):
    fig = figures.new_figure()
    with pytest.raises(RuntimeError, match="cannot draw"):
        with render.render_pool(2) as n:
            assert n == 2
            render.save(fig, _fail, tmp_path / "x.png")
    assert render._pool is None


def test_literal_tick_labels_survive_pickling():
    fig = figures.new_figure()
    ax = fig.subplots()
    ax.set_xticks([0, 1], labels=["$a$", "b"])
    figures.plain_text(fig)
    again = pickle.loads(pickle.dumps(fig))
    formatter = again.axes[0].xaxis.get_major_formatter()
    assert isinstance(formatter, figures.LiteralFormatter)
    assert formatter(0, 0) == r"\$a\$"


def test_the_number_of_workers_is_read_from_the_environment(monkeypatch):
    monkeypatch.setenv(render.WORKERS_ENV, "3")
    assert render.default_workers() == 3
    monkeypatch.setenv(render.WORKERS_ENV, "two")
    with pytest.raises(ValueError, match="SHAPEBENCH_REPORT_WORKERS='two'"):
        render.default_workers()
