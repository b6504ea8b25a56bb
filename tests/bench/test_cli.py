"""The command line: --version, info, run (on a tiny config), import hygiene."""

from __future__ import annotations

import json
import subprocess
import sys

from shapebench import __version__
from shapebench.cli import main


def test_version_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "shapebench", "--version"], capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == f"shapebench {__version__}"


def test_info_json(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["shapebench"] == __version__
    assert info["packages"]["numpy"] and info["packages"]["torch"]
    assert "cuda" in info["devices"]
    assert info["cache_dir"]  # the tests' isolated cache


def test_import_shapebench_is_light():
    code = ("import sys, shapebench, shapebench.evaluation.config, shapebench.run.results, "
            "shapebench.run.runner, "
            "shapebench.datasets.registry, shapebench.descriptors.registry; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "assert 'pymeshlab' not in sys.modules, 'pymeshlab imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_run_command_on_tiny_config(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(
        'name = "tiny"\nmax_queries = 100\n'
        '[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\nn_pairs = 1\n'
        '[[descriptors]]\nname = "hks"\n[[matchers]]\nname = "nn"\n')
    out = tmp_path / "run"
    assert main(["run", "--config", str(config), "--out", str(out), "--quiet", "--no-report"]) == 0
    text = capsys.readouterr().out
    assert f"results in {out}" in text
    # the report's two tables: descriptors, then correspondences, no NaN cells
    assert "synthetic: descriptors" in text and "CMC@1 (%)" in text and "NaN" not in text
    assert (out / "scores.parquet").is_file() and (out / "run.json").is_file()


def test_run_command_reports_bad_config(tmp_path, capsys):
    config = tmp_path / "bad.toml"
    config.write_text('[[datasets]]\nname = "synthetic"\nbogus = 1\n[[descriptors]]\nname = "hks"\n')
    assert main(["run", "--config", str(config), "--out", str(tmp_path / "r")]) == 2
    assert "bad.toml: unknown key(s) ['bogus']" in capsys.readouterr().err
