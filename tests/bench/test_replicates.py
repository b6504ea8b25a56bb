"""Configuration keys that change what runs: ``seeds`` (an axis), a descriptor's
``weights`` (a saved model, loaded instead of fitted) and ``pairs = "unordered"``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapebench.datasets.synthetic import load_synthetic
from shapebench.evaluation.config import config_from_dict
from shapebench.run.plan import PlanError, make_plan, validate_config
from shapebench.run.runner import run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}


def _osd(**extra):
    return config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "osd", **extra}],
                             "matchers": [], "metrics": ["cmc"], "max_queries": 100})


def test_seeds_are_an_axis_of_cells_and_fits(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({**_osd().to_dict(), "seeds": [0, 1]})
    plan = make_plan(config)
    assert sorted(c.seed for c in plan.cells) == [0, 1]
    assert sorted(f.seed for f in plan.fits) == [0, 1]
    assert len({c.cell_id for c in plan.cells}) == 2 and len({f.fit_id for f in plan.fits}) == 2
    single = make_plan(_osd())
    assert [c.seed for c in single.cells] == [0]
    assert single.cells[0].cell_id in {c.cell_id for c in plan.cells}  # seed 0 is the same cell

    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors["message"].tolist()
    assert sorted(results.scores["seed"].unique()) == [0, 1]
    # the same evaluation pairs in both replicates, different fits (the seed reached OSD)
    assert (results.pairs.groupby("seed")[["source", "target"]].apply(
        lambda f: tuple(map(tuple, f.drop_duplicates().values))).nunique() == 1)
    fits = [json.loads(p.read_text()) for p in (tmp_path / "run" / "models").glob("*/fit.json")]
    assert len(fits) == 2 and fits[0]["weights_hash"] != fits[1]["weights_hash"]
    # what each fit used: its seed and the shapes it was trained and validated on
    dataset = load_synthetic(preset="tiny")
    assert sorted(f["seed"] for f in fits) == [0, 1]
    for fit in fits:
        assert fit["train_shapes"] == list(dataset.splits["train"])
        assert fit["val_shapes"] == list(dataset.splits["val"])
    by_seed = results.scores[results.scores.metric == "cmc@1"].set_index("seed")["value"]
    assert sorted(by_seed.index) == [0, 1]  # one score per replicate (rows in cell-id order)


def test_weights_load_a_saved_model_instead_of_fitting(tmp_path, monkeypatch):
    from shapebench.descriptors.osd import OSD

    monkeypatch.setenv("SHAPEBENCH_CACHE", "off")
    fitted = run_benchmark(_osd(), tmp_path / "fit", progress=False)
    assert fitted.errors.empty
    (fit_json,) = (tmp_path / "fit" / "models").glob("*/fit.json")
    model = fit_json.parent / json.loads(fit_json.read_text())["model_file"]

    def no_fit(self, *args, **kwargs):
        raise AssertionError("a descriptor with weights was fitted")

    monkeypatch.setattr(OSD, "fit", no_fit)
    config = _osd(weights=str(model))
    plan = make_plan(config)
    assert plan.fits == [] and plan.cells[0].fit_id is None
    assert plan.cells[0].provenance["descriptor"]["weights"]["path"] == str(model.resolve())
    loaded = run_benchmark(config, tmp_path / "loaded", progress=False)
    assert loaded.errors.empty, loaded.errors["message"].tolist()
    a = fitted.scores.set_index("metric")["value"].sort_index()
    b = loaded.scores.set_index("metric")["value"].sort_index()
    np.testing.assert_allclose(a.values, b.values)

    model.write_bytes(model.read_bytes() + b"x")  # another file: another cell id
    assert make_plan(config).cells[0].cell_id != plan.cells[0].cell_id


def test_bad_weights_stop_the_plan(tmp_path):
    with pytest.raises(PlanError, match="not found"):
        validate_config(_osd(weights=str(tmp_path / "nothing.safetensors")))
    hks = config_from_dict({"datasets": [dict(TINY)],
                            "descriptors": [{"name": "hks", "weights": str(tmp_path)}]})
    with pytest.raises(PlanError, match="not learned"):
        validate_config(hks)


def test_unordered_pairs_are_each_pair_once():
    data = load_synthetic(preset="tiny")
    ordered = data.pairs(split="test", mode="all")
    unordered = data.pairs(split="test", mode="unordered")
    assert len(unordered) * 2 == len(ordered)
    assert {frozenset(p) for p in unordered} == {frozenset(p) for p in ordered}
    assert len({frozenset(p) for p in unordered}) == len(unordered)
    assert len(data.pairs(split="test", mode="unordered", n=2, seed=0)) == 2


def test_dataset_matchers_select_cells_without_changing_their_ids(tmp_path, monkeypatch):
    """``datasets[i].matchers``: an expensive matcher on one dataset only."""
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    base = {"datasets": [dict(TINY, label="A"), dict(TINY, label="B")],
            "descriptors": ["hks"], "matchers": ["nn", "spectral"], "metrics": ["cmc"],
            "max_queries": 100}
    every = make_plan(config_from_dict(base)).cells
    base["datasets"][1]["matchers"] = ["nn"]
    chosen = make_plan(config_from_dict(base)).cells
    matched = {(c.dataset, c.matcher) for c in chosen if c.kind == "match"}
    assert matched == {("A", "nn"), ("A", "spectral"), ("B", "nn")}
    # the cells kept are the very cells of the full matrix (a resumed run reuses them)
    assert {c.cell_id for c in chosen} < {c.cell_id for c in every}
    assert len(every) - len(chosen) == 1
    base["datasets"][1]["matchers"] = ["spectrl"]
    with pytest.raises(Exception, match=r"datasets\[1\]\.matchers names \['spectrl'\]"):
        config_from_dict(base)


def test_seeds_option_runs_part_of_the_axis_and_the_whole_reuses_it(tmp_path, monkeypatch,
                                                                     caplog):
    """``shapebench run --seeds 1``: the seed-1 cells of the configured axis; a later run
    with every seed computes only the others."""
    import logging

    from shapebench.cli import main
    from shapebench.run.results import load_run

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = tmp_path / "seeds.toml"
    config.write_text(
        'name = "seeds"\nseeds = [0, 1]\nmax_queries = 100\nmetrics = ["cmc"]\n'
        '[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\nn_pairs = 1\n'
        '[[descriptors]]\nname = "hks"\n[[matchers]]\nname = "nn"\n')
    out = tmp_path / "run"
    args = ["run", "--config", str(config), "--out", str(out), "--quiet", "--no-report"]
    assert main([*args, "--seeds", "1"]) == 0
    assert sorted(load_run(out).scores["seed"].unique()) == [1]
    with caplog.at_level(logging.INFO, logger="shapebench.run.runner"):
        assert main(args) == 0
    assert "4 cells, 2 finished, 2 to run" in caplog.text
    assert sorted(load_run(out).scores["seed"].unique()) == [0, 1]
    with pytest.raises(SystemExit):
        main([*args, "--seeds", "x"])


def test_run_json_records_the_kernels_each_fit_chose(tmp_path, monkeypatch):
    """``amp="auto"``: the probe's verdict (float32 or bf16, and its timings) reaches
    ``run.json``, per fit."""
    pytest.importorskip("torch")
    from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    params = {**DiffusionNetDescriptor.conformance_params(), "max_steps": 4, "amp": "auto"}
    data = {"name": "synthetic", "options": {"preset": "tiny", "n_poses": 5}, "n_pairs": 1}
    config = config_from_dict({"datasets": [data], "matchers": [], "metrics": ["cmc"],
                               "descriptors": [{"name": "diffusionnet", "params": params}],
                               "max_queries": 50})
    run_benchmark(config, tmp_path / "run", progress=False)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    (fit_id,) = [f.fit_id for f in make_plan(config).fits]
    kernels = run["kernels"][fit_id]
    assert kernels["amp"] in ("off", "bf16")
    probe = kernels["amp_probe"]
    assert probe["use"] == (kernels["amp"] == "bf16") and probe["float32_s"] > 0


def test_replicates_score_the_same_query_points(tmp_path, monkeypatch):
    """The query points are drawn with the configuration's seed, like the pairs: a
    descriptor and matcher that no seed drives score identically in every replicate, even
    when only some of the vertices are queries."""
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": ["hks"],
                               "matchers": ["nn"], "metrics": ["geodesic_error"],
                               "max_queries": 40, "seeds": [0, 1, 2]})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    scores = results.scores[results.scores.matcher == "nn"]
    by_seed = scores.pivot_table(index=["metric", "normalization"], columns="seed",
                                 values="value")
    points = scores[~scores["metric"].isin(["pairs_scored", "pairs_missing"])]  # n: pairs
    assert by_seed.shape[1] == 3 and (points["n"] == 40).all()  # 40 of the vertices
    np.testing.assert_array_equal(by_seed[0], by_seed[1])
    np.testing.assert_array_equal(by_seed[0], by_seed[2])
