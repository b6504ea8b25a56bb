"""A metric and a dataset written outside the package, installed as a distribution with
entry points (what ``pip install`` writes: a ``.dist-info`` folder on ``sys.path``), are
planned, run and ranked in the report like built-ins (issue 14, "Done when")."""

from __future__ import annotations

import re
import sys
import textwrap

import numpy as np
import pytest

from shapebench.evaluation.config import config_from_dict

PLUGIN_SOURCE = textwrap.dedent('''
    import dataclasses

    import numpy as np

    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.evaluation.metrics import Column, Metric, MetricInfo
    from shapebench.core.schema import Key


    def load_outside(root=None, preset="tiny"):
        """Another team's data: here the tiny synthetic shapes under a name of their own."""
        return dataclasses.replace(load_synthetic(preset=preset), name="outside_data")


    class ExactHits(Metric):
        """Fraction of matches that hit the ground-truth vertex exactly (higher is better)."""

        info = MetricInfo("exact_hits", cells="match", version="2", columns=(
            Column("exact_hits", "exact hits", True, None, "%"),))
        param_schema = {"scale": Key("float", above=0)}

        def __init__(self, scale: float = 1.0):
            self.scale = scale

        def update(self, pair, correspondence):
            truth = pair.ground_truth[correspondence.rows, 1]
            hits = correspondence.predicted == truth
            self.__dict__.setdefault("hits_", []).append(hits)
            return [{"metric": "exact_hits", "value": float(hits.mean()) * self.scale}]

        def compute(self):
            hits = np.concatenate(self.hits_)
            return {"scores": [{"metric": "exact_hits", "value": float(hits.mean()) * self.scale,
                                "n": int(hits.size)}]}
''')


@pytest.fixture
def installed_plugin(tmp_path, monkeypatch):
    """A distribution ``sb-outside`` declaring one metric and one dataset entry point."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sb_outside_plugin.py").write_text(PLUGIN_SOURCE)
    dist = site / "sb_outside-0.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: sb-outside\nVersion: 0.3\n")
    (dist / "top_level.txt").write_text("sb_outside_plugin\n")
    (dist / "entry_points.txt").write_text(
        "[shapebench.metrics]\nexact_hits = sb_outside_plugin:ExactHits\n\n"
        "[shapebench.datasets]\noutside_data = sb_outside_plugin:load_outside\n")
    monkeypatch.syspath_prepend(str(site))
    yield site
    sys.modules.pop("sb_outside_plugin", None)


def test_entry_point_metric_and_dataset_are_known_and_validated(installed_plugin, tmp_path):
    from shapebench.datasets.registry import dataset_names, get_entry
    from shapebench.evaluation.metrics import metric_names, report_columns
    from shapebench.run.plan import PlanError, make_plan, validate_config

    assert "outside_data" in dataset_names() and "exact_hits" in metric_names()
    assert get_entry("outside_data").loader == "sb_outside_plugin:load_outside"
    assert [c.label for c in report_columns("match")][-1] == "exact hits"  # after the built-ins
    config = config_from_dict({"datasets": [{"name": "outside_data", "n_pairs": 1}],
                               "descriptors": ["xyz"], "matchers": ["nn"],
                               "metrics": ["geodesic_error", "exact_hits"],
                               "metric_params": {"exact_hits.scale": 1.0}})
    validate_config(config)
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    facts = {m["name"]: m for m in cell.provenance["metrics"]}
    assert facts["exact_hits"]["distribution"] == "sb-outside==0.3"
    assert facts["exact_hits"]["version"] == "2"
    assert cell.registrations["metrics"] == {"exact_hits": "sb_outside_plugin:ExactHits"}
    # the plugin's param_schema types its parameters when the configuration loads
    from shapebench.evaluation.config import ConfigError

    with pytest.raises(ConfigError, match="metric_params.scale must be a number > 0, got -1"):
        config_from_dict({**config.to_dict(), "metric_params": {"scale": -1}})
    bad = config_from_dict({**config.to_dict(), "metric_params": {"exact_hits.scael": 2.0}})
    with pytest.raises(PlanError, match="unknown parameter.*Did you mean 'scale'"):
        validate_config(bad)


@pytest.mark.slow
def test_entry_point_metric_and_dataset_are_ranked_in_the_report(installed_plugin, tmp_path, md_table):
    from shapebench.reports.report import write_report
    from shapebench.run.runner import run_benchmark

    config = config_from_dict({
        "datasets": [{"name": "outside_data", "n_pairs": 2}],
        "descriptors": [{"name": "xyz"}, {"name": "hks"}], "matchers": [{"name": "nn"}],
        "metrics": ["cmc", "geodesic_error", "exact_hits"], "max_queries": 200})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    scores = results.scores
    hits = scores[scores["metric"] == "exact_hits"].set_index("descriptor")["value"]
    assert set(hits.index) == {"xyz", "hks"} and set(scores["dataset"]) == {"outside_data"}
    # the plugin's score is what it says: exact hits of the stored per-pair values
    pairs = results.pairs[results.pairs["metric"] == "exact_hits"]
    assert len(pairs) == 4 and ((pairs["value"] >= 0) & (pairs["value"] <= 1)).all()
    for descriptor, value in hits.items():
        n = scores[(scores["metric"] == "exact_hits") & (scores["descriptor"] == descriptor)]["n"].item()
        per_pair = pairs[pairs["descriptor"] == descriptor]["value"].to_numpy()
        assert n > 0 and min(per_pair) - 1e-12 <= value <= max(per_pair) + 1e-12
    # xyz on identically meshed poses hits some vertices exactly; the two differ
    assert hits.max() > 0 and not np.isclose(hits["xyz"], hits["hks"])

    md = write_report([results.path], tmp_path / "report").with_suffix(".md").read_text()
    assert "### outside_data" in md
    table = md_table(md[md.index("### outside_data"):], "#### Correspondence")
    header = next(c for c in table.columns if c.startswith("exact hits"))
    assert header.endswith("↑")
    best = hits.idxmax()
    for descriptor, value in hits.items():
        row = next(i for i in table.index if i.rstrip(" †") == f"{descriptor} + nn")
        cell = table.loc[row, header]
        assert re.sub(r"[*†]", "", cell).split()[0] == f"{100 * value:.1f}"
        assert cell.startswith("**") == (descriptor == best)  # ranked: the best is bold


@pytest.mark.slow
def test_run_time_metric_reaches_spawned_workers(tmp_path):
    """A metric registered in this process only (a file target) is planned as a target and
    registered again in each spawned worker."""
    from shapebench.evaluation.metrics import REGISTRY, register_metric
    from shapebench.run.plan import make_plan
    from shapebench.run.runner import run_benchmark

    plugin = tmp_path / "my_metric.py"
    plugin.write_text(PLUGIN_SOURCE)
    register_metric("exact_hits_here", f"{plugin}:ExactHits")
    try:
        config = config_from_dict({
            "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}],
            "descriptors": [{"name": "xyz"}, {"name": "hks"}], "matchers": [{"name": "nn"}],
            "metrics": ["exact_hits_here"], "max_queries": 100})
        cell = next(c for c in make_plan(config).cells if c.kind == "match")
        assert cell.registrations["metrics"] == {"exact_hits_here": f"{plugin}:ExactHits"}
        results = run_benchmark(config, tmp_path / "run", jobs=2, progress=False)
    finally:
        REGISTRY.unregister("exact_hits_here")
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    # the plugin is the only match metric named: no geodesic errors were added to it
    match = results.scores[results.scores["matcher"] == "nn"]
    assert set(match["metric"]) == {"exact_hits"} and set(match["descriptor"]) == {"xyz", "hks"}
