"""Clean failures (issue 26 item 4): one or two lines naming the file or option, exit 2 when
nothing ran, the traceback only with ``-vv``; ``run.json`` written only once the plan and
the data have loaded; run files as readable as the user's umask makes new files.

Each probe failed on 558b734: a 34-72-line traceback with exit 1, a finished run's
``run.json`` overwritten by a re-run that failed while loading data, files 0600 / 0700.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from shapebench.evaluation.config import config_from_dict
from shapebench.run.runner import run_benchmark

TINY = ["--descriptor", "xyz", "--matcher", "nn", "--method", "none", "--n-pairs", "1",
        "--no-report", "--quiet"]
TINY_TOML = ('max_queries = 30\nmetrics = ["geodesic_error"]\ngeodesic_method = "heat"\n'
             '[[datasets]]\nname = "synthetic"\noptions = { preset = "tiny" }\nn_pairs = 1\n'
             '[[descriptors]]\nname = "xyz"\n[[matchers]]\nname = "nn"\n')


def shapebench(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "shapebench", *args], capture_output=True,
                          text=True, env=env, timeout=300, cwd=cwd)


def assert_clean(done: subprocess.CompletedProcess, *named: str) -> None:
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2, done.stderr
    assert 1 <= len(lines) <= 2 and "Traceback" not in done.stderr, done.stderr
    for text in named:
        assert text in done.stderr, done.stderr


def test_a_dataset_root_that_does_not_exist(tmp_path):
    missing = tmp_path / "no_such_root"
    done = shapebench("run", "--dataset", "faust_r", "--data-root", str(missing),
                      "--out", str(tmp_path / "run"), *TINY)
    assert_clean(done, str(missing), "--data-root")


def test_a_garbage_mesh_in_a_folder_dataset(tmp_path):
    folder = tmp_path / "meshes"
    folder.mkdir()
    for name in ("a", "b"):
        (folder / f"{name}.off").write_text("OFF\n3 1 0\n0 0 0\n1 0 0\nxx\n3 0 1 2\n")
    done = shapebench("run", "--dataset", "folder", "--data-root", str(folder),
                      "--out", str(tmp_path / "run"), *TINY)
    assert_clean(done, "a.off", "line 5")


def test_an_out_that_cannot_be_written(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")  # as root, a read-only folder would still be writable
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    done = shapebench("run", "--config", str(config), "--out", str(blocker / "run"), "--quiet")
    assert_clean(done, str(blocker / "run"), "--out")


def test_the_traceback_comes_with_vv(tmp_path):
    done = shapebench("-vv", "run", "--dataset", "faust_r", "--data-root", str(tmp_path / "x"),
                      "--out", str(tmp_path / "run"), *TINY)
    assert done.returncode == 2 and "Traceback" in done.stderr


def test_an_unknown_kind_or_plugin_is_one_line(tmp_path):
    assert_clean(shapebench("list", "matchr"), "Did you mean 'matcher'")
    assert_clean(shapebench("run", "--plugin", str(tmp_path / "nope.py") + ":X", *TINY),
                 "nope.py")


@pytest.mark.slow
def test_a_rerun_that_fails_loading_data_keeps_the_finished_run_json(tmp_path, tiny_config):
    out = tmp_path / "run"
    run_benchmark(config_from_dict(tiny_config()), out, progress=False)
    before = json.loads((out / "run.json").read_text())
    assert before["finished"]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[datasets]]\nname = "faust_r"\nroot = "/no/such/root"\n\n'
                   '[[descriptors]]\nname = "xyz"\n')
    done = shapebench("run", "--config", str(bad), "--out", str(out), "--quiet")
    assert done.returncode == 2, done.stderr
    assert json.loads((out / "run.json").read_text()) == before


@pytest.mark.slow
def test_run_files_follow_the_umask(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    args = ["run", "--config", str(config), "--out", str(tmp_path / "run"), "--no-report",
            "--quiet"]
    script = f"import os, sys; os.umask(0o022); from shapebench.cli import main; sys.exit(main({args!r}))"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    run = tmp_path / "run"
    cell = next((run / "cells").iterdir())
    for path, mode in ((run / "run.json", 0o644), (run / "scores.parquet", 0o644),
                       (cell, 0o755), (cell / "cell.json", 0o644)):
        assert stat.S_IMODE(path.stat().st_mode) == mode, (path, oct(path.stat().st_mode))
