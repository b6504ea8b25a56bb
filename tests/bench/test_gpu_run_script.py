"""The GPU script's CPU dry run and its wheelhouse builder (issue 27, item 6)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pandas as pd
import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"_script_{name}", SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_gpu_run_dry_run_on_cpu(tmp_path, monkeypatch):
    """``scripts/gpu_run.py --device cpu --dry-run``: both learned descriptors fitted and
    evaluated through the runner on meshes read from OFF files, without pymeshlab."""
    pytest.importorskip("torch")
    monkeypatch.setitem(sys.modules, "pymeshlab", None)  # restored after the test
    monkeypatch.setenv("OUT", str(tmp_path / "out"))
    (tmp_path / "out").mkdir()
    gpu_run = _script("gpu_run")
    rc = gpu_run.main(["--device", "cpu", "--dry-run", "--out", str(tmp_path / "run")])
    assert rc == 0
    summary = json.loads((tmp_path / "out" / "gpu_run.json").read_text())
    assert summary["device"] == "cpu" and summary["failed_cells"] == []
    assert set(summary["timings"]) == {"triplet_cnn", "diffusionnet"}
    for stages in summary["timings"].values():
        assert stages["descriptor_fit"]["cpu-wall"] > 0
        assert "descriptor_compute" in stages
    matching = summary["matching"]  # the matching core, numpy against the torch path
    assert matching["kernel"]["cpu_s"] > 0 and matching["kernel"]["device_s"] > 0
    assert matching["kernel"]["agreement"] > 0.99
    assert matching["fmap+zoomout"]["cpu_s"] > 0
    timings = pd.read_parquet(tmp_path / "out" / "timings.parquet")
    assert {"cpu-wall", "cpu-time"} <= set(timings["device"])
    scores = {(s["descriptor"], s["metric"]) for s in summary["scores"]}
    assert {("triplet_cnn", "mean_error"), ("diffusionnet", "mean_error")} <= scores
    # the meshes came from files in FAUST_r's layout, through the project's readers
    data = tmp_path / "run" / "dry_run_data"
    assert len(list(data.glob("*.off"))) == 7 and len(list((data / "corres").glob("*.vts"))) == 7


def test_gpu_run_refuses_cuda_without_a_gpu(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    monkeypatch.setitem(sys.modules, "pymeshlab", None)
    assert _script("gpu_run").main(["--device", "cuda", "--out", str(tmp_path)]) == 2


def test_wheelhouse_builder_commands_and_size_check(tmp_path, capsys):
    builder = _script("build_wheelhouse")
    assert builder.main(["--dest", str(tmp_path / "whl"), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "potpourri3d==" in text and "robust-laplacian==" in text and "platformdirs" in text
    assert "pymeshlab" not in text and "--python-version 3.12" in text
    assert "--only-binary=:all:" in text and "pip wheel --no-deps" in text
    folder = tmp_path / "whl"
    folder.mkdir()
    (folder / "small-1.0-py3-none-any.whl").write_bytes(b"x" * 1024)
    total, _ = builder.check_size(folder, 60)
    assert total < 0.01
    (folder / "big-1.0-py3-none-any.whl").write_bytes(b"x" * (2 * builder.MIB))
    with pytest.raises(SystemExit, match="over the 1 MiB limit"):
        builder.check_size(folder, 1)
    (folder / "pymeshlab-2023.12-cp312-cp312-manylinux.whl").write_bytes(b"x")
    with pytest.raises(SystemExit, match="must not be in the wheelhouse"):
        builder.check_size(folder, 60)
