"""The benchmark runner end to end on the built-in synthetic data (tiny preset)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.run.results import finished_cells, load_run
from shapebench.run.runner import plan_cells, run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 2}


def small_config(**extra):
    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}, {"name": "wks"}],
            "matchers": [{"name": "nn"}, {"name": "spectral"}], "max_queries": 150}
    data.update(extra)
    return config_from_dict(data)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    config = small_config(descriptors=[{"name": "hks"}, {"name": "wks"}, {"name": "osd"}],
                          methods=[{"name": "rf", "params": {"n_classes": 60, "n_estimators": 8}}])
    return config, run_benchmark(config, run_dir, progress=False)


def test_run_produces_tidy_tables(finished_run):
    config, results = finished_run
    assert results.errors.empty, results.errors[["stage", "message"]].to_string()
    assert len(finished_cells(results.path)) == len(plan_cells(config)) == 3 * 3 + 1
    # the learned descriptor was fitted once, saved, and loaded by its three cells
    fits = list((results.path / "models").glob("*/fit.json"))
    assert len(fits) == 1
    fit = json.loads(fits[0].read_text())
    assert (fits[0].parent / fit["model_file"]).is_file() and fit["weights_hash"]
    assert set(results.scores[results.scores["descriptor"] == "osd"]["matcher"]) == {"-", "nn", "spectral"}
    scores = results.scores
    for column in ("dataset", "descriptor", "descriptor_params", "matcher", "metric", "value", "n",
                   "seed", "geodesic_solver", "normalization"):
        assert column in scores
    desc = scores[scores["matcher"] == "-"]
    assert set(desc["metric"]) >= {"cmc@1", "cmc@10", "cmc@50", "roc_auc", "roc_eer"}
    match = scores[scores["matcher"] != "-"]
    counts = match["metric"].isin(["pairs_scored", "pairs_missing"])  # pairs, not errors
    assert set(match[~counts]["normalization"]) == {"sqrt_area", "geodesic_diameter"}
    assert (match[counts]["value"] >= 0).all()
    assert match[~counts]["geodesic_solver"].str.startswith("fmm").all()
    rates = scores[~scores["metric"].isin(["pairs_scored", "pairs_missing"])]
    assert ((rates["value"] >= 0) & (rates["value"] <= 1)).all()
    # a descriptor carries information: CMC@50 far above chance (50 / n_vertices)
    n = 942
    assert (desc[desc["metric"] == "cmc@50"]["value"] > 5 * 50 / n).all()
    # the meta file records seed, versions, machine and times
    meta = results.meta
    assert meta["seed"] == 0 and meta["finished"] and meta["machine"]["cores"] >= 1
    assert "numpy" in meta["machine"]["packages"]
    # curves are monotone and reach 1 where they should
    curves = results.curves
    for (_, _, _, curve, _norm), group in curves.groupby(
            ["dataset", "descriptor", "matcher", "curve", "normalization"]):
        y = group.sort_values("x")["y"].to_numpy()
        assert np.all(np.diff(y) >= -1e-12), curve
        if curve == "roc":
            assert y[-1] == pytest.approx(1.0)
    # timings per stage
    stages = set(results.timings["stage"])
    assert {"descriptor_compute", "matching", "metrics", "geodesics", "cell_total"} <= stages
    assert (results.timings["seconds"] >= 0).all()


def test_rerun_skips_finished_cells(finished_run, monkeypatch):
    config, results = finished_run
    import shapebench.run.worker as worker

    calls = []
    monkeypatch.setattr(worker, "execute_cell", lambda *a: calls.append(a))
    again = run_benchmark(config, results.path, progress=False)
    assert calls == []
    pd.testing.assert_frame_equal(again.scores, results.scores)


def test_failing_plugin_becomes_error_row(tmp_path):
    plugin = tmp_path / "broken_plugin.py"
    plugin.write_text(textwrap.dedent('''
        from shapebench.descriptors.base import Descriptor, DescriptorInfo

        class Broken(Descriptor):
            info = DescriptorInfo(name="broken", kind="baseline")

            def __init__(self, when: str = "compute"):
                self.when = when

            def _compute(self, shape):
                raise RuntimeError("this plugin always fails")
    '''))
    sys.path.insert(0, str(tmp_path))
    try:
        config = config_from_dict({"datasets": [dict(TINY)],
                                   "descriptors": [{"name": "broken_plugin:Broken"}, {"name": "hks"}],
                                   "matchers": [{"name": "nn"}], "max_queries": 100})
        results = run_benchmark(config, tmp_path / "run", progress=False)
    finally:
        sys.path.remove(str(tmp_path))
    errors = results.errors
    assert set(errors["descriptor"]) == {"broken_plugin:Broken"}
    assert errors["message"].str.contains("this plugin always fails").all()
    assert errors["error_type"].eq("RuntimeError").all()
    # the healthy descriptor's cells are complete
    hks = results.scores[results.scores["descriptor"] == "hks"]
    assert set(hks["matcher"]) == {"-", "nn"}


RESUME_SCRIPT = """
import sys
from shapebench.evaluation.config import config_from_dict
from shapebench.run.runner import run_benchmark
config = config_from_dict({"datasets": [{"name": "synthetic", "options": {"preset": "tiny"},
                                         "n_pairs": 2}],
                           "descriptors": [{"name": "hks"}, {"name": "wks"}, {"name": "gps"}],
                           "matchers": [{"name": "nn"}, {"name": "spectral"}],
                           "max_queries": 150})
run_benchmark(config, sys.argv[1], progress=False)
"""


@pytest.mark.slow  # ~40 s on 2 cores: a run in a child process, killed, then resumed
def test_killed_run_resumes_without_duplicates(tmp_path):
    run_dir = tmp_path / "run"
    script = tmp_path / "run.py"
    script.write_text(RESUME_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(run_dir)], env=env)
    deadline = time.time() + 240
    try:
        while time.time() < deadline and len(finished_cells(run_dir)) < 2:
            if proc.poll() is not None:
                break
            time.sleep(0.2)
    finally:
        proc.kill()
        proc.wait()
    done_before = set(finished_cells(run_dir))
    assert 2 <= len(done_before) < 9, "the run should have been killed mid-way"
    mtimes = {c: (run_dir / "cells" / c / "cell.json").stat().st_mtime for c in done_before}
    subprocess.run([sys.executable, str(script), str(run_dir)], env=env, check=True, timeout=600)
    results = load_run(run_dir)
    assert len(finished_cells(run_dir)) == 9
    # cells finished before the kill were not recomputed
    assert all((run_dir / "cells" / c / "cell.json").stat().st_mtime == t for c, t in mtimes.items())
    dup = results.scores.duplicated(["cell_id", "metric", "normalization"])
    assert not dup.any()
    assert results.scores["cell_id"].nunique() == 9


@pytest.mark.slow
def test_dask_local_cluster_matches_local_processes(tmp_path):
    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
                               "matchers": [{"name": "nn"}], "max_queries": 100})
    local = run_benchmark(config, tmp_path / "local", jobs=2, progress=False)
    dask = run_benchmark(config, tmp_path / "dask", scheduler="local", progress=False)
    key = ["cell_id", "metric", "normalization"]
    a = local.scores.sort_values(key).reset_index(drop=True)
    b = dask.scores.sort_values(key).reset_index(drop=True)
    assert len(a) and a[key].equals(b[key])
    np.testing.assert_allclose(a["value"].to_numpy(float), b["value"].to_numpy(float), rtol=0, atol=0)


def test_run_json_records_configuration(finished_run):
    _, results = finished_run
    meta = json.loads((results.path / "run.json").read_text())
    assert meta["config"]["datasets"][0]["options"] == {"preset": "tiny"}
    assert meta["threads_per_job"] >= 1
