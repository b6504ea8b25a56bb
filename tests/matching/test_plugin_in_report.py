"""A matcher plugin written outside the package is run by the benchmark and ranked in the
report like a built-in (issue 11, "Done when")."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_registry import PLUGIN  # noqa: E402


@pytest.mark.slow
def test_plugin_matcher_ranked_in_the_report(tmp_path):
    from shapebench.evaluation.config import config_from_dict
    from shapebench.reports.report import write_report
    from shapebench.run.runner import run_benchmark

    plugin = tmp_path / "outside" / "my_matchers.py"
    plugin.parent.mkdir()
    plugin.write_text(PLUGIN)
    config = config_from_dict({
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}],
        "descriptors": [{"name": "wks"}],
        "matchers": [{"name": "nn"}, {"name": f"{plugin}:Reversed", "label": "reversed"},
                     {"name": "fmap+zoomout"}],
        "metrics": ["geodesic_error"], "max_queries": 100})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    scores = results.scores
    mean = scores[(scores["metric"] == "mean_error") & (scores["normalization"] == "sqrt_area")]
    by_matcher = mean.set_index("matcher")["value"]
    assert set(by_matcher.index) == {"nn", "reversed", "fmap+zoomout"}
    assert by_matcher["fmap+zoomout"] < by_matcher["nn"] < by_matcher["reversed"]
    html = write_report([results.path], tmp_path / "report").read_text()
    assert "reversed" in html and "fmap+zoomout" in html
