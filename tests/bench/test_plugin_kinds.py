"""Every plugin kind the same way (issue 26 item 1): ``--plugin`` and config ``plugins`` for
each kind (the kind read from the base class), registration that reaches ``--jobs 2``
workers, a metric given as ``file.py:Class`` ranked in the tables.

The probes of the issue, each failing on 558b734: ``--plugin`` of a matcher exited 2
("not a Descriptor"); ``register_matcher`` at run time did not reach ``--jobs 2`` workers
(every match cell an error); a metric given as ``file.py:Class`` had no column in the
ranked tables.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.kinds.table import kind_of, register_plugin
from shapebench.run.plan import make_plan
from shapebench.run.runner import run_benchmark

MATCHER = '''
import numpy as np
from shapebench.matching.base import Matcher, MatcherInfo
from shapebench.matching.nn import Correspondence, nearest_target


class AdHocMatcher(Matcher):
    info = MatcherInfo(name="adhoc_nn", version="1")

    def __init__(self):
        pass

    def match(self, source, target, queries=None, seed=0):
        idx = nearest_target(source.descriptors, target.descriptors)[0]
        src = np.arange(source.n_vertices, dtype=np.int64)
        return Correspondence(src, idx, np.zeros(len(src)), "adhoc_nn")
'''

METRIC = '''
import numpy as np
from shapebench.evaluation.metrics import Column, Metric, MetricInfo


class ExactHits(Metric):
    info = MetricInfo(name="exact_hits", cells="match",
                      columns=(Column("exact_hits", "exact hits", True, unit="%"),))

    def __init__(self):
        self.hits_ = []

    def update(self, pair, correspondence):
        gt = pair.ground_truth[correspondence.rows, 1]
        self.hits_.append(correspondence.predicted == gt)
        return [{"metric": "exact_hits", "value": float(self.hits_[-1].mean())}]

    def compute(self):
        hits = np.concatenate(self.hits_)
        return {"scores": [{"metric": "exact_hits", "value": float(hits.mean()), "n": len(hits)}]}
'''

DATASET = '''
from shapebench.datasets.registry import dataset_loader
from shapebench.datasets.synthetic import load_synthetic


@dataset_loader("tiny_copy", summary="the tiny synthetic preset")
def load_tiny_copy(root=None):
    return load_synthetic(preset="tiny")
'''


@pytest.fixture
def plugins(tmp_path):
    files = {}
    for name, text in (("adhoc_matcher", MATCHER), ("exact_hits", METRIC),
                       ("tiny_copy", DATASET)):
        files[name] = tmp_path / f"{name}.py"
        files[name].write_text(text)
    yield files
    from shapebench.datasets import registry as datasets
    from shapebench.evaluation.metrics import REGISTRY as metrics
    from shapebench.matching.registry import REGISTRY as matchers

    matchers.unregister("adhoc_nn")
    metrics.unregister("exact_hits")
    datasets._REGISTRY.pop("tiny_copy", None)
    datasets._TARGETS.pop("tiny_copy", None)


def test_the_kind_is_read_from_the_base_class(plugins):
    assert register_plugin(f"{plugins['adhoc_matcher']}:AdHocMatcher") == ("matcher", "adhoc_nn")
    assert register_plugin(f"{plugins['exact_hits']}:ExactHits") == ("metric", "exact_hits")
    assert register_plugin(f"{plugins['tiny_copy']}:load_tiny_copy") == ("dataset", "tiny_copy")
    from shapebench.descriptors.baselines import XYZ
    from shapebench.matching.template_classifiers import RandomForestMatcher

    assert kind_of(XYZ).name == "descriptor"  # (registering them would shadow the built-ins)
    assert kind_of(RandomForestMatcher).name == "method"
    with pytest.raises(ImportError, match="no shapebench component"):
        kind_of(dict)


@pytest.mark.slow
def test_plugin_option_takes_a_matcher(plugins, tmp_path):
    """``shapebench run --plugin file.py:Matcher --matcher adhoc_nn`` (exit 2 on 558b734)."""
    config = tmp_path / "tiny.toml"
    config.write_text('max_queries = 30\nmetrics = ["geodesic_error"]\ngeodesic_method = "heat"\n'
                      '[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\n'
                      'n_pairs = 1\n[[descriptors]]\nname = "xyz"\n')
    done = subprocess.run(
        [sys.executable, "-m", "shapebench", "run", "--config", str(config), "--out",
         str(tmp_path / "run"), "--plugin", f"{plugins['adhoc_matcher']}:AdHocMatcher",
         "--matcher", "adhoc_nn", "--no-report", "--quiet"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    assert "xyz + adhoc_nn" in done.stdout


def test_config_plugins_of_every_kind_are_planned_with_their_targets(plugins, tiny_config):
    config = config_from_dict(tiny_config(
        plugins=[f"{plugins[n]}:{c}" for n, c in (("adhoc_matcher", "AdHocMatcher"),
                                                   ("exact_hits", "ExactHits"),
                                                   ("tiny_copy", "load_tiny_copy"))],
        datasets=[{"name": "tiny_copy", "n_pairs": 1}],
        matchers=[{"name": "adhoc_nn"}], metrics=["geodesic_error", "exact_hits"]))
    for target in config.plugins:
        register_plugin(target)
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    regs = cell.registrations
    assert regs["matchers"] == {"adhoc_nn": f"{plugins['adhoc_matcher']}:AdHocMatcher"}
    assert regs["metrics"] == {"exact_hits": f"{plugins['exact_hits']}:ExactHits"}
    assert regs["datasets"]["tiny_copy"]["loader"] == f"{plugins['tiny_copy']}:load_tiny_copy"


def _run_ad_hoc_matcher_and_metric(plugins, run_dir, tiny_config, **where):
    """Register a matcher and a metric in this process only, run them where ``where`` says
    (``jobs=2`` or ``scheduler=ADDRESS``): the workers get the targets from the cells."""
    from shapebench.evaluation.metrics import register_metric
    from shapebench.matching.registry import register_matcher

    register_matcher("adhoc_nn", f"{plugins['adhoc_matcher']}:AdHocMatcher")
    register_metric("exact_hits", f"{plugins['exact_hits']}:ExactHits")
    config = config_from_dict(tiny_config(descriptors=[{"name": "xyz"}, {"name": "random"}],
                                   matchers=[{"name": "adhoc_nn"}],
                                   metrics=["geodesic_error", "exact_hits"]))
    results = run_benchmark(config, run_dir, progress=False, **where)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    hits = results.scores[results.scores.metric == "exact_hits"]
    assert set(hits.descriptor) == {"xyz", "random"} and set(hits.matcher) == {"adhoc_nn"}


def test_ad_hoc_matcher_and_metric_reach_jobs_2_workers(plugins, tmp_path, tiny_config):
    """Registered at run time in this process only; the spawned workers get the targets."""
    _run_ad_hoc_matcher_and_metric(plugins, tmp_path / "run", tiny_config, jobs=2)


@pytest.mark.slow
def test_ad_hoc_matcher_and_metric_reach_dask_worker_processes(plugins, tmp_path, tiny_config):
    """The same on a Dask cluster of two (spawned) worker processes, ``--scheduler ADDRESS``."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        _run_ad_hoc_matcher_and_metric(plugins, tmp_path / "run", tiny_config,
                                       scheduler=cluster.scheduler_address)


def test_a_file_metric_is_ranked_in_the_tables(plugins, tmp_path, tiny_config):
    """A metric named as ``file.py:Class`` in ``metrics`` gets its report column, in this
    process and in another one that reads the run (``shapebench report``)."""
    from shapebench.evaluation.metrics import report_columns
    from shapebench.reports.report import console_summary

    target = f"{plugins['exact_hits']}:ExactHits"
    results = run_benchmark(config_from_dict(tiny_config(metrics=["geodesic_error", target])),
                            tmp_path / "run", progress=False)
    assert "exact hits" in [c.label for c in report_columns("match")]
    assert "exact hits" in console_summary(results)
    code = textwrap.dedent(f"""
        from shapebench.run.results import load_run
        from shapebench.evaluation.metrics import report_columns
        load_run({str(tmp_path / 'run')!r})
        print([c.label for c in report_columns("match")])
    """)
    other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                           timeout=120, check=True).stdout
    assert "exact hits" in other


def test_a_bad_parameter_value_stops_the_plan(tmp_path, tiny_config):
    from shapebench.run.plan import PlanError, validate_config

    config = config_from_dict(tiny_config(matchers=[{"name": "nn", "params": {"metric": "manhattan"}}]))
    with pytest.raises(PlanError, match="metric must be one of"):
        validate_config(config)
    config = config_from_dict(tiny_config(matchers=[{"name": "fmap+zoomout",
                                              "params": {"zoomout.k_end": 0}}]))
    with pytest.raises(PlanError, match="k_end must be an integer >= 1"):
        validate_config(config)


def test_one_registry_class_behind_every_kind():
    from shapebench.core.plugins import PluginRegistry
    from shapebench.kinds.table import KINDS

    assert {type(k.registry) for k in KINDS.values()} == {PluginRegistry}
    assert {k.registry.group for k in KINDS.values()} == {
        f"shapebench.{k.plural}" for k in KINDS.values()}
