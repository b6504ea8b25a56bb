"""Configuration validation: unknown keys and bad values are errors naming file and key."""

from __future__ import annotations

import pytest

from shapebench.config import ConfigError, builtin_config_path, config_from_dict, load_config


def minimal(**extra):
    data = {"datasets": [{"name": "synthetic"}], "descriptors": [{"name": "hks"}]}
    data.update(extra)
    return data


def test_minimal_config_defaults():
    config = config_from_dict(minimal())
    assert config.datasets[0].label == "synthetic"
    assert [m.name for m in config.matchers] == ["nn"]
    assert config.metrics == ["cmc", "roc", "geodesic_error"]
    assert config.seed == 0


@pytest.mark.parametrize("data, message", [
    (minimal(colour="red"), "unknown key(s) ['colour'] in the top level"),
    ({"datasets": [{"name": "synthetic", "splitt": "test"}], "descriptors": ["hks"]},
     "unknown key(s) ['splitt'] in datasets[0]"),
    (minimal(descriptors=[{"name": "hks", "parms": {}}]), "unknown key(s) ['parms'] in descriptors[0]"),
    (minimal(matchers=[{"name": " "}]), "matchers[0] needs a name"),
    (minimal(metrics=["f1"]), "unknown metric 'f1'"),
    ({"descriptors": ["hks"]}, "at least one [[datasets]] entry is required"),
    ({"datasets": [{"name": "synthetic"}]}, "the matrix is empty"),
    (minimal(descriptors=["hks", "hks"]), "labels must be unique"),
    ({"datasets": [{"name": "synthetic", "pairs": "some"}], "descriptors": ["hks"]},
     "pairs must be one of"),
    ({"datasets": [{"name": "tosca", "fit_on": "faust"}], "descriptors": ["hks"]},
     "fit_on='faust' names no dataset label"),
    (minimal(jobs=0), "jobs must be a positive integer"),
])
def test_invalid_configs_are_reported(data, message):
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source="my.toml")
    assert "my.toml" in str(info.value)
    assert message in str(info.value)


def test_matcher_names_are_resolved_by_the_registry_not_the_schema():
    """Any non-empty name passes the schema (plugins, chains); the registry judges it."""
    from shapebench.matching.registry import resolve_matcher
    from shapebench.plugins import UnknownPluginError

    config = config_from_dict(minimal(matchers=["spectral+zoomout", "my_pkg.m:MyMatcher"]))
    assert [m.name for m in config.matchers] == ["spectral+zoomout", "my_pkg.m:MyMatcher"]
    with pytest.raises(UnknownPluginError, match="Did you mean 'zoomout'"):
        resolve_matcher("nn+zoomot")


def test_several_configurations_of_one_descriptor():
    config = config_from_dict(minimal(descriptors=[
        {"name": "hks", "label": "hks-paper", "params": {"recipe": "paper"}},
        {"name": "hks", "label": "hks-sun", "params": {"recipe": "sun"}}]))
    assert [d.label for d in config.descriptors] == ["hks-paper", "hks-sun"]


def test_toml_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = [\n")
    with pytest.raises(ConfigError, match="bad.toml: invalid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="missing.toml: configuration file not found"):
        load_config(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", ["quick", "paper", "faust_r"])
def test_shipped_configs_validate(name):
    config = load_config(builtin_config_path(name))
    assert config.datasets and (config.descriptors or config.methods)


def test_unknown_builtin_config_lists_available():
    with pytest.raises(ConfigError, match="available: .*quick"):
        builtin_config_path("nope")
