"""Tasks carry resolved, typed specs (issue 34): a worker gets the run's
:class:`BenchmarkConfig` and a :class:`CellSpec` / :class:`FitSpec`, never a dict it parses
again, in this process and in spawned workers alike."""

from __future__ import annotations

import pickle

from shapebench.evaluation import config as config_module
from shapebench.evaluation.config import BenchmarkConfig, config_from_dict
from shapebench.run import worker
from shapebench.run.runner import run_benchmark
from shapebench.run.tasks import CellSpec, FitSpec


def _config():
    return config_from_dict({
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 2}],
        "descriptors": [{"name": "hks"}], "matchers": [{"name": "nn"}], "max_queries": 50})


def test_workers_get_the_typed_specs_and_parse_nothing(tmp_path, monkeypatch):
    config = _config()
    seen = []
    real_cell = worker.execute_cell

    def spy(config_arg, cell, run_dir):
        seen.append((type(config_arg), type(cell)))
        return real_cell(config_arg, cell, run_dir)

    def no_parsing(*args, **kwargs):
        raise AssertionError("a task parsed a configuration again")

    assert not hasattr(worker, "config_from_dict")  # the worker cannot parse one
    monkeypatch.setattr(worker, "execute_cell", spy)
    monkeypatch.setattr(config_module, "config_from_dict", no_parsing)
    run = run_benchmark(config, tmp_path / "run", progress=False)
    assert seen and set(seen) == {(BenchmarkConfig, CellSpec)}
    assert (run.scores["metric"] == "mean_error").any()


def test_the_specs_travel_to_worker_processes_as_they_are():
    from shapebench.run.plan import make_plan

    config = _config()
    plan = make_plan(config)
    assert pickle.loads(pickle.dumps(config)) == config
    for cell in plan.cells:
        again = pickle.loads(pickle.dumps(cell))
        assert (again.cell_id, again.provenance, again.kind) == (cell.cell_id, cell.provenance,
                                                                 cell.kind)
    assert FitSpec("d", "x", "id").seed == 0


def test_a_spawned_worker_runs_the_typed_tasks(tmp_path):
    run = run_benchmark(_config(), tmp_path / "run", progress=False, jobs=2)
    assert (run.scores["metric"] == "mean_error").any()
