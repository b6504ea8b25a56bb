"""A cell of many pairs matched in shards on all the workers, then scored by the cell."""

from __future__ import annotations

import json
import textwrap

import pandas as pd
import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.evaluation.stages import MIN_PAIRS_PER_SHARD, maps_dir, n_shards, shard_pairs
from shapebench.run.runner import make_plan, run_benchmark

# tiny synthetic test split: two templates of 4 shapes, so ulrssm's rule gives 2 x 16 pairs
TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": "all", "n_pairs": 4}


def _config(**extra):
    data = {"datasets": [dict(TINY)], "descriptors": [{"name": "wks"}],
            "matchers": [{"name": "nn"}], "metrics": ["geodesic_error"], "max_queries": 100,
            "protocols": ["shapebench", "ulrssm"], "report": False}
    data.update(extra)
    return config_from_dict(data)


def test_shards_partition_the_pairs_in_order():
    pairs = [(f"s{i}", f"t{i}") for i in range(11)]
    shards = [shard_pairs(pairs, i, 3) for i in range(3)]
    assert sorted(p for s in shards for p in s) == sorted(pairs)
    assert sum(len(s) for s in shards) == len(pairs)  # disjoint
    assert shards[1] == [pairs[1], pairs[4], pairs[7], pairs[10]]
    with pytest.raises(ValueError, match="shard 3 is not one of 0..2"):
        shard_pairs(pairs, 3, 3)


def test_only_cells_whose_maps_are_files_and_have_enough_pairs_are_sharded():
    config = _config()
    spec = config.datasets[0]
    assert n_shards(config, "match", spec, workers=2) == 2  # 32 pairs
    assert n_shards(config, "match", spec, workers=8) == 32 // MIN_PAIRS_PER_SHARD
    assert n_shards(config, "match", spec, workers=1) == 1
    assert n_shards(config, "descriptor", spec, workers=2) == 1
    few = _config(protocols=["shapebench"])  # the default protocol's 4 pairs: not worth a shard
    assert n_shards(few, "match", few.datasets[0], workers=2) == 1
    many = _config(protocols=["shapebench"], datasets=[{**TINY, "n_pairs": 20}])
    assert n_shards(many, "match", many.datasets[0], workers=2) == 2  # one path for all cells


def test_a_sharded_default_cell_scores_what_one_worker_scores(tmp_path):
    """The default protocol's cells take the one evaluation path too: 20 pairs matched in
    2 shards (their farthest-point queries only), the same numbers as one worker, and the
    shards' maps not kept."""
    config = _config(protocols=["shapebench"], datasets=[{**TINY, "n_pairs": 20}])
    one = run_benchmark(config, tmp_path / "one", progress=False, jobs=1)
    two = run_benchmark(config, tmp_path / "two", progress=False, jobs=2)
    assert list(two.meta["map_shards"].values()) == [2]
    pd.testing.assert_frame_equal(_comparable(one.scores), _comparable(two.scores))
    assert not any((tmp_path / "two" / "maps").rglob("*.npy"))


@pytest.fixture(scope="module")
def serial_and_sharded(tmp_path_factory):
    serial = run_benchmark(_config(export_maps=True), tmp_path_factory.mktemp("serial"),
                           progress=False, jobs=1)
    with pytest.MonkeyPatch.context() as patch:  # a cold cache: the shards compute what is shared
        patch.setenv("SHAPEBENCH_CACHE", str(tmp_path_factory.mktemp("cold-cache")))
        sharded = run_benchmark(_config(), tmp_path_factory.mktemp("sharded"), progress=False,
                                jobs=2)
    return serial, sharded


def _comparable(frame: pd.DataFrame) -> pd.DataFrame:
    """Without the cell id (the runs differ in nothing else), in a fixed row order."""
    drop = [c for c in ("cell_id",) if c in frame]
    keys = [c for c in ("descriptor", "matcher", "protocol", "metric", "normalization", "source",
                        "target", "threshold") if c in frame]
    return frame.drop(columns=drop).sort_values(keys).reset_index(drop=True)


def test_a_sharded_cell_scores_what_the_serial_cell_scores(serial_and_sharded):
    serial, sharded = serial_and_sharded
    assert serial.errors.empty and sharded.errors.empty
    cell = next(c for c in make_plan(_config()).cells if c.kind == "match")
    assert sharded.meta["map_shards"] == {cell.cell_id: 2}
    assert serial.meta["map_shards"] == {}
    match = {name: run.scores[run.scores.matcher == "nn"] for name, run in
             (("serial", serial), ("sharded", sharded))}
    assert set(match["sharded"]["protocol"]) == {"shapebench", "ulrssm"}
    pd.testing.assert_frame_equal(_comparable(match["serial"]), _comparable(match["sharded"]))
    for table in ("pairs", "curves"):
        ours, theirs = getattr(serial, table), getattr(sharded, table)
        pd.testing.assert_frame_equal(_comparable(ours), _comparable(theirs))


def test_the_shards_timings_are_the_cells_and_their_maps_are_not_kept(serial_and_sharded):
    """The shards' timing rows (``shard`` 0 and 1) are in the cell's table; the maps
    folder is gone (no ``export_maps``)."""
    _, sharded = serial_and_sharded
    timings = sharded.timings[sharded.timings.matcher == "nn"]
    by_shard = timings.dropna(subset=["shard"]).groupby("shard")["stage"].apply(set)
    assert sorted(by_shard.index) == [0, 1]
    assert all({"matching", "map_shard_total"} <= stages for stages in by_shard)
    # the geodesic rows of the metrics were computed (cache misses) in the shards, side by
    # side, and the cell found them cached
    computed = timings[timings.stage == "shared:geodesic_rows"]
    assert len(computed) and computed["shard"].notna().all()
    cell = next(c for c in make_plan(_config()).cells if c.kind == "match")
    info = json.loads((sharded.path / "cells" / cell.cell_id / "cell.json").read_text())
    assert info["map_shards"] == 2
    assert not maps_dir(sharded.path, cell.cell_id, cell.provenance).exists()  # export_maps is off


METRIC = '''
import os

from shapebench.evaluation.metrics import Metric, MetricInfo


class WorkerThreads(Metric):
    info = MetricInfo(name="worker_threads", cells="match")

    def update(self, pair, correspondence):
        return [{"metric": "worker_threads", "value": float(os.environ["OMP_NUM_THREADS"])}]

    def compute(self):
        from threadpoolctl import threadpool_info

        most = max(p["num_threads"] for p in threadpool_info())
        return {"scores": [{"metric": "worker_threads", "value": float(most)}]}
'''


@pytest.mark.slow
def test_dask_worker_processes_run_cells_on_their_share_of_the_cores(tmp_path, monkeypatch):
    """Two Dask worker processes on this machine run each cell with at most cores // 2
    threads (not with the count a single local job would get)."""
    distributed = pytest.importorskip("distributed")
    import shapebench.run.runner
    from shapebench.core.parallel import available_cores, thread_plan
    from shapebench.evaluation.metrics import register_metric

    monkeypatch.delenv("SHAPEBENCH_THREADS", raising=False)
    # as on quiet cores: a local job would get them all, so a worker that ran on the
    # local plan's count (not its share) would show it
    monkeypatch.setattr(shapebench.run.runner, "thread_plan", lambda jobs: thread_plan(jobs, busy=0))
    (tmp_path / "threads_metric.py").write_text(textwrap.dedent(METRIC))
    register_metric("worker_threads", f"{tmp_path / 'threads_metric.py'}:WorkerThreads")
    config = _config(protocols=["shapebench"], metrics=["geodesic_error", "worker_threads"],
                     descriptors=[{"name": "xyz"}, {"name": "wks"}])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        results = run_benchmark(config, tmp_path / "run", progress=False,
                                scheduler=cluster.scheduler_address)
    seen = results.scores[results.scores.metric == "worker_threads"]["value"]
    share = max(1, available_cores() // 2)  # fewer where other processes keep cores busy
    assert len(seen) and all(1 <= v <= share for v in seen), sorted(set(seen))
    assert "host's free cores" in results.meta["threads"]["dask_workers"]


def test_the_protocols_matrices_are_built_on_all_workers_before_the_cells(serial_and_sharded):
    """With --jobs 2 and a cold cache, the ulrssm matrices of the target shapes are made
    by the runner's workers ahead of the cells (``protocol_matrices`` in run.json), and
    the cells score the same numbers as the serial run, which built them itself."""
    serial, sharded = serial_and_sharded
    warm = sharded.meta["protocol_matrices"]
    assert warm["problems"] == [] and warm["seconds"] > 0
    assert "protocol_matrices" not in serial.meta  # --jobs 1: the cell builds them
    pd.testing.assert_frame_equal(_comparable(serial.scores), _comparable(sharded.scores))


def test_the_replicates_of_a_seed_free_cell_share_one_set_of_maps(tmp_path, monkeypatch):
    """WKS + nn does not depend on the replicate seed: its three replicates match each
    pair once (one maps folder, kept for them) and score the same numbers; a matcher
    that draws from its seed (spectral matching's farthest-point start) has a folder
    per replicate."""
    from shapebench.matching import matchers

    calls = {"nn": 0}
    real = matchers.NearestNeighbor.match

    def counted(self, *args, **kwargs):
        calls["nn"] += 1
        return real(self, *args, **kwargs)

    monkeypatch.setattr(matchers.NearestNeighbor, "match", counted)
    config = _config(seeds=[0, 1, 2], matchers=[{"name": "nn"}, {"name": "spectral"}])
    plan = make_plan(config)
    cells = [c for c in plan.cells if c.kind == "match"]
    assert {c.matcher: c.maps_seeded for c in cells} == {"nn": False, "spectral": True}
    nn_cells = [c for c in cells if c.matcher == "nn"]
    assert len({c.cell_id for c in nn_cells}) == 3  # three replicates, each its own cell
    folders = {maps_dir(tmp_path, c.cell_id, c.provenance, c.maps_seeded) for c in nn_cells}
    spectral = [c for c in cells if c.matcher == "spectral"]
    assert len(folders) == 1 and len({maps_dir(tmp_path, c.cell_id, c.provenance, c.maps_seeded)
                                      for c in spectral}) == 3
    # the configuration's own seed keeps the folder it always had
    first = next(c for c in nn_cells if c.seed == 0)
    assert folders == {maps_dir(tmp_path, first.cell_id, first.provenance)}
    results = run_benchmark(_config(seeds=[0, 1, 2]), tmp_path / "run", progress=False, jobs=1)
    assert results.errors.empty
    n_pairs = len({(s, t) for s, t in results.pairs[results.pairs.matcher == "nn"]
                   [["source", "target"]].itertuples(index=False)})
    assert calls["nn"] == n_pairs  # once a pair, not once a pair and replicate
    assert any((tmp_path / "run" / "maps" / next(iter(folders)).name).glob("*.npy"))
    scores = results.scores[results.scores.matcher == "nn"]
    by_seed = {seed: _comparable(frame.drop(columns=["seed"]))
               for seed, frame in scores.groupby("seed")}
    assert sorted(by_seed) == [0, 1, 2]
    pd.testing.assert_frame_equal(by_seed[0], by_seed[1])
    pd.testing.assert_frame_equal(by_seed[0], by_seed[2])
