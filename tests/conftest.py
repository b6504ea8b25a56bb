"""Shared fixtures: real-data location, an isolated cache, small synthetic meshes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

REPO = Path(__file__).resolve().parents[1]


def real_data_root() -> Path | None:
    """``$SHAPEBENCH_DATA`` or ``../shared/data`` beside the checkout, if it exists."""
    env = os.environ.get("SHAPEBENCH_DATA")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data")
    for path in candidates:
        if path.is_dir():
            return path
    return None


@pytest.fixture(scope="session")
def data_root() -> Path:
    root = real_data_root()
    if root is None:
        pytest.skip("real data not found (set SHAPEBENCH_DATA or provide ../shared/data)")
    return root


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Every test gets the session's private cache, never the user's."""
    cache = tmp_path_factory.getbasetemp() / "shapebench-cache"
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(cache))
    yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def pytest_configure(config):
    """In a pytest-xdist worker (the default run uses ``-n auto``): cap this process's
    BLAS/OpenMP/torch threads to its share of the cores, so that the workers side by side
    do not oversubscribe them (``shapebench.core.parallel.limit_threads``, the runner's own
    mechanism)."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if os.environ.get("PYTEST_XDIST_WORKER") and workers:
        from shapebench.core.parallel import available_cores, limit_threads

        limit_threads(max(1, available_cores() // max(1, int(workers))))


def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (the default run) is no workers when benchmarks are named on the command
    line: they are timed alone, with their ``-s`` output shown (pytest-benchmark does not
    run under xdist). ``None``: xdist's own count (the cores)."""
    if any("benchmarks" in str(arg) for arg in config.args):
        return 0
    return None


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run the tests marked slow (over ~20 s each; skipped by default)")


def pytest_collection_modifyitems(config, items):
    """Skip the tests marked ``slow`` unless ``--run-slow`` (or a ``-m`` naming slow) is given.

    Skipped, not deselected: a run of only slow tests reports them as skipped (exit 0)
    rather than "no tests collected" (exit 5).
    """
    if config.getoption("--run-slow") or "slow" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="slow (over ~20 s): run with --run-slow")
    for item in items:
        if item.get_closest_marker("slow") is not None:
            item.add_marker(skip)


def pytest_ignore_collect(collection_path, config):
    """Benchmarks (tests/benchmarks) run only when named explicitly on the command line."""
    try:  # the path inside the checkout (which may itself live under a "benchmarks" folder)
        parts = collection_path.relative_to(config.rootpath).parts
    except ValueError:
        parts = collection_path.parts
    if "benchmarks" in parts:
        named = any("benchmarks" in str(arg) for arg in config.args)
        return not named
    return None


def markdown_table(md: str, heading: str, index: bool = True) -> pd.DataFrame:
    """The first pipe table after the first occurrence of ``heading`` in ``md`` (cells as
    strings; indexed by its first column when ``index``)."""
    lines = []
    for line in md[md.index(heading):].splitlines()[1:]:
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    table = pd.DataFrame(rows[2:], columns=rows[0])
    return table.set_index(rows[0][0]) if index else table


@pytest.fixture
def md_table():
    """:func:`markdown_table`, for tests that read the report's Markdown."""
    return markdown_table


class KilledInTraining(Exception):
    """Stands for the process being killed in the middle of a fit (see ``kill_at_call``)."""


@pytest.fixture
def kill_at_call(monkeypatch):
    """``arm(module, name, n)``: ``module.name`` raises :class:`KilledInTraining` on its
    ``n``-th call (a fit killed mid-training); returns a function that restores it.
    ``arm.error`` is the exception class, for ``pytest.raises``."""
    def arm(module, name: str, n: int):
        real, calls = getattr(module, name), []

        def dying(*args, **kwargs):
            calls.append(1)
            if len(calls) == n:
                raise KilledInTraining
            return real(*args, **kwargs)

        monkeypatch.setattr(module, name, dying)
        return lambda: monkeypatch.setattr(module, name, real)

    arm.error = KilledInTraining
    return arm


@pytest.fixture
def tiny_config():
    """``make(**overrides) -> dict``: a run configuration of seconds (the tiny synthetic
    preset, one pair, 30 queries, xyz + nn, geodesic error by the heat method, no report)."""
    def make(**extra) -> dict:
        config = {"name": "tiny", "seed": 0, "max_queries": 30, "metrics": ["geodesic_error"],
                  "geodesic_method": "heat", "report": False,
                  "datasets": [{"name": "synthetic", "options": {"preset": "tiny"},
                                "n_pairs": 1}],
                  "descriptors": [{"name": "xyz"}], "matchers": [{"name": "nn"}]}
        config.update(extra)
        return config

    return make
