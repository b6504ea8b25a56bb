"""Configuration validation: unknown keys and bad values are errors naming file and key."""

from __future__ import annotations

import pytest

from shapebench.evaluation.config import ConfigError, builtin_config_path, config_from_dict, load_config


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
    (minimal(matchers=[{"name": ""}]), "matchers[0].name must be a non-empty string"),
    ({"descriptors": ["hks"]}, "at least one [[datasets]] entry is required"),
    ({"datasets": [{"name": "synthetic"}]}, "the matrix is empty"),
    (minimal(descriptors=["hks", "hks"]), "labels must be unique"),
    ({"datasets": [{"name": "synthetic", "pairs": "some"}], "descriptors": ["hks"]},
     "pairs must be one of"),
    ({"datasets": [{"name": "tosca", "fit_on": "faust"}], "descriptors": ["hks"]},
     "fit_on='faust' names no dataset label"),
    (minimal(jobs=0), "jobs must be an integer >= 1, got 0"),
])
def test_invalid_configs_are_reported(data, message):
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source="my.toml")
    assert "my.toml" in str(info.value)
    assert message in str(info.value)


def test_matcher_names_are_resolved_by_the_registry_not_the_schema():
    """Any non-empty name passes the schema (plugins, chains); the registry judges it."""
    from shapebench.core.plugins import UnknownPluginError
    from shapebench.matching.registry import resolve_matcher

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


SHIPPED = sorted(p.stem for p in builtin_config_path("quick").parent.glob("*.toml"))


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_configs_validate(name):
    """Every committed configuration parses and names only known components and
    parameters (the learned ones' params included)."""
    from shapebench.run.plan import validate_config

    config = load_config(builtin_config_path(name))
    assert config.datasets and (config.descriptors or config.methods)
    validate_config(config)


def test_every_documented_config_is_shipped():
    assert {"quick", "paper", "faust_r", "learned_faust_r", "learned_faust_r_tcnn"} <= set(SHIPPED)


def test_unknown_builtin_config_lists_available():
    with pytest.raises(ConfigError, match="available: .*quick"):
        builtin_config_path("nope")


# -- issue 13, probe 4: every value checked at load time ------------------------------
def dataset(**extra):
    return minimal(datasets=[{"name": "synthetic", **extra}])


@pytest.mark.parametrize(("data", "message"), [
    (minimal(max_queries="many"), "max_queries must be an integer, got 'many'"),
    (dataset(n_pairs=-3), "datasets[0].n_pairs must be an integer >= 1, got -3"),
    (dataset(options=7), "datasets[0].options must be a table, got 7"),
    (minimal(metric_params=5), "metric_params must be a table, got 5"),
    (minimal(metric_params={"cmc_max_rnak": 5}), "unknown key(s) ['cmc_max_rnak'] in "
                                                 "metric_params"),
    (minimal(metric_params={"roc_negatives": 0.5}), "metric_params.roc_negatives must be an "
                                                    "integer, got 0.5"),
    (minimal(geodesic_method="teleport"), "geodesic_method must be one of ['fmm', 'heat', "
                                          "'dijkstra', 'exact'], got 'teleport'"),
    (minimal(seed=True), "seed must be an integer, got True"),
    (minimal(jobs=True), "jobs must be an integer, got True"),
    (minimal(report="no"), "report must be true or false, got 'no'"),
    (minimal(descriptors=[{"name": "hks", "label": 5}]), "descriptors[0].label must be a "
                                                         "non-empty string, got 5"),
    (minimal(plugins="x"), "plugins must be a list of strings, got 'x'"),
    (minimal(descriptors=[{"name": "hks", "params": []}]), "descriptors[0].params must be a "
                                                           "table"),
    (dataset(pairs="sampled"), "datasets[0].pairs = 'sampled' needs n_pairs"),
    (dataset(split=""), "datasets[0].split must be a non-empty string"),
    (minimal(cell_timeout=0), "cell_timeout must be a number > 0, got 0"),
    (minimal(cell_timeout=True), "cell_timeout must be a number, got True"),
    (minimal(seeds=[0, "1"]), "seeds must be a list of integers"),
    (minimal(seeds=[0, -1]), "seeds must be a list of integers >= 0"),
    (dataset(geodesic_method="teleport"), "datasets[0].geodesic_method must be one of"),
    (minimal(descriptors=[{"name": "hks", "weights": 3}]), "descriptors[0].weights must be a "
                                                           "non-empty string"),
    (minimal(matchers=[{"name": "nn", "weights": "w"}]), "unknown key(s) ['weights'] in "
                                                         "matchers[0]"),
    (minimal(datasets=["synthetic"]), "datasets[0] must be a table"),
])
def test_values_are_checked_at_load_time(data, message):
    """Probe 4: these loaded fine (or gave raw tracebacks) and failed only when a cell ran."""
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source="my.toml")
    assert str(info.value).startswith("my.toml: ")
    assert message in str(info.value)


def test_keys_other_issues_use_are_accepted():
    config = config_from_dict(minimal(
        cell_timeout=30, seeds=[0, 1, 2], datasets=[
            {"name": "synthetic", "geodesic_method": "heat", "pairs": "unordered"}],
        descriptors=[{"name": "hks", "weights": "w.npz"}],
        matchers=["nn", "spectral+zoomout", "my_plugin_matcher"],
        metric_params={"cmc_max_rank": 50, "roc_positive_radius": 0.05}))
    assert config.cell_timeout == 30.0 and isinstance(config.cell_timeout, float)
    assert config.seeds == [0, 1, 2]
    assert config.datasets[0].geodesic_method == "heat"
    assert config.descriptors[0].weights == "w.npz"
    assert [m.name for m in config.matchers] == ["nn", "spectral+zoomout", "my_plugin_matcher"]
    # a configuration survives its own round trip (execute_fit rebuilds it from to_dict)
    again = config_from_dict(config.to_dict())
    assert again == config


def test_one_param_grammar_for_every_command():
    """Probe 4: run --param x=False gave the truthy string 'False'; compute gave False."""
    from shapebench.cli import run as runner_cli
    from shapebench.descriptors import cli as descriptors_cli
    from shapebench.evaluation.config import parse_params

    assert descriptors_cli.parse_params is parse_params
    assert runner_cli.parse_params is parse_params
    assert parse_params(["a=false", "b=3", "c=0.5", "d=[1, 2]", "e=paper", 'f="x y"']) == {
        "a": False, "b": 3, "c": 0.5, "d": [1, 2], "e": "paper", "f": "x y"}
    for bad in ("x=False", "x=None", "x=NaN", "x=(1, 2)", "x=a b"):
        with pytest.raises(ConfigError, match=r"--param x: .* is not a TOML value"):
            parse_params([bad])


@pytest.mark.parametrize("mode", ["ordered", "ordered_with_self"])
def test_the_protocols_pair_rules_are_dataset_pair_modes(mode):
    """Dataset.pairs takes the protocols' pair rules; a config's ``pairs`` must too."""
    from shapebench.evaluation.pair import load_dataset_spec

    config = config_from_dict(minimal(datasets=[
        {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": mode}]))
    spec = config.datasets[0]
    assert spec.pairs == mode
    dataset = load_dataset_spec(spec)
    members = [record.name for record in dataset.split(spec.split)]
    pairs = dataset.pairs(split=spec.split, mode=spec.pairs)
    ordered = dataset.pairs(split=spec.split, mode="all")
    selves = {(a, a) for a in members}
    if mode == "ordered":
        assert pairs == ordered and not selves & set(pairs)
    else:
        assert set(pairs) == set(ordered) | selves and len(pairs) == len(ordered) + len(members)
    from shapebench.run.runner import make_plan

    assert make_plan(config).cells  # the plan pairs the entry by that rule
    with pytest.raises(ConfigError, match="ordered_with_self"):  # the choices are listed
        config_from_dict(minimal(datasets=[{"name": "synthetic", "pairs": "orderd"}]))


def test_a_descriptor_names_its_pipelines():
    """A descriptor's ``matchers`` picks its matchers among the configured ones; a label
    that is not configured is an error naming the file and the entry."""
    config = config_from_dict(minimal(descriptors=[{"name": "hks", "matchers": ["nn"]}, "wks"],
                                      matchers=["nn", "spectral"]))
    assert config.descriptors[0].matchers == ["nn"]
    assert config.descriptors[1].matchers is None
    with pytest.raises(ConfigError) as info:
        config_from_dict(minimal(descriptors=[{"name": "hks", "matchers": ["fmap"]}],
                                 matchers=["nn"]), source="my.toml")
    assert "my.toml: descriptors[0].matchers names ['fmap'], which are not configured " \
           "matchers (['nn'])" in str(info.value)
