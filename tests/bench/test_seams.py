"""The seams users hit, each reproduced from outside (issue 34, item 6): file targets for
every kind, ``score``'s short output and its handling of missing or reversed maps,
``--pairs given``, ``.npy`` headers refused before allocation, no bars off a terminal."""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.evaluation.config import config_from_dict
from shapebench.run.results import load_run
from shapebench.run.runner import run_benchmark

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": "all", "n_pairs": 4}
PROTOCOLS = ["shapebench", "attentivefmaps", "ulrssm"]

DATASET_PLUGIN = '''
from shapebench.datasets.registry import dataset_loader
from shapebench.datasets.synthetic import load_synthetic


@dataset_loader("myds", version="1", summary="the tiny synthetic set", files=False)
def load_myds(root=None):
    data = load_synthetic(preset="tiny")
    return data
'''


@pytest.fixture
def plugin_file(tmp_path, monkeypatch):
    path = tmp_path / "myds.py"
    path.write_text(DATASET_PLUGIN)
    monkeypatch.chdir(tmp_path)
    return path


# -- file targets ----------------------------------------------------------------------------
def test_a_dataset_plugin_file_works_as_plugin_config_name_and_check(plugin_file, tmp_path):
    base = ["--descriptor", "hks", "--matcher", "nn", "--method", "none", "--n-pairs", "1",
            "--no-report", "--quiet"]
    assert main(["run", "--plugin", "myds.py:load_myds", "--dataset", "myds",
                 "--out", str(tmp_path / "a"), *base]) == 0
    assert main(["run", "--dataset", "myds.py:load_myds", "--out", str(tmp_path / "b"),
                 *base]) == 0
    config = tmp_path / "c.toml"
    config.write_text(textwrap.dedent('''
        name = "c"
        [[datasets]]
        name = "myds.py:load_myds"
        n_pairs = 1
        [[descriptors]]
        name = "hks"
        [[matchers]]
        name = "nn"
    '''))
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "c"), "--quiet",
                 "--no-report"]) == 0
    for run in ("a", "b", "c"):
        scores = load_run(tmp_path / run).scores
        assert (scores["metric"] == "mean_error").any()
    assert main(["check", "dataset", "myds.py:load_myds"]) == 0


# -- score -----------------------------------------------------------------------------------
def _score(folder, out, *extra):
    return main(["score", str(folder), "--dataset", "synthetic", "--option", "preset=tiny",
                 "--n-pairs", "4", "--max-queries", "100", "--out", str(out), "--quiet", *extra])


def _scored_pairs(folder, out, protocol) -> list[tuple[str, str]]:
    """The pairs ``protocol`` scores, found by scoring every exported map."""
    assert _score(folder, out, "--protocol", protocol) == 0
    pairs = load_run(out).pairs
    if "protocol" in pairs and pairs["protocol"].notna().any():
        pairs = pairs[pairs["protocol"] == protocol]
    return sorted(set(zip(pairs["source"], pairs["target"], strict=True)))


@pytest.mark.parametrize("protocol", ["shapebench", "attentivefmaps", "ulrssm"])
def test_score_scores_the_maps_present_and_prints_a_short_summary(exported, tmp_path, capsys,
                                                                  protocol):
    """One map of many: every protocol, the default included, scores it, lists what is
    missing in errors.parquet, and prints at most 15 lines."""
    run, folder = exported
    source, target = _scored_pairs(folder, tmp_path / "all", protocol)[0]
    few = tmp_path / "few"
    few.mkdir()
    shutil.copy(folder / f"{source}-{target}.npy", few)  # one map of the protocol's pairs
    capsys.readouterr()
    assert _score(few, tmp_path / "out", "--protocol", protocol, "--pairs", "all") == 1
    printed = capsys.readouterr()
    lines = printed.out.splitlines() + printed.err.splitlines()
    assert len(lines) <= 15, lines
    assert "nothing scored" not in printed.out
    results = load_run(tmp_path / "out")
    s = results.scores
    s = s.assign(protocol=s["protocol"].fillna("shapebench")) if "protocol" in s else \
        s.assign(protocol="shapebench")
    count = s[(s["metric"] == "pairs_scored") & (s["protocol"] == protocol)].iloc[0]
    assert count["value"] == 1 and count["n"] > 1
    assert len(results.errors) >= count["n"] - 1  # every missing pair is listed


def test_reversed_files_are_said_in_one_line(exported, tmp_path, capsys):
    """attentivefmaps scores each unordered pair as the map from the second shape onto the
    first: files written the other way round score nothing, and the output says why."""
    _, folder = exported
    flipped = tmp_path / "flipped"
    flipped.mkdir()
    for source, target in _scored_pairs(folder, tmp_path / "all", "attentivefmaps"):
        shutil.copy(folder / f"{source}-{target}.npy",  # named the other way round
                    flipped / f"{target}-{source}.npy")
    capsys.readouterr()
    assert _score(flipped, tmp_path / "out", "--protocol", "attentivefmaps") == 1
    out = capsys.readouterr().out
    line = [ln for ln in out.splitlines() if "other direction" in ln]
    assert len(line) == 1 and "--pairs given" in line[0]


def test_pairs_given_scores_exactly_the_files_pairs(exported, tmp_path, capsys):
    from shapebench.evaluation.protocols import get_protocol
    from shapebench.reports.published import protocol_mark

    _, folder = exported
    some = tmp_path / "some"
    some.mkdir()
    files = sorted(folder.glob("*.npy"))[:3]
    for path in files:
        shutil.copy(path, some / path.name)
    assert _score(some, tmp_path / "out", "--protocol", "attentivefmaps",
                  "--protocol", "ulrssm", "--pairs", "given") == 0
    out = capsys.readouterr().out
    assert "attentivefmaps@given" in out and "(3 of 3 pairs)" in out
    results = load_run(tmp_path / "out")
    pairs = results.pairs
    given = pairs[pairs["protocol"] == "ulrssm@given"]
    assert sorted(zip(given["source"], given["target"], strict=True)) == sorted(
        tuple(p.stem.split("-")) for p in files)
    # the protocol's other facts are kept; against a published row its pairs differ
    p = get_protocol("attentivefmaps@given")
    assert p.geodesics == get_protocol("attentivefmaps").geodesics and p.pairs == "config"
    row = {**get_protocol("attentivefmaps").facts()}
    assert protocol_mark(row, "attentivefmaps@given") == "differs: pairs"


def test_a_npy_header_of_another_shape_is_refused_before_allocation(exported, tmp_path):
    """A header declaring 10^11 rows (745 GiB) is refused from the header alone."""
    from shapebench.evaluation.map_files import MapFileError, read_point_map

    _, folder = exported
    bad = tmp_path / "bad"
    shutil.copytree(folder, bad)
    victim = sorted(bad.glob("*.npy"))[0]
    with open(victim, "wb") as handle:
        np.lib.format.write_array_header_1_0(
            handle, {"descr": "<i8", "fortran_order": False, "shape": (10**11,)})
    with pytest.raises(MapFileError, match=r"header declares an array of shape \(100000000000,\)"):
        read_point_map(victim, 500, 500)
    assert _score(bad, tmp_path / "out", "--protocol", "ulrssm") == 1
    messages = " ".join(load_run(tmp_path / "out").errors["message"])
    assert "header declares" in messages and "Unable to allocate" not in messages


# -- bars and benchmarks ---------------------------------------------------------------------
def test_no_bars_when_quiet_or_off_a_terminal(tmp_path):
    """A fit with progress bars on, run with its output redirected to a file: the log
    holds no bar (tqdm writes carriage returns); ``--quiet`` turns them off everywhere."""
    from shapebench.geometry.bars import QUIET_ENV, bar, quiet

    code = ("from shapebench.geometry.bars import bar\n"
            "for _ in bar(range(3), desc='x', mininterval=0): pass\n")
    log = tmp_path / "log"
    with open(log, "w") as handle:
        subprocess.run([sys.executable, "-c", code], stderr=handle, stdout=handle, check=True)
    assert "\r" not in log.read_text() and "x:" not in log.read_text()
    import os

    os.environ[QUIET_ENV] = "1"
    try:
        assert quiet() and bar(range(2)).disable
    finally:
        del os.environ[QUIET_ENV]
    assert bar(range(2), enabled=False).disable


def test_no_benchmark_writes_into_docs_by_default():
    """Benchmarks write their tables where an environment variable says, else into their
    temporary folder: no default path into the committed docs/."""
    import re

    root = Path(__file__).resolve().parents[1] / "benchmarks"
    for path in root.glob("*.py"):
        source = path.read_text()
        assert not re.search(r'REPO\s*/\s*"docs"', source), path.name
        assert not re.search(r'Path\("docs"\)', source), path.name


# -- the fit record ----------------------------------------------------------------------------
RECORDING_PLUGIN = '''
import json
from pathlib import Path

import numpy as np

from shapebench.descriptors.base import Descriptor, DescriptorInfo, FitRecord


class Recording(Descriptor):
    """A learned descriptor that declares its fit record and takes validation shapes."""

    info = DescriptorInfo(name="recording", version="1", learned=True)
    fit_takes_validation = True

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def fit(self, shapes, correspondences=None, val_shapes=None, val_correspondences=None):
        self.n_val_ = len(val_shapes or [])
        self.w_ = np.float32(self.scale)
        return self

    def fit_record(self):
        return FitRecord(history=[{"step": 0, "val_score": 0.5}],
                         metadata={"n_val": self.n_val_, "converged": True})

    def _compute(self, shape):
        return (shape.vertices[:, :1] * self.w_).astype(np.float32)

    def weights_hash(self):
        return f"w{float(self.w_)}"

    def save(self, path):
        path = Path(str(path) + ".json")
        path.write_text(json.dumps({"w": float(self.w_), "scale": self.scale}))
        return path

    def load(self, path):
        data = json.loads(Path(path).read_text())
        self.scale, self.w_ = data["scale"], np.float32(data["w"])
        return self
'''


def test_the_worker_reads_the_fit_record_a_descriptor_declares(tmp_path, monkeypatch):
    """fit.json's history and metadata are what ``fit_record()`` declares, and validation
    shapes reach ``fit`` because the class says it takes them (no signature sniffing)."""
    import json

    monkeypatch.setenv("SHAPEBENCH_CACHE", "off")
    (tmp_path / "recording.py").write_text(RECORDING_PLUGIN)
    target = f"{tmp_path / 'recording.py'}:Recording"
    data = {"name": "synthetic", "options": {"preset": "tiny", "n_poses": 5}, "n_pairs": 1}
    config = config_from_dict({"datasets": [data], "matchers": ["nn"],
                               "metrics": ["geodesic_error"], "max_queries": 50,
                               "descriptors": [{"name": target}]})
    results = run_benchmark(config, tmp_path / "run", progress=False)
    assert results.errors.empty, results.errors["message"].tolist()
    (fit_json,) = (tmp_path / "run" / "models").glob("*/fit.json")
    info = json.loads(fit_json.read_text())
    assert info["history"] == [{"step": 0, "val_score": 0.5}]
    assert info["metadata"]["converged"] is True and info["metadata"]["n_val"] > 0
    assert info["val_shapes"]  # the validation split was passed


def test_fits_only_trains_the_fits_and_runs_no_cell(tmp_path, capsys, monkeypatch):
    """``run --fits-only``: the fits the cells need are made (and cached), no cell runs; a
    later run finds them and fits nothing."""
    import json

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    config = tmp_path / "c.toml"
    config.write_text(textwrap.dedent('''
        name = "c"
        metrics = ["geodesic_error"]
        [[datasets]]
        name = "synthetic"
        options = { preset = "tiny" }
        n_pairs = 1
        [[descriptors]]
        name = "osd"
        [[matchers]]
        name = "nn"
    '''))
    out = tmp_path / "run"
    assert main(["run", "--config", str(config), "--out", str(out), "--fits-only",
                 "--quiet", "--no-report"]) == 0
    printed = capsys.readouterr().out
    assert "1 fits, no cell run (--fits-only)" in printed
    assert list((out / "models").glob("*/fit.json")) and not (out / "cells").exists()
    meta = json.loads((out / "run.json").read_text())
    assert list(meta["fits"].values()) == ["ok"]
    assert main(["run", "--config", str(config), "--out", str(out), "--quiet",
                 "--no-report"]) == 0
    assert list((out / "cells").iterdir())
    # a fresh run directory finds the fit in the cache: copied, said so, not timed as a fit
    from shapebench.run.worker import fit_is_ready

    fit_id = next(iter(meta["fits"]))
    fresh = tmp_path / "fresh"
    assert fit_is_ready(fit_id, fresh) and not fit_is_ready("osd__0000000000000000", fresh)
    capsys.readouterr()
    assert main(["run", "--config", str(config), "--out", str(fresh), "--fits-only",
                 "--quiet", "--no-report"]) == 0
    assert f"fit {fit_id} reused" in capsys.readouterr().err


def test_a_pair_list_naming_shapes_the_dataset_lacks_is_refused():
    from shapebench.evaluation.config import ConfigError, DatasetSpec
    from shapebench.evaluation.pair import load_dataset_spec

    spec = DatasetSpec(name="synthetic", options={"preset": "tiny"}, pairs="given",
                       pair_list=[["human_s0_p1", "human_s0_p2"], ["nobody", "human_s0_p1"]])
    dataset = load_dataset_spec(spec)
    with pytest.raises(ConfigError, match="nobody"):
        spec.evaluation_pairs(dataset, 0)
    ok = DatasetSpec(name="synthetic", options={"preset": "tiny"}, pairs="given",
                     pair_list=[["human_s0_p1", "human_s0_p2"]])
    assert ok.evaluation_pairs(dataset, 0) == [("human_s0_p1", "human_s0_p2")]
