"""Benchmark configuration: a validated TOML file (or the same structure built in code).

A configuration names the matrix ``datasets x descriptors x matchers`` plus end-to-end
``methods`` (correspondence baselines that need no descriptor), the metrics, and how
pairs are chosen. Unknown keys are errors, reported with the file and the key path.

Example (``configs/quick.toml`` is the built-in quick matrix)::

    seed = 0
    metrics = ["cmc", "roc", "geodesic_error"]

    [[datasets]]
    name = "synthetic"
    options = { preset = "default" }
    pairs = "published"       # "published" | "all" | "sampled"
    n_pairs = 6

    [[descriptors]]
    name = "hks"
    label = "hks-paper"
    params = { recipe = "paper" }

    [[matchers]]
    name = "nn"

    [[methods]]
    name = "rf"
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """An invalid configuration (the message names the file and the key)."""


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
    fit_on: str | None = None  # label of another dataset to fit learned parts on (transfer)

    def __post_init__(self) -> None:
        self.label = self.label or self.name


@dataclass
class ComponentSpec:
    """A descriptor, matcher or method with parameters (several labels per name allowed)."""

    name: str
    label: str = ""
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.label = self.label or self.name


@dataclass
class BenchmarkConfig:
    datasets: list[DatasetSpec]
    descriptors: list[ComponentSpec] = field(default_factory=list)
    matchers: list[ComponentSpec] = field(default_factory=lambda: [ComponentSpec("nn")])
    methods: list[ComponentSpec] = field(default_factory=list)
    metrics: list[str] = field(default_factory=lambda: list(METRICS))
    metric_params: dict[str, Any] = field(default_factory=dict)
    plugins: list[str] = field(default_factory=list)
    seed: int = 0
    jobs: int = 1
    scheduler: str | None = None
    geodesic_method: str = "fmm"
    max_queries: int = 1000
    cell_timeout: float | None = None  # seconds a cell may run (issue 14; validated by issue 13)
    report: bool = True
    name: str = "benchmark"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


METRICS = ("cmc", "roc", "geodesic_error")
MATCHERS = ("nn", "spectral", "zoomout")
METHODS = ("rf", "cn")
PAIR_MODES = ("published", "all", "sampled")

_TOP_KEYS = {f for f in BenchmarkConfig.__dataclass_fields__}
_DATASET_KEYS = {f for f in DatasetSpec.__dataclass_fields__}
_COMPONENT_KEYS = {f for f in ComponentSpec.__dataclass_fields__}


def _check_keys(where: str, mapping: Mapping, allowed: set[str], source: str) -> None:
    unknown = sorted(set(mapping) - allowed)
    if unknown:
        raise ConfigError(f"{source}: unknown key(s) {unknown} in {where}; "
                          f"allowed: {sorted(allowed)}")


def _expect(value: Any, kind: type | tuple, where: str, source: str) -> Any:
    if not isinstance(value, kind):
        name = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise ConfigError(f"{source}: {where} must be {name}, got {type(value).__name__}")
    return value


def config_from_dict(data: Mapping[str, Any], source: str = "<config>") -> BenchmarkConfig:
    """Validate a plain mapping (as read from TOML) and build a :class:`BenchmarkConfig`."""
    data = copy.deepcopy(dict(data))
    _check_keys("the top level", data, _TOP_KEYS, source)
    if "datasets" not in data or not data["datasets"]:
        raise ConfigError(f"{source}: at least one [[datasets]] entry is required")

    datasets = []
    for i, entry in enumerate(_expect(data.pop("datasets"), list, "datasets", source)):
        where = f"datasets[{i}]"
        _expect(entry, dict, where, source)
        _check_keys(where, entry, _DATASET_KEYS, source)
        if "name" not in entry:
            raise ConfigError(f"{source}: {where} needs a name")
        spec = DatasetSpec(**entry)
        if spec.pairs not in PAIR_MODES:
            raise ConfigError(f"{source}: {where}.pairs must be one of {PAIR_MODES}, "
                              f"got {spec.pairs!r}")
        datasets.append(spec)
    labels = [d.label for d in datasets]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"{source}: dataset labels must be unique, got {labels}")
    for spec in datasets:
        if spec.fit_on is not None and spec.fit_on not in labels:
            raise ConfigError(f"{source}: dataset {spec.label!r} fit_on={spec.fit_on!r} "
                              f"names no dataset label ({labels})")

    def components(key: str, allowed_names: tuple[str, ...] | None) -> list[ComponentSpec]:
        out = []
        for i, entry in enumerate(_expect(data.pop(key, []), list, key, source)):
            where = f"{key}[{i}]"
            if isinstance(entry, str):
                entry = {"name": entry}
            _expect(entry, dict, where, source)
            _check_keys(where, entry, _COMPONENT_KEYS, source)
            if "name" not in entry:
                raise ConfigError(f"{source}: {where} needs a name")
            _expect(entry.get("params", {}), dict, f"{where}.params", source)
            if allowed_names is not None and entry["name"] not in allowed_names:
                raise ConfigError(f"{source}: {where}.name {entry['name']!r} is not one of "
                                  f"{allowed_names}")
            out.append(ComponentSpec(**entry))
        found = [c.label for c in out]
        if len(set(found)) != len(found):
            raise ConfigError(f"{source}: {key} labels must be unique, got {found}; give "
                              "several configurations of one component distinct labels")
        return out

    descriptors = components("descriptors", None)
    matchers = components("matchers", MATCHERS) if "matchers" in data else [ComponentSpec("nn")]
    methods = components("methods", METHODS)
    metrics = data.pop("metrics", list(METRICS))
    for metric in _expect(metrics, list, "metrics", source):
        if metric not in METRICS:
            raise ConfigError(f"{source}: unknown metric {metric!r}; choose from {METRICS}")
    if not descriptors and not methods:
        raise ConfigError(f"{source}: the matrix is empty: give [[descriptors]] or [[methods]]")
    config = BenchmarkConfig(datasets=datasets, descriptors=descriptors, matchers=matchers,
                             methods=methods, metrics=list(metrics), **data)
    if not isinstance(config.seed, int):
        raise ConfigError(f"{source}: seed must be an integer")
    if not isinstance(config.jobs, int) or config.jobs < 1:
        raise ConfigError(f"{source}: jobs must be a positive integer")
    return config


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
    path = Path(__file__).parent / "configs" / f"{name}.toml"
    if not path.is_file():
        available = sorted(p.stem for p in (Path(__file__).parent / "configs").glob("*.toml"))
        raise ConfigError(f"no built-in configuration {name!r}; available: {available}")
    return path
