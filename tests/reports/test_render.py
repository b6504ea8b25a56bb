"""Figures drawn in worker processes (:mod:`shapebench.reports.render`).

Checks (the whole report drawn both ways: ``test_report.py``'s
``test_figure_workers_draw_the_same_files_as_this_process``): a figure whose
drawing fails in a child process raises when the pool closes, with the child's traceback;
at most ``workers`` children run at once; literal tick labels survive pickling (the
formatter is a class, not a closure); the worker count's variable.
"""

from __future__ import annotations

import os
import pickle
import time

import pytest

from shapebench.reports import figures, render

pytestmark = pytest.mark.skipif(not render.can_fork(), reason="figure processes are forked")


def _fail(fig, path):
    raise RuntimeError(f"cannot draw {path}")


def test_a_worker_error_is_raised_when_the_pool_closes(tmp_path):
    fig = figures.new_figure()
    with pytest.raises(render.FigureDrawError, match=r"(?s)Traceback.*RuntimeError: cannot draw"):
        with render.render_pool(2) as n:
            assert n == 2
            render.save(fig, _fail, tmp_path / "x.png")
    assert render._pool is None


def _note_running(fig, folder):
    (folder / f"{os.getpid()}.start").write_text(str(len(list(folder.glob("*.start")))))
    time.sleep(0.2)
    (folder / f"{os.getpid()}.start").rename(folder / f"{os.getpid()}.done")


def test_at_most_workers_children_draw_at_once(tmp_path):
    fig = figures.new_figure()
    with render.render_pool(2):
        for _ in range(5):
            render.save(fig, _note_running, tmp_path)
    done = list(tmp_path.glob("*.done"))
    assert len(done) == 5 and not list(tmp_path.glob("*.start"))
    # each child saw at most one other child running when it started
    assert max(int(p.read_text()) for p in done) <= 1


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
