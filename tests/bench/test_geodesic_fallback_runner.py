"""A non-manifold mesh through the whole runner, fast marching requested (issue 16).

Fast marching cannot handle an edge shared by three faces. The cell must not be lost:
that shape's geodesics come from the heat method (its rows say so), every metric is
present, and a metric that fails outright leaves the pair's other metrics in place.
"""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape
from shapebench.run.runner import run_benchmark


def _write_dataset(folder):
    """Three ellipsoids sharing a vertex order (``.vts`` rows 0..161, 0-based); the
    third, ``mesh052``, has a fin on one edge (that edge is shared by 3 faces)."""
    sphere = icosphere(2)
    corres = folder / "corres"
    corres.mkdir(parents=True)
    for name, scale in [("mesh050", (1.0, 1.0, 1.0)), ("mesh051", (1.2, 0.9, 1.0)),
                        ("mesh052", (0.9, 1.1, 1.3))]:
        V = sphere.vertices * np.array(scale)
        F = sphere.faces
        if name == "mesh052":
            a, b = F[0, 0], F[0, 1]
            V = np.vstack([V, 0.5 * (V[a] + V[b]) * 1.3])
            F = np.vstack([F, [[a, b, len(V) - 1]]])
        write_mesh(folder / f"{name}.off", Shape(V, F, name=name))
        (corres / f"{name}.vts").write_text("\n".join(map(str, range(sphere.n_vertices))) + "\n")


@pytest.fixture(scope="module")
def fin_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("nonmanifold")
    _write_dataset(folder)
    config = config_from_dict({
        "datasets": [{"name": "folder", "label": "remeshed", "root": str(folder),
                      "options": {"index_base": 0}, "pairs": "all"}],
        "descriptors": [{"name": "hks"}], "matchers": [{"name": "nn"}],
        "metrics": ["cmc", "roc", "geodesic_error"], "geodesic_method": "fmm",
        "max_queries": 60})
    return run_benchmark(config, folder.parent / f"{folder.name}-run", progress=False)


def test_non_manifold_mesh_with_fmm_keeps_every_metric(fin_run):
    results = fin_run
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    metrics = set(results.scores["metric"])
    assert {"cmc@1", "roc_auc", "roc_eer", "mean_error", "correct@0.25"} <= metrics
    # six ordered pairs, each with its geodesic metrics
    geo = results.pairs[results.pairs["metric"] == "mean_error/geodesic_diameter"]
    assert len(geo) == 6
    assert np.isfinite(geo["value"]).all()


def test_solver_is_recorded_per_pair(fin_run):
    pairs = fin_run.pairs
    geo = pairs[pairs["metric"].isin(["mean_error/sqrt_area", "roc_auc"])]
    onto_fin = geo[geo["target"] == "mesh052"]
    others = geo[geo["target"] != "mesh052"]
    assert len(onto_fin) and len(others)
    assert onto_fin["geodesic_solver"].str.startswith("heat:").all()
    assert onto_fin["geodesic_solver"].str.contains("fallback from fmm").all()
    assert others["geodesic_solver"].str.startswith("fmm:").all()
    # the cell's scores name both solvers
    solvers = fin_run.scores.loc[fin_run.scores["metric"] == "roc_auc", "geodesic_solver"]
    assert solvers.str.contains("fallback from fmm").all() and solvers.str.contains("fmm:").all()


def test_per_dataset_geodesic_method_overrides_the_global_one(tmp_path):
    folder = tmp_path / "data"
    _write_dataset(folder)
    config = config_from_dict({
        "datasets": [{"name": "folder", "root": str(folder), "options": {"index_base": 0},
                      "pairs": "all", "n_pairs": 2, "geodesic_method": "dijkstra"}],
        "descriptors": [{"name": "hks"}], "matchers": [{"name": "nn"}],
        "geodesic_method": "fmm", "max_queries": 40})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    solvers = results.pairs["geodesic_solver"].replace("", np.nan).dropna()
    assert len(solvers) and solvers.str.startswith("dijkstra:").all()


def test_a_failing_metric_keeps_the_other_metrics(tmp_path, monkeypatch):
    import shapebench.evaluation.pair as pair

    folder = tmp_path / "data"
    _write_dataset(folder)

    def broken(shape, sources, method):
        raise RuntimeError(f"solver exploded on {shape.name}")

    monkeypatch.setattr(pair, "geodesic_rows", broken)
    config = config_from_dict({
        "datasets": [{"name": "folder", "root": str(folder), "options": {"index_base": 0},
                      "pairs": "all", "n_pairs": 2}],
        "descriptors": [{"name": "hks"}], "matchers": [{"name": "nn"}], "max_queries": 40})
    results = run_benchmark(config, tmp_path / "run", progress=False, jobs=1)
    scores = results.scores
    desc = scores[scores["matcher"] == "-"]
    assert {"cmc@1", "cmc@10", "cmc@50"} <= set(desc["metric"])  # CMC survives ROC's failure
    assert "roc_auc" not in set(desc["metric"])
    errors = results.errors
    assert errors["message"].str.contains("solver exploded").all()
    assert errors["stage"].str.contains(r"pair mesh05\d->mesh05\d: (?:roc|geodesic_error)").all()
    assert set(errors["stage"].str.extract(r": (\w+)$")[0]) == {"roc", "geodesic_error"}


def test_dataset_spec_separates_training_data_from_evaluation_options():
    from shapebench.evaluation.config import DatasetSpec

    base = DatasetSpec("faust_r", root="/data", options={"split": "ren"})
    evaluated = DatasetSpec("faust_r", label="fr", root="/data", options={"split": "ren"},
                            split="val", pairs="sampled", n_pairs=3, geodesic_method="heat")
    assert evaluated.training_data() == base.training_data()
    assert evaluated.evaluation() != base.evaluation()
    assert evaluated.evaluation()["n_pairs"] == 3
    other_split = DatasetSpec("faust_r", root="/data", options={"split": "paper"})
    assert other_split.training_data() != base.training_data()
    assert DatasetSpec("faust_r", root="/data", options={"split": "ren"},
                       train_split="ren_train").training_data() != base.training_data()
