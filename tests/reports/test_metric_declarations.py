"""Every metric drawn from its declaration (issue 28 item 4): a plugin metric's curve is a
figure, its column is in the ranked table and its per-pair key orders the per-pair table."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from shapebench.evaluation.metrics import Column, Curve, Metric, MetricInfo


class NearHits(Metric):
    """Fraction of matches within k target vertices (by index distance) of the truth, and
    its curve over k: a toy metric whose numbers are easy to check."""

    info = MetricInfo("near_hits", cells="match", columns=(
        Column("near@3", "near hits@3", True, None, "%"),),
        curves=(Curve("near_hits", "Near hits", "index distance k", "% within k",
                      caption="Near-hit curves (a plugin metric's declaration)."),),
        pair_sort=("near_pair@3", True))

    def update(self, pair, correspondence):
        truth = pair.ground_truth[correspondence.rows, 1]
        gap = np.abs(np.asarray(correspondence.predicted) - truth)
        self.__dict__.setdefault("gaps_", []).append(gap)
        return [{"metric": "near_pair@3", "value": float(np.mean(gap <= 3))}]

    def compute(self):
        gaps = np.concatenate(self.gaps_)
        ks = np.arange(0, 21)
        return {"scores": [{"metric": "near@3", "value": float(np.mean(gaps <= 3)), "n": int(gaps.size)}],
                "curves": [{"curve": "near_hits", "x": float(k), "y": float(np.mean(gaps <= k))}
                           for k in ks]}


@pytest.fixture
def plugin_run(tmp_path, monkeypatch):
    from shapebench.evaluation.config import config_from_dict
    from shapebench.evaluation.metrics import REGISTRY, register_metric
    from shapebench.run.runner import run_benchmark

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    register_metric("near_hits", NearHits)
    try:
        config = config_from_dict({
            "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 3}],
            "descriptors": [{"name": "hks"}, {"name": "xyz"}], "matchers": [{"name": "nn"}],
            "metrics": ["cmc", "near_hits"], "max_queries": 80})
        results = run_benchmark(config, tmp_path / "run", progress=False)
        yield results
    finally:
        REGISTRY.unregister("near_hits")


def test_a_plugin_metric_is_a_figure_a_column_and_the_per_pair_sort(plugin_run, tmp_path):
    from shapebench.evaluation.metrics import REGISTRY, register_metric
    from shapebench.reports.report import write_report

    register_metric("near_hits", NearHits)  # the report reads the registered declarations
    try:
        write_report([plugin_run.path], tmp_path / "out")
    finally:
        REGISTRY.unregister("near_hits")
    out = tmp_path / "out"
    assert (out / "figures" / "near_hits.png").is_file()  # the plugin's curve, drawn
    md = (out / "report.md").read_text()
    assert "Near-hit curves (a plugin metric's declaration)." in md
    corr = md[md.index("#### Correspondence"):]
    header = corr.splitlines()[2]
    assert "near hits@3 (%) ↑" in header  # its column in the ranked table
    scores = plugin_run.scores
    value = scores[(scores["metric"] == "near@3") & (scores["descriptor"] == "hks")]["value"].item()
    assert f"{100 * value:.1f}" in corr.splitlines()[4] + corr.splitlines()[5]
    # the per-pair table is ordered by its declared key, worst (lowest) first
    block = corr[corr.index("per-pair values (correspondence"):]
    block = block[:block.index("</details>")]
    lines = [ln for ln in block.splitlines() if ln.startswith("| ") and "---" not in ln]
    cols = [c.strip() for c in lines[0].strip("|").split("|")]
    values = [float(ln.strip("|").split("|")[cols.index("near_pair@3")]) for ln in lines[1:]]
    assert len(values) == 6 and values == sorted(values)
    pairs = plugin_run.pairs
    assert values == sorted(pairs[pairs["metric"] == "near_pair@3"]["value"].round(4))


def test_the_built_ins_declare_their_figures_and_sorts():
    from shapebench.evaluation.metrics import report_curves, report_pair_sorts

    curves = {(c.curve, c.normalization) for c in report_curves(["cmc", "roc", "geodesic_error"])}
    assert curves == {("cmc", None), ("roc", None), ("geodesic_error", "geodesic_diameter"),
                      ("geodesic_error", "sqrt_area"), ("geodesic_error_sym", "geodesic_diameter")}
    assert report_pair_sorts("match", ["geodesic_error"]) == (("mean_error/geodesic_diameter", False),)
    assert report_pair_sorts("descriptor", ["cmc", "roc"]) == (("cmc@10", True),)


def test_a_curve_no_metric_declares_still_gets_labels(tmp_path):
    from shapebench.reports.figures import Palette, curve_figure, curve_spec

    spec = curve_spec("mystery", None)
    assert spec.title == "mystery" and spec.ylabel == "mystery (%)"
    rows = pd.DataFrame([{"dataset": "d", "descriptor": "hks", "matcher": "-", "curve": "mystery",
                          "x": float(x), "y": x / 10, "run": ""} for x in range(10)])
    assert curve_figure(rows, "mystery", tmp_path, Palette(["hks"]), normalization=None).is_file()
