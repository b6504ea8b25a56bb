"""The benchmark matrix on real FAUST_r test pairs (skipped without ../shared/data)."""

from __future__ import annotations

import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.run.runner import run_benchmark

pytestmark = [pytest.mark.realdata, pytest.mark.slow]


def test_matrix_on_20_faust_r_test_pairs(data_root, tmp_path, record_property):
    config = config_from_dict({
        "seed": 0, "max_queries": 100,
        "datasets": [{"name": "faust_r", "root": str(data_root), "options": {"split": "paper"},
                      "pairs": "sampled", "n_pairs": 20}],
        "descriptors": [{"name": "hks"}, {"name": "wks"}],
        # the paper's spectral matching, lighter: 50 FPS points x 5 candidates each
        "matchers": [{"name": "nn"}, {"name": "spectral", "params": {"n_points": 50, "k": 5}}],
    })
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    pairs = results.pairs
    assert pairs.groupby("cell_id")[["source", "target"]].apply(
        lambda g: len(g.drop_duplicates())).eq(20).all()
    # every evaluated shape is in the test split (subjects 9-10: tr_reg_080..099)
    names = set(pairs["source"]) | set(pairs["target"])
    assert all(80 <= int(n.split("_")[-1]) <= 99 for n in names)
    table = results.score_table(["cmc@1", "cmc@50", "roc_auc", "correct@0.25", "mean_error"])
    record_property("scores", table.round(4).to_dict())
    cmc50 = table.xs("-", level="matcher")["cmc@50"]
    # far above chance (50 / 5,000 = 1%) on real near-isometric humans
    assert (cmc50 > 0.2).all(), cmc50
    spectral = table.xs("spectral", level="matcher")["correct@0.25"]
    assert (spectral > 0.5).all(), spectral
