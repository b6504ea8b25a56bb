"""Runs you can trust: versioned, verified cells and fits (issue 14, reproductions 1 and 5).

Each test reproduces a reported failure on the tiny synthetic preset and checks the fix.
"""

from __future__ import annotations

import json
import logging
import sys
import textwrap
from dataclasses import asdict

import numpy as np
import pandas as pd
import pytest

from shapebench.datasets import registry as dataset_registry
from shapebench.evaluation.config import ConfigError, config_from_dict
from shapebench.run.results import finished_cells, load_run
from shapebench.run.runner import plan_cells, plan_fits, run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}

# A dataset plugin whose data changes while its configuration does not: the target
# shape of the first evaluation pair is rotated by the angle in ROOT/angle.txt and
# scaled by ROOT/scale.txt (what editing one mesh of a `folder` dataset does).
EDITABLE_DATASET = textwrap.dedent('''
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.geometry.shape import Shape


    def load(root=None):
        data = load_synthetic(preset="tiny")
        angle = float((Path(root) / "angle.txt").read_text())
        scale = float((Path(root) / "scale.txt").read_text())
        target = data.pairs(split="test", mode="published", n=1, seed=0)[0][1]
        c, s = np.cos(angle), np.sin(angle)
        rot = scale * np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        records = []
        for record in data.records:
            if record.name == target:
                shape = Shape(record.shape.vertices @ rot.T, record.shape.faces)
                record = replace(record, shape=shape)
            records.append(record)
        return replace(data, records=tuple(records))
''')


@pytest.fixture
def editable_dataset(tmp_path, monkeypatch):
    """Register ``editable`` (see EDITABLE_DATASET); returns its root folder."""
    module_dir = tmp_path / "plugin"
    module_dir.mkdir()
    (module_dir / "editable_data.py").write_text(EDITABLE_DATASET)
    monkeypatch.syspath_prepend(str(module_dir))
    root = tmp_path / "data"
    root.mkdir()
    (root / "angle.txt").write_text("0")
    (root / "scale.txt").write_text("1")
    monkeypatch.delitem(dataset_registry._REGISTRY, "editable", raising=False)
    dataset_registry.register_dataset("editable", "editable_data:load", replace=True)
    yield root
    dataset_registry._REGISTRY.pop("editable", None)
    sys.modules.pop("editable_data", None)


def _xyz_config(dataset):
    return config_from_dict({"datasets": [dataset], "descriptors": [{"name": "xyz"}],
                             "matchers": [{"name": "nn"}], "metrics": ["cmc", "geodesic_error"],
                             "max_queries": 100})


def _values(results):
    frame = results.scores.set_index(["descriptor", "matcher", "metric", "normalization"])
    return frame["value"].sort_index()


def test_changed_data_recomputes_cells(tmp_path, editable_dataset, caplog):
    """Reproduction 1: rotating and scaling a mesh, then re-running into the same --out."""
    config = _xyz_config({"name": "editable", "root": str(editable_dataset), "n_pairs": 1})
    run_dir = tmp_path / "run"
    before = run_benchmark(config, run_dir, progress=False)
    assert before.errors.empty
    ids_before = set(finished_cells(run_dir))
    (editable_dataset / "angle.txt").write_text("1.2")
    (editable_dataset / "scale.txt").write_text("3.0")
    resumed = run_benchmark(config, run_dir, progress=False)
    fresh = run_benchmark(config, tmp_path / "fresh", progress=False)
    assert {c.cell_id for c in plan_cells(config)}.isdisjoint(ids_before)
    pd.testing.assert_series_equal(_values(resumed), _values(fresh))
    # the edit matters to xyz: the stale scores would have been wrong
    assert not np.allclose(_values(before).to_numpy(), _values(fresh).to_numpy())


def test_cell_ids_carry_versions(monkeypatch):
    """Cell ids change with shapebench's version, the protocol and a component's version."""
    import shapebench.run.plan as runner
    from shapebench.descriptors.spectral import HKS

    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
                               "matchers": [{"name": "nn"}]})
    base = [c.cell_id for c in plan_cells(config)]
    cell = plan_cells(config)[0]
    assert cell.provenance["shapebench"] == runner.__version__
    assert cell.provenance["protocol"] == runner.PROTOCOL_VERSION
    assert cell.provenance["descriptor"]["version"] == HKS.info.version
    assert cell.provenance["descriptor"]["distribution"] == runner.__version__
    monkeypatch.setattr(runner, "PROTOCOL_VERSION", runner.PROTOCOL_VERSION + 1)
    bumped = [c.cell_id for c in plan_cells(config)]
    monkeypatch.undo()
    monkeypatch.setattr(HKS, "info", HKS.info.__class__(**{**asdict(HKS.info), "version": "99"}))
    changed = [c.cell_id for c in plan_cells(config)]
    assert not set(base) & set(bumped) and not set(base) & set(changed)


def test_truncated_cell_file_is_skipped_then_recomputed(tmp_path, caplog):
    """Reproduction 5: a truncated scores.parquet in a finished cell."""
    config = _xyz_config(dict(TINY))
    run_dir = tmp_path / "run"
    first = run_benchmark(config, run_dir, progress=False)
    cell_id = sorted(finished_cells(run_dir))[0]
    path = run_dir / "cells" / cell_id / "scores.parquet"
    path.write_bytes(path.read_bytes()[:50])
    with caplog.at_level(logging.WARNING, logger="shapebench.run.results"):
        loaded = load_run(run_dir)
    assert list(loaded.skipped) == [cell_id]
    assert cell_id not in set(loaded.scores["cell_id"])
    assert "skipping broken cell" in caplog.text
    from shapebench.reports.report import write_report

    write_report([run_dir], tmp_path / "report")  # the report runs on the good cells
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="shapebench.run.runner"):
        again = run_benchmark(config, run_dir, progress=False)
    assert f"cell {cell_id} is not reusable" in caplog.text
    assert again.skipped == {}
    pd.testing.assert_series_equal(_values(again), _values(first))


def test_fit_ids_ignore_evaluation_options():
    common = {"descriptors": [{"name": "osd"}], "matchers": [{"name": "nn"}]}
    a = config_from_dict({**common, "datasets": [{**TINY, "n_pairs": 2}], "max_queries": 100})
    b = config_from_dict({**common, "datasets": [{**TINY, "n_pairs": 1, "pairs": "all"}],
                          "max_queries": 50})
    c = config_from_dict({**common, "datasets": [dict(TINY)], "seed": 1})
    d = config_from_dict({"datasets": [dict(TINY)], "matchers": [{"name": "nn"}],
                          "descriptors": [{"name": "osd", "params": {"n_components": 8}}]})
    ids = [[f.fit_id for f in plan_fits(cfg)] for cfg in (a, b, c, d)]
    assert all(len(i) == 1 for i in ids)
    assert ids[0] == ids[1]
    assert ids[2] != ids[0] and ids[3] != ids[0]
    assert {cell.fit_id for cell in plan_cells(a)} == set(ids[0])


def _osd_config():
    return config_from_dict({"datasets": [dict(TINY)], "descriptors": [{"name": "osd"}],
                             "matchers": [], "metrics": ["cmc"], "max_queries": 100})


def test_identical_fit_reused_across_run_dirs(tmp_path, monkeypatch):
    from shapebench.descriptors.osd import OSD

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))

    config = _osd_config()
    first = run_benchmark(config, tmp_path / "a", progress=False)
    assert first.errors.empty

    def no_refit(self, *args, **kwargs):
        raise AssertionError("an identical fit was refitted")

    monkeypatch.setattr(OSD, "fit", no_refit)
    second = run_benchmark(config, tmp_path / "b", progress=False)
    assert second.errors.empty, second.errors["message"].tolist()
    (fit_a,) = (tmp_path / "a" / "models").glob("*/fit.json")
    (fit_b,) = (tmp_path / "b" / "models").glob("*/fit.json")
    assert json.loads(fit_a.read_text())["weights_hash"] == json.loads(fit_b.read_text())["weights_hash"]
    pd.testing.assert_series_equal(_values(first), _values(second))


def test_execute_fit_verifies_an_existing_fit(tmp_path, monkeypatch):
    from shapebench.run.worker import execute_fit

    monkeypatch.setenv("SHAPEBENCH_CACHE", "off")
    config = _osd_config()
    run_dir = tmp_path / "run"
    (fit,) = plan_fits(config)
    info = execute_fit(config, fit, str(run_dir))
    model = run_dir / "models" / fit.fit_id / info["model_file"]
    good = model.read_bytes()
    model.write_bytes(good[: len(good) // 3])  # truncated, as by a full disk
    again = execute_fit(config, fit, str(run_dir))
    assert model.read_bytes() == good  # refitted (deterministic with the seed), not reused
    assert again["weights_hash"] == info["weights_hash"]
    assert "reused" not in info and "reused" not in again  # both fitted here
    assert execute_fit(config, fit, str(run_dir))["reused"] is True  # now only read back


# -- reproduction 2: workers that die or hang -------------------------------------------
VIOLENT_PLUGIN = textwrap.dedent('''
    import os
    import signal
    import time

    from shapebench.descriptors.base import Descriptor, DescriptorInfo


    class Violent(Descriptor):
        info = DescriptorInfo(name="violent", kind="baseline")

        def __init__(self, how: str = "exit"):
            self.how = how

        def _compute(self, shape):
            if self.how == "exit":
                os._exit(3)
            if self.how == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            if self.how == "hang":
                time.sleep(10_000)
            raise RuntimeError("this plugin always fails")
''')


@pytest.fixture
def violent_plugin(tmp_path, monkeypatch):
    path = tmp_path / "violent_plugin.py"
    path.write_text(VIOLENT_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "violent_plugin:Violent"


def _violent_config(target, hows, **extra):
    descriptors = [{"name": target, "label": f"violent-{how}", "params": {"how": how}}
                   for how in hows] + [{"name": "xyz"}]
    return config_from_dict({"datasets": [dict(TINY)], "descriptors": descriptors,
                             "matchers": [{"name": "nn"}], "metrics": ["cmc", "geodesic_error"],
                             "max_queries": 100, **extra})


def test_dying_worker_costs_only_its_cell(tmp_path, violent_plugin):
    config = _violent_config(violent_plugin, ["exit", "kill"])
    results = run_benchmark(config, tmp_path / "run", jobs=2, progress=False)
    cells = plan_cells(config)
    assert len(cells) == 6
    errors = results.errors.set_index("descriptor")
    assert set(errors.index) == {"violent-exit", "violent-kill"}
    assert len(results.errors) == 4  # one error row per cell of the two plugins
    assert errors.loc["violent-exit", "message"].str.contains("exited with status 3").all()
    assert errors.loc["violent-kill", "message"].str.contains("killed by SIGKILL").all()
    assert set(results.errors["error_type"]) == {"WorkerDied"}
    # every xyz cell ran to the end
    assert set(results.scores[results.scores["descriptor"] == "xyz"]["matcher"]) == {"-", "nn"}
    assert len(results.meta["failed_cells"]) == 4 and len(results.meta["cells"]) == 6
    statuses = {c: info["status"] for c, info in finished_cells(results.path).items()}
    assert sorted(statuses.values()) == ["error"] * 4 + ["ok"] * 2


@pytest.mark.slow  # waits out its 20 s cell_timeout
def test_hung_cell_times_out(tmp_path, violent_plugin):
    config = _violent_config(violent_plugin, ["hang"], matchers=[], cell_timeout=20.0)
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert list(results.errors["descriptor"]) == ["violent-hang"]
    assert results.errors["error_type"].tolist() == ["TaskTimeout"]
    assert "longer than 20 s" in results.errors["message"].iloc[0]
    assert set(results.scores["descriptor"]) == {"xyz"}


def test_cli_reports_failed_cells_and_exits_nonzero(tmp_path, violent_plugin, capsys):
    from shapebench.cli import main

    config = tmp_path / "tiny.toml"
    config.write_text(
        'name = "tiny"\nmax_queries = 100\nmetrics = ["cmc"]\n'
        '[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\nn_pairs = 1\n'
        f'[[descriptors]]\nname = "{violent_plugin}"\nparams = {{ how = "raise" }}\n'
        '[[descriptors]]\nname = "xyz"\n[[matchers]]\nname = "nn"\n')
    code = main(["run", "--config", str(config), "--out", str(tmp_path / "run"), "--quiet",
                 "--no-report"])
    assert code == 1
    assert "2 of 4 cells failed" in capsys.readouterr().out


# -- reproduction 6: two writers of one run directory -----------------------------------
def _write_same_cell(args):
    from shapebench.run.results import write_cell

    run_dir, writer, n = args
    for i in range(n):
        scores = pd.DataFrame([{"cell_id": "c", "seed": 0, "dataset": "d", "descriptor": "x",
                                "descriptor_params": "{}", "matcher": "-", "metric": "cmc@1",
                                "value": float(writer), "n": i, "normalization": "",
                                "geodesic_solver": ""}])
        write_cell(run_dir, "c", {"status": "ok", "writer": writer}, {"scores": scores},
                   artifacts={"similarity": {"x": np.full(1000, writer)}})
    return writer


def test_concurrent_writers_of_one_cell(tmp_path):
    """Stress: four processes rewrite the same cell 25 times each, at the same time."""
    import multiprocessing as mp

    from shapebench.run.results import cell_problem

    with mp.get_context("spawn").Pool(4) as pool:
        assert sorted(pool.map(_write_same_cell, [(tmp_path, w, 25) for w in range(4)])) == [0, 1, 2, 3]
    assert [p.name for p in (tmp_path / "cells").iterdir()] == ["c"]  # no leftovers
    folder = tmp_path / "cells" / "c"
    assert cell_problem(folder) is None
    info = json.loads((folder / "cell.json").read_text())
    loaded = load_run_tables(tmp_path)
    assert loaded["value"].tolist() == [float(info["writer"])]  # files of one writer only


def load_run_tables(run_dir):
    from shapebench.run.results import collect_tables

    return collect_tables(run_dir)["scores"]


HOLD_LOCK = """
import sys, time
from filelock import FileLock
lock = FileLock(sys.argv[1])
lock.acquire()
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
"""


def test_second_runner_exits_or_waits(tmp_path, capsys):
    import subprocess

    from shapebench.cli import main
    from shapebench.run.runner import RunDirLocked

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    config = _xyz_config(dict(TINY))
    other = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(run_dir / ".lock"), "6"],
                             stdout=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirLocked, match="in use by another shapebench run"):
            run_benchmark(config, run_dir, progress=False)
        toml = tmp_path / "tiny.toml"
        toml.write_text('[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\n'
                        'n_pairs = 1\n[[descriptors]]\nname = "xyz"\n')
        assert main(["run", "--config", str(toml), "--out", str(run_dir), "--quiet",
                     "--no-report"]) == 2
        assert "in use by another shapebench run" in capsys.readouterr().err
        assert not (run_dir / "cells").exists()  # the second runner did no work
        results = run_benchmark(config, run_dir, progress=False, lock_timeout=None)  # waits
        assert other.poll() is not None  # ... until the first one had finished
    finally:
        other.kill()
        other.wait()
    assert results.errors.empty and len(finished_cells(run_dir)) == 2


# -- reproduction 3: plugins reach the workers -------------------------------------------
NAMED_PLUGIN = textwrap.dedent('''
    import numpy as np

    from shapebench.descriptors.base import Descriptor, DescriptorInfo


    class Centred(Descriptor):
        info = DescriptorInfo(name="centred_xyz", kind="baseline", version="3")

        def _compute(self, shape):
            v = shape.vertices - shape.vertices.mean(axis=0)
            return v.astype(np.float32)
''')


def test_plugins_and_runtime_datasets_reach_spawned_workers(tmp_path, editable_dataset):
    from shapebench.descriptors.registry import unregister_descriptor

    plugin = tmp_path / "named_plugin.py"
    plugin.write_text(NAMED_PLUGIN)
    # the descriptor by its registered name (from config.plugins), on a dataset that
    # exists only through register_dataset in this process, run in two spawned workers
    config = config_from_dict({"datasets": [{"name": "editable", "root": str(editable_dataset),
                                             "n_pairs": 1}],
                               "descriptors": [{"name": "centred_xyz"}],
                               "matchers": [{"name": "nn"}], "metrics": ["cmc"],
                               "max_queries": 100, "plugins": [f"{plugin}:Centred"]})
    try:
        results = run_benchmark(config, tmp_path / "run", jobs=2, progress=False)
        cell = plan_cells(config)[0]
    finally:
        unregister_descriptor("centred_xyz")
    assert results.errors.empty, results.errors["message"].tolist()
    assert set(results.scores["matcher"]) == {"-", "nn"}
    assert cell.registrations["descriptors"] == {"centred_xyz": f"{plugin.resolve()}:Centred"}
    assert cell.registrations["datasets"]["editable"]["loader"] == "editable_data:load"
    assert cell.provenance["descriptor"]["version"] == "3"
    assert cell.provenance["descriptor"]["distribution"].startswith("file-sha1:")


# -- reproduction 4: unknown names and parameters stop the run before any work -----------
@pytest.mark.parametrize(("change", "message"), [
    ({"descriptors": [{"name": "hsk"}]}, "unknown descriptor 'hsk'. Did you mean 'hks'"),
    ({"descriptors": [{"name": "hks", "params": {"recipee": "paper"}}]},
     "descriptor 'hks' (hks): unknown parameter(s) ['recipee']. Did you mean 'recipe'"),
    ({"matchers": [{"name": "nn", "params": {"metrik": "cosine"}}]},
     "matcher 'nn' (nn): unknown parameter(s) ['metrik']. Did you mean 'metric'"),
    ({"methods": [{"name": "rf", "params": {"n_estimator": 3}}]},
     "method 'rf' (rf): unknown parameter(s) ['n_estimator']. Did you mean 'n_estimators'"),
    ({"datasets": [{"name": "synthetc"}]}, "unknown dataset 'synthetc'. Did you mean 'synthetic'"),
    # issue 14 item 8: metrics and methods are registries, resolved at plan time
    ({"metrics": ["cmcc"]}, "unknown metric 'cmcc'. Did you mean 'cmc'"),
    ({"methods": [{"name": "rff"}]}, "unknown method 'rff'. Did you mean 'rf'"),
    ({"metric_params": {"cmc.max_rnk": 3}}, "unknown parameter(s) ['max_rnk']"),
    ({"datasets": [{"name": "synthetic", "options": {"presett": "tiny"}}]},
     "unknown parameter(s) ['presett']. Did you mean 'preset'"),
    # a chain's parameters, prefixed with the step they go to
    ({"matchers": [{"name": "fmap+zoomout", "params": {"zoomout.k_ned": 60}}]},
     "unknown parameter(s) ['zoomout.k_ned']. Did you mean 'zoomout.k_end'"),
    ({"matchers": [{"name": "fmap+zoomout", "params": {"nn.metric": "cosine"}}]},
     "unknown parameter(s) ['nn.metric']"),
])
def test_unknown_names_and_params_stop_the_run(tmp_path, change, message):
    from shapebench.run.runner import PlanError

    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
            "matchers": [{"name": "nn"}], **change}
    config = config_from_dict(data)
    with pytest.raises(PlanError) as info:
        run_benchmark(config, tmp_path / "run", progress=False)
    assert message in str(info.value)
    assert not (tmp_path / "run").exists()  # nothing was planned, locked or written


def test_prefixed_chain_parameters_pass_validation():
    """``"zoomout.descriptor_weight"`` names one step of a chain (``fmap`` has a
    ``descriptor_weight`` of its own): the plan accepts it as make_matcher does."""
    from shapebench.run.plan import validate_config

    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
            "matchers": [{"name": "fmap+zoomout",
                          "params": {"zoomout.descriptor_weight": 1.0, "k_end": 40}}]}
    validate_config(config_from_dict(data))


def test_unknown_metric_params_stop_at_load_time():
    """Metric parameters have a schema: a typo is refused when the config loads."""
    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "hks"}],
            "metric_params": {"cmc_max_rnk": 5}}
    with pytest.raises(ConfigError, match="(?i)did you mean 'cmc_max_rank'"):
        config_from_dict(data)


def test_cli_unknown_descriptor_exits_2(tmp_path, capsys):
    from shapebench.cli import main

    out = tmp_path / "run"
    assert main(["run", "--descriptor", "nosuch", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "unknown descriptor 'nosuch'" in err and "Registered:" in err
    assert not out.exists()


def test_cli_help_states_descriptor_and_method_semantics(capsys):
    from shapebench.cli import main

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "the config's end-to-end methods (rf, cn) still run: add --method none" in text
    assert "1 the run finished but some cells failed" in text


# -- reproduction 7 (first half): shared per-shape work done once, charged to no cell ----
def _compute_once(args):
    import time as _time

    from shapebench.geometry.cache import Cache

    root, marker = args

    def compute():
        with open(marker, "a") as handle:
            handle.write("computed\n")
        _time.sleep(1.0)
        return {"x": np.arange(5)}

    return Cache(root).get_or_compute("spectrum", "abc", {"k": 3}, 1, compute)["x"].tolist()


def test_parallel_cache_misses_compute_a_key_once(tmp_path):
    import multiprocessing as mp

    marker = tmp_path / "marker.txt"
    with mp.get_context("spawn").Pool(3) as pool:
        results = pool.map(_compute_once, [(tmp_path / "cache", marker)] * 3)
    assert results == [list(range(5))] * 3
    assert marker.read_text().splitlines() == ["computed"]  # the others waited, then read it


def test_shared_work_reported_per_shape_once(tmp_path, monkeypatch):
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))  # a cold cache
    config = config_from_dict({"datasets": [{**TINY, "n_pairs": 2}],
                               "descriptors": [{"name": "hks"}, {"name": "wks"}],
                               "matchers": [], "metrics": ["cmc"], "max_queries": 100})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty
    timings = results.timings[results.timings["device"] == "cpu-wall"]  # a row per computation
    shared = timings[timings["stage"].str.startswith("shared:")]
    spectra = shared[shared["stage"] == "shared:spectrum"]
    assert len(spectra) >= 2 and spectra["shape"].is_unique  # each shape's spectrum once
    assert set(spectra["cell_id"]) <= set(results.meta["cells"])
    # the spectrum stage of the cells now holds only cache reads: far below the compute
    cell_spectrum = timings[timings["stage"] == "spectrum"].groupby("descriptor")["seconds"].sum()
    assert cell_spectrum.max() < spectra["seconds"].sum()
    # descriptor outputs are shared work of their own, once per (shape, descriptor)
    desc = shared[shared["stage"] == "shared:descriptor"]
    assert not desc.duplicated(["descriptor", "shape"]).any() and len(desc) >= 4


def test_two_workers_compute_each_descriptor_once(tmp_path, monkeypatch):
    """Under --jobs 2 a descriptor cell and its match cell run at once: one computes each
    shape's descriptor, the other waits for it (reproduction 7, "computed in two cells")."""
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = config_from_dict({"datasets": [{**TINY, "n_pairs": 2}], "descriptors": [{"name": "hks"}],
                               "matchers": [{"name": "nn"}], "metrics": ["cmc", "geodesic_error"],
                               "max_queries": 100})
    results = run_benchmark(config, tmp_path / "run", jobs=2, progress=False)
    assert results.errors.empty
    timings = results.timings[results.timings["device"] == "cpu-wall"]  # a row per computation
    desc = timings[timings["stage"] == "shared:descriptor"]
    assert len(desc) >= 2 and desc["shape"].is_unique
    spectra = timings[timings["stage"] == "shared:spectrum"]
    assert spectra["shape"].is_unique
