"""One table of kinds (issue 34): each kind's base class, registry, conformance suite,
scaffold template and configuration section live in ``shapebench.kinds.table.KINDS``, and
the modules that do something per kind read it instead of branching on the kind's name."""

from __future__ import annotations

import ast
import tomllib
from importlib import resources
from pathlib import Path

import pytest

from shapebench.evaluation.config import SECTION_KEYS, TOP_KEYS
from shapebench.kinds.table import KINDS, get_kind

ROOT = Path(__file__).resolve().parents[2]
KIND_NAMES = set(KINDS)


@pytest.mark.parametrize("name", sorted(KINDS))
def test_every_entry_of_the_table_resolves(name):
    kind = KINDS[name]
    assert kind.name == name and get_kind(kind.plural) is kind
    module, _, attr = kind.suite.partition(":")
    assert callable(getattr(__import__(module, fromlist=[attr]), attr))
    for target in (kind.register, kind.resolve, kind.entry_info):
        if target is not None:
            module, _, attr = target.partition(":")
            assert callable(getattr(__import__(module, fromlist=[attr]), attr)), target
    templates = resources.files("shapebench") / "templates"
    for template in (kind.template, kind.learned_template):
        if template is not None:
            assert (templates / template).is_file(), template
    assert kind.summary and kind.notes
    # the configuration section is the plural, or the top-level list of metric names
    assert kind.plural in SECTION_KEYS or kind.plural in TOP_KEYS
    for field in kind.listing:  # what `shapebench list` shows exists on the kind's infos
        entry = kind.registry.entries(load=True)[0]
        info = kind.info_of(entry.name, entry.info)
        assert hasattr(info, field), (name, field)


@pytest.mark.parametrize("name", sorted(KINDS))
def test_the_example_config_of_every_kind_is_a_valid_config(name, tmp_path):
    from shapebench.evaluation.config import load_config
    from shapebench.kinds.scaffold import example_config

    text = example_config(name, f"my_{name}")
    path = tmp_path / "example.toml"
    path.write_text(text)
    data = tomllib.loads(text)
    sections = {s: [e["name"] for e in data.get(s, [])] for s in ("datasets", "descriptors",
                                                                  "matchers", "methods")}
    sections["metrics"] = data.get("metrics", ["geodesic_error"])
    assert f"my_{name}" in sections[KINDS[name].plural]  # the plugin is in its own section
    with pytest.raises(Exception, match=f"my_{name}"):  # unregistered here: named in the error
        from shapebench.run.plan import validate_config

        validate_config(load_config(path))


def test_suite_options_reach_only_the_suites_that_take_them():
    with pytest.raises(TypeError, match="no option quick"):
        KINDS["metric"].check("pck", quick=True)


def test_a_kind_added_to_the_table_is_scaffolded_checked_and_listed(tmp_path, monkeypatch):
    """A sixth kind is one table row: the scaffold, the suite and ``shapebench list`` use it
    with no other change."""
    from dataclasses import replace

    import shapebench.kinds.table as table
    from shapebench.cli.components import component_rows
    from shapebench.kinds.scaffold import scaffold_component

    calls = []

    def fake_suite(target, params=None, seed=0):
        calls.append(target)
        return "report"

    import sys
    import types

    module = types.ModuleType("sb_fake_suite")
    module.suite = fake_suite
    monkeypatch.setitem(sys.modules, "sb_fake_suite", module)
    extra = replace(KINDS["metric"], name="scorer", plural="scorers",
                    suite="sb_fake_suite:suite", attr_pattern="{camel}Scorer",
                    example={"metrics": ("geodesic_error",)})
    monkeypatch.setitem(table.KINDS, "scorer", extra)
    assert get_kind("scorers").check("x") == "report" and calls == ["x"]
    root = scaffold_component("scorer", "my_scorer", tmp_path)
    assert "class MyScorer(" in (root / "my_scorer_pkg" / "scorer.py").read_text()
    assert {row["name"] for row in component_rows("scorer")} >= {"geodesic_error"}


#: Modules that act per component kind: they read the table, never a kind's name.
KIND_MODULES = sorted(p for folder in ("bench/kinds", "bench/cli")
                      for p in (ROOT / folder).glob("*.py") if p.name != "table.py")


def _kind_name_comparisons(path: Path) -> list[str]:
    """``x == "matcher"``-style comparisons (and ``in`` / dict keys) against a kind's name
    (a metric's ``info.cells``, the kind of *cell* it scores, is another thing)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Compare) and not (isinstance(node.left, ast.Attribute)
                                                  and node.left.attr == "cells"):
            for comparator in node.comparators:
                values = [comparator] if not isinstance(comparator, (ast.Tuple, ast.List, ast.Set)) \
                    else comparator.elts
                for value in values:
                    if isinstance(value, ast.Constant) and value.value in KIND_NAMES:
                        found.append(f"{path.name}:{node.lineno} compares with {value.value!r}")
        if isinstance(node, ast.Dict) and len(node.keys) >= 3 and all(
                isinstance(k, ast.Constant) and k.value in KIND_NAMES for k in node.keys):
            found.append(f"{path.name}:{node.lineno} a dict keyed by kind")
    return sorted(found)


def test_the_dispatch_finder_sees_a_branch_on_a_kind(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text('def f(kind):\n    if kind == "matcher":\n        return 1\n'
                      'X = {"descriptor": 1, "metric": 2, "method": 3}\n')
    assert _kind_name_comparisons(sample) == ["sample.py:2 compares with 'matcher'",
                                              "sample.py:4 a dict keyed by kind"]
    sample.write_text('def f(cls):\n    return cls.info.cells == "descriptor"\n')
    assert _kind_name_comparisons(sample) == []


def test_no_per_kind_dispatch_outside_the_table():
    assert KIND_MODULES
    found = [hit for path in KIND_MODULES for hit in _kind_name_comparisons(path)]
    assert found == []
