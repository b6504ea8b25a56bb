"""``builtins.toml``: the one table of every plugin kind's built-in components.

Checks: each kind's registry lists exactly its section, in order; every target imports
and is a class of its kind's base; the file ships with the package (pyproject's
package-data); an unknown kind names the sections.
"""

from __future__ import annotations

import tomllib
from fnmatch import fnmatch
from pathlib import Path

import pytest

from shapebench.core.plugins import builtin_targets, import_module, split_target
from shapebench.descriptors import registry as descriptors
from shapebench.descriptors.base import Descriptor
from shapebench.evaluation import methods, metrics
from shapebench.matching import registry as matchers
from shapebench.matching.base import Matcher, Method

ROOT = Path(__file__).resolve().parents[2]
KINDS = {"descriptor": (descriptors.BUILTINS, Descriptor), "matcher": (matchers.BUILTINS, Matcher),
         "metric": (metrics.BUILTINS, metrics.Metric), "method": (methods.BUILTINS, Method)}


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_each_registry_is_its_section_of_the_table(kind):
    table = tomllib.loads((ROOT / "bench" / "builtins.toml").read_text())
    builtins, base = KINDS[kind]
    assert list(builtins.items()) == list(table[kind].items()) == list(builtin_targets(kind).items())
    for name, target in builtins.items():
        module, attr = split_target(target)
        cls = getattr(import_module(module, name), attr)
        assert isinstance(cls, type) and issubclass(cls, base), (kind, name, cls)


def test_default_metrics_follow_the_table_order():
    assert metrics.DEFAULT_METRICS == tuple(builtin_targets("metric"))[:3]


def test_the_table_ships_with_the_package():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = project["tool"]["setuptools"]["package-data"]["shapebench"]
    assert any(fnmatch("builtins.toml", g) for g in globs)


def test_an_unknown_kind_names_the_sections():
    with pytest.raises(KeyError, match=r"no \[widget\] section \(sections: descriptor, matcher"):
        builtin_targets("widget")
