"""End-to-end methods (rf: Rodola et al. 2014, cn: after Wei et al. 2016) are registry plugins
on scikit-learn's estimator contract, fitted and scored by the benchmark (issue 14, item 8)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from shapebench.datasets.base import ground_truth_pairs
from shapebench.datasets.registry import load_dataset
from shapebench.evaluation.config import config_from_dict
from shapebench.evaluation.methods import Method, get_method_class, make_method, method_names

SMALL = {"rf": {"n_classes": 120, "n_estimators": 12, "max_depth": 14},
         "cn": {"n_classes": 120, "hidden": [64], "epochs": 25, "device": "cpu"}}


@pytest.fixture(scope="module")
def tiny():
    return load_dataset("synthetic", preset="tiny")


def _fit(name, tiny):
    train = [r for r in tiny.split("train") if r.template == "human"]
    return make_method(name, **SMALL[name]).fit([r.shape for r in train],
                                                [r.template_to_vertex for r in train])


@pytest.mark.parametrize("name", ["rf", "cn"])
def test_method_follows_the_estimator_contract(name, tiny):
    cls = get_method_class(name)
    assert name in method_names() and issubclass(cls, Method) and cls.info.name == name
    defaults = {p.name: p.default for p in inspect.signature(cls.__init__).parameters.values()
                if p.name != "self"}
    fresh = cls()
    assert fresh.get_params() == defaults  # __init__ only stores its parameters
    assert not [k for k in vars(fresh) if k.endswith("_")]  # no fitted state before fit
    with pytest.raises(ValueError, match="no parameter 'n_trees'"):
        fresh.set_params(n_trees=3)
    method = make_method(name, **SMALL[name])
    train = [r for r in tiny.split("train") if r.template == "human"]
    assert method.fit([r.shape for r in train], [r.template_to_vertex for r in train]) is method
    assert hasattr(method, "classes_") and len(method.classes_) == SMALL[name]["n_classes"]
    assert method.get_params() == {**defaults, **SMALL[name]}  # fitting changes no parameter


@pytest.mark.parametrize("name", ["rf", "cn"])
def test_method_matches_far_better_than_chance(name, tiny):
    """On an unseen pose pair the matches land near the ground truth; random ones do not."""
    method = _fit(name, tiny)
    test = [r for r in tiny.split("test") if r.template == "human"]
    a, b = test[0], test[1]
    gt = ground_truth_pairs(a, b)
    predicted = method.match(a.shape, b.shape, gt[:, 0])
    assert predicted.shape == (len(gt),) and predicted.dtype == np.int64
    verts = b.shape.vertices
    scale = np.linalg.norm(verts.max(axis=0) - verts.min(axis=0))
    error = np.linalg.norm(verts[predicted] - verts[gt[:, 1]], axis=1).mean() / scale
    random = np.random.default_rng(0).integers(0, b.shape.n_vertices, len(gt))
    chance = np.linalg.norm(verts[random] - verts[gt[:, 1]], axis=1).mean() / scale
    # at most half of chance: the features (WKS) are intrinsic, so left-right flips remain
    assert error < 0.5 * chance, (error, chance)


@pytest.mark.slow
def test_benchmark_runs_rf_and_cn_through_the_registry(tmp_path):
    from shapebench.run.plan import make_plan
    from shapebench.run.runner import run_benchmark

    config = config_from_dict({
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 2}],
        "methods": [{"name": "rf", "params": SMALL["rf"]}, {"name": "cn", "params": SMALL["cn"]}],
        "max_queries": 200})
    cells = make_plan(config).cells
    assert [(c.kind, c.matcher) for c in cells] == [("method", "rf"), ("method", "cn")]
    assert cells[0].provenance["method"]["version"] == get_method_class("rf").info.version
    assert all(c.train_dataset == "synthetic" for c in cells)
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    scores = results.scores
    mean = scores[(scores["metric"] == "mean_error") & (scores["normalization"] == "geodesic_diameter")]
    by_method = mean.set_index("matcher")["value"]
    assert set(by_method.index) == {"rf", "cn"}
    assert (by_method > 0).all() and (by_method < 0.25).all()  # chance is about 0.5
    stages = set(results.timings[results.timings["matcher"] == "rf"]["stage"])
    assert {"descriptor_fit", "matching", "metrics"} <= stages
