"""Named protocols in the runner: maps computed once per pair, scored under each protocol."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.evaluation.config import ConfigError, config_from_dict
from shapebench.evaluation.map_scoring import ScoringOptions, score_maps
from shapebench.evaluation.pair import load_dataset_spec
from shapebench.evaluation.stages import maps_dir
from shapebench.run.runner import make_plan, run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": "all", "n_pairs": 4}


def _config(**extra):
    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "wks"}],
            "matchers": [{"name": "nn"}], "metrics": ["geodesic_error"], "max_queries": 100}
    data.update(extra)
    return config_from_dict(data)


def test_default_protocols_leave_cell_ids_as_they_were():
    plain = make_plan(_config()).cells
    explicit = make_plan(_config(protocols=["shapebench"])).cells
    assert [c.cell_id for c in plain] == [c.cell_id for c in explicit]
    assert all("protocols" not in c.provenance for c in plain)
    named = make_plan(_config(protocols=["shapebench", "ulrssm"])).cells
    # descriptor cells do not depend on the protocols; match cells do
    assert named[0].cell_id == plain[0].cell_id and named[1].cell_id != plain[1].cell_id
    assert make_plan(_config(export_maps=True)).cells[1].cell_id != plain[1].cell_id


def test_unknown_or_empty_protocols_are_config_errors():
    with pytest.raises(ConfigError, match="ulrssm"):
        _config(protocols=["ulrsm"])
    with pytest.raises(ConfigError, match="at least one"):
        _config(protocols=[])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    default = run_benchmark(_config(), tmp_path_factory.mktemp("default"), progress=False)
    config = _config(protocols=["shapebench", "attentivefmaps", "ulrssm"], export_maps=True)
    named = run_benchmark(config, tmp_path_factory.mktemp("named"), progress=False)
    return config, default, named


def test_every_row_names_its_protocol_and_shapebench_rows_equal_a_default_run(runs):
    config, default, named = runs
    assert named.errors.empty, named.errors[["stage", "message"]].to_string()
    match = named.scores[named.scores["matcher"] == "nn"]
    assert set(match["protocol"]) == {"shapebench", "attentivefmaps", "ulrssm"}
    assert match["protocol"].notna().all()
    assert named.curves[named.curves["matcher"] == "nn"]["protocol"].notna().all()
    # the harness's own protocol: the same numbers as a cell without protocols
    ours = match[match["protocol"] == "shapebench"].set_index(["metric", "normalization"])["value"]
    base = default.scores[default.scores["matcher"] == "nn"]
    assert "protocol" not in base or base["protocol"].isna().all()
    base = base.set_index(["metric", "normalization"])["value"]
    assert len(base) and ours.loc[base.index].tolist() == base.tolist()
    counts = match[match["metric"] == "pairs_scored"].set_index("protocol")["value"]
    # tiny synthetic test split: two templates of 4 shapes each
    assert counts["ulrssm"] == 2 * 16 and counts["attentivefmaps"] == 2 * 6


def test_exported_maps_rescore_to_the_same_numbers(runs):
    config, _, named = runs
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    folder = maps_dir(named.path, cell.cell_id, cell.provenance)
    files = sorted(folder.glob("*.npy"))
    assert len(files) == 2 * 16  # the union: ulrssm's pairs hold the others
    maps = {tuple(f.stem.split("-")): np.load(f) for f in files}
    dataset = load_dataset_spec(config.datasets[0])
    scores = named.scores[named.scores["metric"] == "mean_error"]
    for name in ("attentivefmaps", "ulrssm"):
        value = score_maps(name, dataset, maps, ScoringOptions()).value
        stored = scores[scores["protocol"] == name]["value"].item()
        assert value == stored


def test_a_run_under_other_protocols_reuses_the_exported_maps(runs, caplog):
    """The maps folder is keyed without the protocols: a run of the same cells under
    another protocol set reads the maps instead of matching again (same numbers)."""
    import logging

    config, _, named = runs
    other = _config(protocols=["attentivefmaps"], export_maps=True)
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    cell2 = next(c for c in make_plan(other).cells if c.kind == "match")
    assert cell.cell_id != cell2.cell_id
    assert maps_dir(named.path, cell.cell_id, cell.provenance) == \
        maps_dir(named.path, cell2.cell_id, cell2.provenance)
    with caplog.at_level(logging.INFO, logger="shapebench.evaluation.stages"):
        again = run_benchmark(other, named.path, progress=False)
    assert "12 of 12 maps reused" in caplog.text
    s, t = again.scores, named.scores
    pick = lambda f: f[(f["metric"] == "mean_error") & (f["protocol"] == "attentivefmaps")]  # noqa: E731
    assert pick(s)["value"].tolist() == pick(t)["value"].tolist()
