"""Optional datasets: absent (listed, not an error) when their loader or data is missing."""

from __future__ import annotations

import pytest

from shapebench.evaluation.config import ConfigError, config_from_dict
from shapebench.run.availability import drop_absent
from shapebench.run.runner import make_plan, run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}


def _config(tmp_path, *extra):
    return config_from_dict({"datasets": [dict(TINY), *extra], "descriptors": ["hks"],
                             "matchers": ["nn"], "metrics": ["geodesic_error"],
                             "max_queries": 50})


def test_missing_loader_and_data_are_absent_and_fit_on_follows(tmp_path):
    config = _config(tmp_path,
                     {"name": "smal_r_not_registered", "label": "SMAL", "optional": True},
                     {"name": "faust_r", "label": "F", "root": str(tmp_path), "optional": True},
                     {"name": "synthetic", "label": "on F", "fit_on": "F", "optional": True})
    kept, absent = drop_absent(config)
    assert [d.label for d in kept.datasets] == ["synthetic"]
    reasons = {a["label"]: a["reason"] for a in absent}
    assert "no loader registered" in reasons["SMAL"]
    assert "data not found" in reasons["F"]
    assert reasons["on F"] == "fit_on 'F' is absent"


def test_optional_does_not_change_cell_ids_and_absent_is_recorded(tmp_path):
    plain = make_plan(_config(tmp_path)).cells
    flagged = make_plan(config_from_dict({**_config(tmp_path).to_dict(),
                                          "datasets": [{**TINY, "optional": True}]})).cells
    assert [c.cell_id for c in plain] == [c.cell_id for c in flagged]
    results = run_benchmark(_config(tmp_path, {"name": "nope", "label": "X", "optional": True}),
                            tmp_path / "run", progress=False)
    assert results.meta["absent_datasets"] == [
        {"label": "X", "name": "nope", "reason": "no loader registered for 'nope'"}]


def test_every_dataset_absent_is_a_clear_error(tmp_path):
    config = config_from_dict({"datasets": [{"name": "nope", "optional": True}],
                               "descriptors": ["hks"]})
    with pytest.raises(ConfigError, match="every dataset of the configuration is absent"):
        drop_absent(config)
