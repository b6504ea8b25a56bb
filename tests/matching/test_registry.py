"""The matcher registry: names, chains, parameter routing, plugins, entry points, errors."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest

from shapebench.core import plugins
from shapebench.core.plugins import PluginLoadError, UnknownPluginError
from shapebench.matching import registry
from shapebench.matching.base import ChainedMatcher, Matcher
from shapebench.matching.matchers import FunctionalMap, NearestNeighbor, ZoomOut
from shapebench.matching.registry import make_matcher, resolve_matcher

PLUGIN = textwrap.dedent('''
    import numpy as np
    from shapebench.matching.base import Matcher, MatcherInfo
    from shapebench.matching.nn import Correspondence

    class Reversed(Matcher):
        """Matches vertex i to vertex n - 1 - i (a deliberately poor plugin)."""
        info = MatcherInfo(name="reversed_plugin", needs=())

        def __init__(self, offset: int = 0):
            self.offset = offset

        def match(self, source, target, queries=None, seed=0):
            n = source.n_vertices
            src = np.arange(n, dtype=np.int64)
            tgt = (n - 1 - src + self.offset) % target.n_vertices
            return Correspondence(src, tgt.astype(np.int64), np.zeros(n), self.info.name,
                                  self.get_params())
''')


@pytest.fixture
def plugin_file(tmp_path):
    path = tmp_path / "my_matchers.py"
    path.write_text(PLUGIN)
    yield path
    registry.unregister_matcher("reversed_plugin")


def test_builtins_listed_without_importing_them():
    names = registry.registered_names()
    assert {"nn", "mutual_nn", "spectral", "fmap", "zoomout"} <= set(names)
    entries = {e["name"]: e for e in registry.list_matchers()}
    assert entries["fmap"]["available"] and entries["fmap"]["info"] is None  # not loaded


def test_unknown_names_suggest_close_ones():
    with pytest.raises(UnknownPluginError, match="Did you mean 'spectral'"):
        make_matcher("spectrl")
    with pytest.raises(UnknownPluginError, match="bad matcher name"):
        make_matcher("nn+")


def test_chains_route_parameters_and_need_refiners():
    m = make_matcher("nn+zoomout", metric="cosine", k_end=60, **{"zoomout.step": 10})
    assert isinstance(m, ChainedMatcher)
    assert m.info.name == "nn+zoomout" and m.info.dense
    assert set(m.info.needs) == {"descriptors", "spectra"}
    assert m.get_params()["nn.metric"] == "cosine"
    assert m.get_params()["zoomout.k_end"] == 60 and m.get_params()["zoomout.step"] == 10
    with pytest.raises(ValueError, match="no step takes parameter 'bogus'"):
        make_matcher("nn+zoomout", bogus=1)
    with pytest.raises(ValueError, match="names no step"):
        make_matcher("nn+zoomout", **{"fmap.k": 3})
    with pytest.raises(ValueError, match="'nn' cannot follow another matcher"):
        resolve_matcher("zoomout+nn")
    assert [c.__name__ for c in resolve_matcher("fmap+zoomout")] == ["FunctionalMap", "ZoomOut"]


def test_contract_of_the_builtins():
    for cls in (NearestNeighbor, FunctionalMap, ZoomOut):
        m = cls()
        params = m.get_params()
        assert m.set_params(**params).get_params() == params
        with pytest.raises(ValueError, match="has no parameter"):
            m.set_params(nope=1)
    with pytest.raises(TypeError, match="valid parameters"):
        make_matcher("fmap", kk=3)


def test_plugin_by_file_target_and_ad_hoc_registration(plugin_file):
    target = f"{plugin_file}:Reversed"
    m = make_matcher(target, offset=1)
    assert m.info.name == "reversed_plugin" and m.get_params() == {"offset": 1}
    assert registry.register_plugin(target) == "reversed_plugin"
    assert "reversed_plugin" in registry.registered_names()
    chained = make_matcher("reversed_plugin+zoomout")
    assert chained.info.name == "reversed_plugin+zoomout"
    with pytest.raises(PluginLoadError, match="not a subclass"):
        make_matcher(f"{plugin_file}:np")


def test_entry_point_plugins(plugin_file, monkeypatch):
    import sys

    sys.path.insert(0, str(plugin_file.parent))
    monkeypatch.setattr(plugins, "entry_points", lambda group: [
        ("reversed_ep", "my_matchers:Reversed", "entry-point:my-dist")] if group == "shapebench.matchers"
        else [])
    try:
        entry = {e["name"]: e for e in registry.list_matchers(load=True)}["reversed_ep"]
        assert entry["origin"] == "entry-point:my-dist" and entry["available"]
        m = make_matcher("reversed_ep")
        assert isinstance(m, Matcher) and m.info.name == "reversed_plugin"
    finally:
        sys.path.remove(str(plugin_file.parent))
        sys.modules.pop("my_matchers", None)


def test_missing_requirement_is_named(monkeypatch):
    reg = plugins.PluginRegistry("matcher", "none", {"needy": "shapebench.matching.matchers:ZoomOut"},
                                 Matcher, {"needy": ("surely_not_installed_pkg",)})
    with pytest.raises(plugins.PluginMissingRequirementError,
                       match="pip install surely_not_installed_pkg"):
        reg.get_class("needy")
    assert not reg.describe("needy", "shapebench.matching.matchers:ZoomOut", "builtin").available


def test_nn_matches_only_the_queries():
    from shapebench.matching.base import MatchInput

    class _S:
        n_vertices = 5

    d = np.arange(10.0).reshape(5, 2)
    corr = make_matcher("nn").match(MatchInput(_S(), d), MatchInput(_S(), d), queries=np.array([3, 1]))
    np.testing.assert_array_equal(corr.source, [3, 1])
    np.testing.assert_array_equal(corr.target, [3, 1])
