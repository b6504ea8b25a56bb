"""Benchmark configuration: a validated TOML file (or the same structure built in code).

A configuration names the matrix ``datasets x descriptors x matchers`` plus end-to-end
``methods`` (correspondence baselines that need no descriptor), the metrics, and how
pairs are chosen. Every key is checked when the file is loaded, against one declarative
table per section (:data:`TOP_KEYS`, :data:`DATASET_KEYS`, :data:`SECTION_KEYS`,
:attr:`shapebench.evaluation.metrics.Metric.param_schema`): its type (booleans are not
numbers), range and choices;
unknown keys are errors. Each message names the file and the key path. Adding a key is
one line in its table (and a field of the dataclass).

Example (``configs/quick.toml`` is the built-in quick matrix)::

    seed = 0
    metrics = ["cmc", "roc", "geodesic_error"]

    [[datasets]]
    name = "synthetic"
    options = { preset = "default" }
    pairs = "published"       # "published" | "all" | "sampled" | "unordered" | "ordered" | ...
                              # "ordered_with_self" (the protocols' pair rules)
    n_pairs = 6

    [[descriptors]]
    name = "hks"
    label = "hks-paper"
    params = { recipe = "paper" }
    matchers = ["nn"]         # optional: the matchers this descriptor is matched with
                              # (a pipeline; by default every configured matcher)

    [[matchers]]
    name = "nn"

    [[methods]]
    name = "rf"
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from shapebench.core.schema import ConfigError, Key, check_table, check_value
from shapebench.evaluation.metrics import DEFAULT_METRICS, metric_param_schema
from shapebench.evaluation.protocols import GIVEN_PAIRS, protocol_names
from shapebench.geometry.geodesics import GEODESIC_METHODS

__all__ = ["ConfigError", "Key", "check_table", "check_value", "BenchmarkConfig", "DatasetSpec",
           "ComponentSpec", "config_from_dict", "load_config", "parse_params", "parse_param_value",
           "builtin_config_path"]


@dataclass
class DatasetSpec:
    name: str
    label: str = ""
    root: str | None = None
    options: dict[str, Any] = field(default_factory=dict)
    split: str = "test"
    train_split: str = "train"
    val_split: str = "val"
    pairs: str = "published"
    n_pairs: int | None = None
    #: With ``pairs = "given"``: the pairs themselves, ``[[source, target], ...]``
    #: (``shapebench score --pairs given``: the pairs of the map files).
    pair_list: list[list[str]] | None = None
    fit_on: str | None = None  # label of another dataset to fit learned parts on (transfer)
    geodesic_method: str | None = None  # overrides the configuration's for this dataset
    #: Labels of the configured matchers run on this dataset (``None``: all of them). It
    #: only selects cells, never changes one, so it is not part of any cell id.
    matchers: list[str] | None = None
    #: An entry whose loader or data is missing is absent, not an error
    #: (:mod:`shapebench.run.availability`); not part of any cell id.
    optional: bool = False

    def __post_init__(self) -> None:
        self.label = self.label or self.name

    #: What choosing and scoring evaluation pairs reads; a fit never does.
    EVALUATION_KEYS = ("label", "split", "pairs", "n_pairs", "geodesic_method", "fit_on")

    def evaluation_pairs(self, dataset: Any, seed: int) -> list[tuple[str, str]]:
        """The entry's evaluation pairs: ``pair_list`` for ``pairs = "given"``, else the
        dataset's pair rule ``pairs`` on ``split`` (``n_pairs`` of them, drawn with
        ``seed``)."""
        if self.pairs == "given":
            if not self.pair_list:
                raise ConfigError(f"dataset {self.label!r}: pairs = 'given' needs pair_list")
            names = set(dataset.names)
            out = [(str(a), str(b)) for a, b in self.pair_list]
            unknown = [p for p in out if not set(p) <= names]
            if unknown:
                raise ConfigError(f"dataset {self.label!r}: pair_list names shapes it does not "
                                  f"have, e.g. {unknown[0]}")
            return out
        return dataset.pairs(split=self.split, mode=self.pairs, n=self.n_pairs, seed=seed)

    def training_data(self) -> dict[str, Any]:
        """What a fit on this dataset reads: the loader (name, root, options) and splits.

        Evaluation options (:attr:`EVALUATION_KEYS`: pairs, ``n_pairs``, the evaluated
        split, the geodesic solver) are left out, so changing them leaves fits valid.
        """
        return {"name": self.name, "root": self.root, "options": dict(self.options),
                "train_split": self.train_split, "val_split": self.val_split}

    def evaluation(self) -> dict[str, Any]:
        """The evaluation options (:attr:`EVALUATION_KEYS`)."""
        return {key: getattr(self, key) for key in self.EVALUATION_KEYS}


@dataclass
class ComponentSpec:
    """A descriptor, matcher or method with parameters (several labels per name allowed)."""

    name: str
    label: str = ""
    params: dict[str, Any] = field(default_factory=dict)
    weights: str | None = None  # descriptors only: a weights file for a learned descriptor
    #: Descriptors only: the labels of the configured matchers this descriptor is matched
    #: with (``None``: all of them), so that a config names pipelines rather than the whole
    #: ``descriptors x matchers`` product. Like a dataset's ``matchers`` it only selects
    #: cells, never changes one, so it is not part of any cell id.
    matchers: list[str] | None = None

    def __post_init__(self) -> None:
        self.label = self.label or self.name


@dataclass
class BenchmarkConfig:
    datasets: list[DatasetSpec]
    descriptors: list[ComponentSpec] = field(default_factory=list)
    matchers: list[ComponentSpec] = field(default_factory=lambda: [ComponentSpec("nn")])
    methods: list[ComponentSpec] = field(default_factory=list)
    metrics: list[str] = field(default_factory=lambda: list(DEFAULT_METRICS))
    metric_params: dict[str, Any] = field(default_factory=dict)
    plugins: list[str] = field(default_factory=list)
    seed: int = 0
    seeds: list[int] | None = None
    jobs: int = 1
    scheduler: str | None = None
    geodesic_method: str = "fmm"
    max_queries: int = 1000
    cell_timeout: float | None = None  # seconds a cell may run (issue 14; validated by issue 13)
    report: bool = True
    name: str = "benchmark"
    #: Named protocols the match and method cells are scored under (shapebench.evaluation.protocols)
    protocols: list[str] = field(default_factory=lambda: ["shapebench"])
    export_maps: bool = False  # write every pair's point map (RUN_DIR/maps/<cell_id>/)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def dataset(self, label: str) -> DatasetSpec:
        """The dataset entry with this label (``KeyError`` naming the labels if none)."""
        return self.component("datasets", label)

    def component(self, section: str, label: str):
        """The entry of ``section`` (``datasets``, ``descriptors``, ``matchers``, ``methods``)
        with this label."""
        for item in getattr(self, section):
            if item.label == label:
                return item
        raise KeyError(f"no {section} entry labelled {label!r} (labels: "
                       f"{[item.label for item in getattr(self, section)]})")

    def fit_source(self, dataset: DatasetSpec) -> DatasetSpec:
        """The dataset whose training split fits learned parts for ``dataset`` (``fit_on``)."""
        return self.dataset(dataset.fit_on) if dataset.fit_on else dataset


#: Dataset.pairs modes; "ordered" and "ordered_with_self" are the protocols' pair rules
PAIR_MODES = ("published", "all", "sampled", "unordered", "ordered", "ordered_with_self",
              "given")


# -- the schema: one table per section, one line per key --------------------------------
TOP_KEYS: dict[str, Key] = {
    "datasets": Key("list[table]"), "descriptors": Key("list[table]"),
    "matchers": Key("list[table]"), "methods": Key("list[table]"),
    "metrics": Key("list[str]"),  # names resolved at plan time by the metric registry
    "metric_params": Key("table"),
    "plugins": Key("list[str]"),
    "seed": Key("int", low=0),
    "seeds": Key("list[int]", low=0, none=True),
    "jobs": Key("int", low=1),
    "scheduler": Key("str", none=True),
    "geodesic_method": Key("str", choices=GEODESIC_METHODS),
    "max_queries": Key("int", low=1),
    "report": Key("bool"),
    "name": Key("str"),
    "cell_timeout": Key("float", above=0, none=True),
    "protocols": Key("list[str]", choices=(*protocol_names(), *(
        f"{n}{GIVEN_PAIRS}" for n in protocol_names() if n != "shapebench"))),
    "export_maps": Key("bool"),
}
DATASET_KEYS: dict[str, Key] = {
    "name": Key("str"), "label": Key("str"), "root": Key("str", none=True),
    "options": Key("table"),
    "split": Key("str"), "train_split": Key("str"), "val_split": Key("str"),
    "pairs": Key("str", choices=PAIR_MODES),
    "n_pairs": Key("int", low=1, none=True),
    "pair_list": Key("list[pair]", none=True),
    "fit_on": Key("str", none=True),
    "geodesic_method": Key("str", choices=GEODESIC_METHODS, none=True),
    "matchers": Key("list[str]", none=True),
    "optional": Key("bool"),
}
COMPONENT_KEYS: dict[str, Key] = {"name": Key("str"), "label": Key("str"),
                                  "params": Key("table")}
SECTION_KEYS: dict[str, dict[str, Key]] = {
    "descriptors": {**COMPONENT_KEYS, "weights": Key("str", none=True),
                    "matchers": Key("list[str]", none=True)},
    "matchers": COMPONENT_KEYS,  # names resolved later by the matcher registry ("a+b" chains)
    "methods": COMPONENT_KEYS,  # names resolved at plan time by the method registry
}


def config_from_dict(data: Mapping[str, Any], source: str = "<config>") -> BenchmarkConfig:
    """Validate a plain mapping (as read from TOML) and build a :class:`BenchmarkConfig`.

    Every key is checked against :data:`TOP_KEYS`, :data:`DATASET_KEYS`,
    :data:`SECTION_KEYS` and the metrics' ``param_schema`` (type, range, choices; unknown keys
    refused); each message names ``source`` and the key path.
    """
    data = check_table(copy.deepcopy(dict(data)), TOP_KEYS, "the top level", source)
    if "protocols" in data:
        if not data["protocols"]:
            raise ConfigError(f"{source}: protocols must name at least one protocol "
                              f"({', '.join(protocol_names())})")
        data["protocols"] = list(dict.fromkeys(data["protocols"]))
    if not data.get("datasets"):
        raise ConfigError(f"{source}: at least one [[datasets]] entry is required")

    datasets = []
    for i, entry in enumerate(data.pop("datasets")):
        where = f"datasets[{i}]"
        spec = DatasetSpec(**check_table(entry, DATASET_KEYS, where, source, ("name",)))
        if spec.pairs == "sampled" and spec.n_pairs is None:
            raise ConfigError(f"{source}: {where}.pairs = 'sampled' needs n_pairs")
        datasets.append(spec)
    labels = [d.label for d in datasets]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{source}: dataset labels must be unique, got {labels}")
    for spec in datasets:
        if spec.fit_on is not None and spec.fit_on not in labels:
            raise ConfigError(f"{source}: dataset {spec.label!r} fit_on={spec.fit_on!r} "
                              f"names no dataset label ({labels})")

    def components(key: str) -> list[ComponentSpec]:
        out = []
        for i, entry in enumerate(data.pop(key, [])):
            entry = {"name": entry} if isinstance(entry, str) else entry
            if isinstance(entry, Mapping):  # to_dict() writes weights=None, matchers=None for
                # every section
                entry = {k: v for k, v in entry.items()
                         if v is not None or k in SECTION_KEYS[key]}
            out.append(ComponentSpec(**check_table(entry, SECTION_KEYS[key], f"{key}[{i}]",
                                                   source, ("name",))))
        found = [c.label for c in out]
        if len(set(found)) != len(found):
            raise ConfigError(f"{source}: {key} labels must be unique, got {found}; give "
                              "several configurations of one component distinct labels")
        return out

    descriptors = components("descriptors")
    matchers = components("matchers") if "matchers" in data else [ComponentSpec("nn")]
    methods = components("methods")
    matcher_labels = [m.label for m in matchers]
    for section, specs in (("datasets", datasets), ("descriptors", descriptors)):
        for i, spec in enumerate(specs):
            unknown = [m for m in spec.matchers or [] if m not in matcher_labels]
            if unknown:
                raise ConfigError(f"{source}: {section}[{i}].matchers names {unknown}, which "
                                  f"are not configured matchers ({matcher_labels})")
    if not descriptors and not methods:
        raise ConfigError(f"{source}: the matrix is empty: give [[descriptors]] or [[methods]]")
    metric_params = data.get("metric_params", {})
    if not isinstance(metric_params, Mapping):
        raise ConfigError(f"{source}: metric_params must be a table, got "
                          f"{type(metric_params).__name__}")
    # "<metric>.<param>" keys belong to one (plugin) metric: checked at plan time
    scoped = {k: v for k, v in metric_params.items() if "." in str(k)}
    # the other keys are typed by the configured metrics' own param_schema
    schema = metric_param_schema(data.get("metrics") or list(DEFAULT_METRICS))
    data["metric_params"] = {**check_table({k: v for k, v in metric_params.items() if k not in scoped},
                                           schema, "metric_params", source), **scoped}
    return BenchmarkConfig(datasets=datasets, descriptors=descriptors, matchers=matchers,
                           methods=methods, **data)


# -- one --param grammar for every command ----------------------------------------------
_BARE_WORD = re.compile(r"[A-Za-z_][\w.\-/:]*")
_LOOKALIKES = {"true", "false", "none", "null", "nan", "inf"}


def parse_param_value(text: str, what: str = "--param") -> Any:
    """A ``--param`` value as a TOML value: ``100``, ``0.5``, ``true``, ``[1, 2]``, ``"x"``.

    A bare word (``paper``, ``sun2009``) is taken as a string for convenience, except
    words that look like another language's literal (``False``, ``None``, ``NaN``), which
    are refused so that ``x=False`` never becomes the truthy string ``'False'``.
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        pass
    word = text.strip()
    if _BARE_WORD.fullmatch(word) and word.lower() not in _LOOKALIKES:
        return word
    raise ConfigError(f"{what}: {text!r} is not a TOML value (write true/false in lower "
                      "case, lists as [1, 2], strings with spaces in quotes)")


def parse_params(items: Sequence[str] | None) -> dict[str, Any]:
    """``["k=100", "recipe=sun2009", "flag=true"]`` -> ``{"k": 100, "recipe": "sun2009", ...}``.

    The one ``--param NAME=VALUE`` grammar of every command (values: :func:`parse_param_value`).
    """
    params: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param expects NAME=VALUE, got {item!r}")
        params[key.strip()] = parse_param_value(text, f"--param {key.strip()}")
    return params


def load_config(path: str | Path) -> BenchmarkConfig:
    """Read and validate a TOML configuration file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: configuration file not found")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML ({exc})") from exc
    return config_from_dict(data, source=str(path))


def builtin_config_path(name: str) -> Path:
    """Path of a configuration shipped with the package (``quick``, ``paper``, ...)."""
    path = Path(__file__).parents[1] / "configs" / f"{name}.toml"
    if not path.is_file():
        available = sorted(p.stem for p in (Path(__file__).parents[1] / "configs").glob("*.toml"))
        raise ConfigError(f"no built-in configuration {name!r}; available: {available}")
    return path
