"""Pair-wise ground truth (TOPKIDS, SHREC'19_r, DT4D-H inter) through the whole runner.

A TOPKIDS-layout release is written with vertex-shuffled copies of one sphere, so the
published pairs ``kid00 -> kidXX`` have ground truth only through the release's
``corres`` files (each shape is its own template). The runner must score those pairs
with the dataset's links, exactly the pairs :meth:`Dataset.ground_truth` gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.datasets import load_dataset
from shapebench.evaluation.config import config_from_dict
from shapebench.evaluation.pair import Pair
from shapebench.evaluation.timings import Timings
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.run.runner import run_benchmark


def _write_topkids(folder, rng):
    sphere = icosphere(2)
    n = sphere.n_vertices
    perms, invs = {}, {}
    for i in range(3):
        name = f"kid{i:02d}"
        perm = rng.permutation(n)
        shape = sphere.with_vertices(sphere.vertices * np.array([1.0 + 0.1 * i, 1.0, 0.9]))
        (folder / "off").mkdir(parents=True, exist_ok=True)
        write_mesh(folder / "off" / f"{name}.off", shape.permuted(perm))
        inv = np.empty_like(perm)
        inv[perm] = np.arange(n)
        perms[name], invs[name] = perm, inv
    (folder / "corres").mkdir()
    for name in ("kid01", "kid02"):
        rows = invs["kid00"][perms[name]] + 1  # per vertex of kidXX, the vertex of kid00
        (folder / "corres" / f"{name}.vts").write_text("".join(f"{v}\n" for v in rows))
    return perms


@pytest.fixture(scope="module")
def topkids_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data") / "TOPKIDS"
    perms = _write_topkids(folder, np.random.default_rng(3))
    config = config_from_dict({
        "datasets": [{"name": "topkids", "root": str(folder), "options": {"progress": False},
                      "pairs": "published"}],
        "descriptors": [{"name": "hks"}], "matchers": [{"name": "nn"}],
        "metrics": ["cmc", "geodesic_error"], "geodesic_method": "fmm", "max_queries": 40})
    results = run_benchmark(config, folder.parent / "run", progress=False)
    return folder, perms, results


def test_the_runner_scores_the_published_linked_pairs(topkids_run):
    _, _, results = topkids_run
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    geo = results.pairs[results.pairs["metric"] == "mean_error/sqrt_area"]
    assert sorted(zip(geo["source"], geo["target"], strict=True)) == [("kid00", "kid01"),
                                                                     ("kid00", "kid02")]
    assert np.isfinite(geo["value"]).all()


def test_a_runner_pair_reads_the_dataset_link(topkids_run):
    folder, perms, _ = topkids_run
    dataset = load_dataset("topkids", root=folder, progress=False)
    a, b = dataset["kid00"], dataset["kid02"]
    pair = Pair(a, b, "fmm", Timings(), link=dataset.link("kid00", "kid02"))
    np.testing.assert_array_equal(pair.ground_truth, dataset.ground_truth("kid00", "kid02"))
    np.testing.assert_array_equal(perms["kid00"][pair.ground_truth[:, 0]],
                                  perms["kid02"][pair.ground_truth[:, 1]])
    with pytest.raises(Exception, match="share no ground truth"):
        Pair(a, b, "fmm", Timings())  # without the link there is none
