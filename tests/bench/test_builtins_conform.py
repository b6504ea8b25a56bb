"""Every registered built-in of all five kinds passes its kind's conformance suite
(scikit-learn's ``parametrize_with_checks``: named checks run over every component).

The names come from the registries, never from a list written here: a new built-in is
checked the day it is registered. Descriptors run in ``tests/descriptors/test_conformance.py``
(with the known failures of the baselines); the datasets that read files run where
``../shared/data`` (or ``SHAPEBENCH_DATA``) holds them.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from shapebench.kinds.conformance import check_component
from shapebench.kinds.table import KINDS

#: Built-ins whose suite takes over ~20 s on a shared 2-core machine.
SLOW = {("method", "rf"), ("method", "cn"), ("matcher", "spectral"), ("matcher", "fmap"),
        ("matcher", "zoomout"), ("matcher", "mutual_nn")}


def real_data_root() -> Path | None:
    """``$SHAPEBENCH_DATA`` or ``../shared/data`` beside the checkout, if it exists."""
    env = os.environ.get("SHAPEBENCH_DATA")
    for path in ([Path(env)] if env else []) + [Path(__file__).resolve().parents[2].parent
                                                 / "shared" / "data"]:
        if path.is_dir():
            return path
    return None


def _builtins(kind: str) -> list[str]:
    registry = KINDS[kind].registry
    return sorted(name for name, (_, origin) in registry.sources().items() if origin == "builtin")


def _cases():
    for kind in ("matcher", "metric", "method", "dataset"):
        for name in _builtins(kind):
            marks = [pytest.mark.slow] if (kind, name) in SLOW else []
            yield pytest.param(kind, name, marks=marks, id=f"{kind}-{name}")


def test_every_kind_has_builtins_here():
    assert {k for k in KINDS if k != "descriptor"} == {"matcher", "metric", "method", "dataset"}
    for kind in ("matcher", "metric", "method", "dataset"):
        assert _builtins(kind), kind


@pytest.mark.parametrize("kind, name", list(_cases()))
def test_builtin_passes_its_kinds_suite(kind, name):
    params = {}
    if kind == "dataset":
        from shapebench.datasets.registry import get_entry, locate_dataset

        entry = get_entry(name)
        root = real_data_root()
        if name == "synthetic":
            params = {"preset": "tiny"}
        elif entry.locate is not None:
            if root is None or not locate_dataset(name, root).found:
                pytest.skip(f"{name}: its files are not under the data root")
            params = {"root": str(root)}
    report = check_component(kind, name, params=params)
    assert report.passed, report.format_table()
    assert report.results and all(r.name for r in report.results)  # named checks
