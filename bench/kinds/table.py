"""The five component kinds and their registries, in one table.

- ``descriptor``: subclass ``shapebench.descriptors.base.Descriptor``; registry
  :mod:`shapebench.descriptors.registry`; entry points ``shapebench.descriptors``.
- ``matcher``: ``shapebench.matching.base.Matcher``; :mod:`shapebench.matching.registry`;
  ``shapebench.matchers``.
- ``metric``: ``shapebench.evaluation.metrics.Metric``; :mod:`shapebench.evaluation.metrics`;
  ``shapebench.metrics``.
- ``method``: ``shapebench.matching.base.Method``; :mod:`shapebench.evaluation.methods`;
  ``shapebench.methods``.
- ``dataset``: a loader function ``loader(root=None, **options) -> Dataset`` marked with
  ``@shapebench.datasets.registry.dataset_loader(name)``; :mod:`shapebench.datasets.registry`;
  ``shapebench.datasets``.

Every registry is a :class:`shapebench.core.plugins.PluginRegistry`. :func:`register_plugin`
takes a ``"module:attr"`` or ``"path/to/file.py:attr"`` target of any kind (the kind is
read from the base class) and registers it under its ``info.name``: what ``--plugin``
and a configuration's ``plugins`` do. The plan then records every non-built-in
component as a target, so ``--jobs N`` and Dask workers register it too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from shapebench.core.plugins import (
    PluginLoadError,
    PluginRegistry,
    did_you_mean,
    import_module,
    split_target,
)
from shapebench.datasets import registry as dataset_registry
from shapebench.descriptors.base import Descriptor
from shapebench.descriptors.registry import REGISTRY as DESCRIPTORS
from shapebench.evaluation.methods import REGISTRY as METHODS
from shapebench.evaluation.metrics import REGISTRY as METRICS
from shapebench.evaluation.metrics import Metric
from shapebench.matching.base import Matcher, Method
from shapebench.matching.registry import REGISTRY as MATCHERS


@dataclass(frozen=True)
class Kind:
    """One component kind, and everything the tool does per kind.

    Attributes
    ----------
    name, plural : str
        ``"matcher"`` / ``"matchers"`` (the plural is the configuration's section and a
        CLI spelling).
    base : type or None
        The class a plugin subclasses (``None`` for datasets: a marked loader function).
    registry : PluginRegistry
    suite : str
        ``"module:function"`` of its conformance suite, ``suite(target, params=, seed=,
        **options) -> ConformanceReport`` (imported on use).
    suite_options : tuple of str
        The suite's extra keyword options (``shapebench check`` flags).
    template : str
        The scaffold's module template (``templates/<template>``).
    attr_pattern : str
        The scaffolded attribute, ``{camel}`` the name in CamelCase, ``{name}`` as given.
    register : str or None
        ``"module:function"`` registering a target under its info name, where the kind's
        registry does not do it itself (datasets: with their loader options).
    resolve : str or None
        ``"module:function"`` raising the kind's did-you-mean error for an unknown name,
        where the registry's ``resolve`` does not (matcher chains, dataset targets).
    listing : tuple of str
        The ``info`` fields ``shapebench list`` shows for this kind.
    example : dict
        The configuration sections of the scaffold's ``example.toml`` that differ from
        :data:`EXAMPLE_SECTIONS` (``{name}``: the new plugin), so it runs beside built-ins.
    learned_template : str or None
        The scaffold's template for ``--learned`` (descriptors only).
    summary, learned_summary : str
        What the scaffold's template does (one line, for its pyproject and README).
    notes : str
        Where to start editing the scaffold (its README; ``$package`` is the package).
    entry_info : str or None
        ``"module:function"`` giving a registered name's ``info`` where registry entries
        carry none before import (datasets: the registry's own table).
    """

    name: str
    plural: str
    base: type | None
    registry: PluginRegistry
    suite: str
    template: str
    attr_pattern: str
    suite_options: tuple[str, ...] = ()
    register: str | None = None
    resolve: str | None = None
    listing: tuple[str, ...] = ()
    example: dict[str, tuple[str, ...]] = field(default_factory=dict)
    learned_template: str | None = None
    summary: str = ""
    learned_summary: str = ""
    notes: str = ""
    entry_info: str | None = None

    def example_sections(self, name: str) -> dict[str, list[str]]:
        """The sections of the scaffold's ``example.toml`` for a plugin called ``name``."""
        sections = {**EXAMPLE_SECTIONS, **self.example}
        return {section: [entry.format(name=name) for entry in entries]
                for section, entries in sections.items()}

    def attr_name(self, name: str) -> str:
        """The scaffolded attribute for a plugin called ``name`` (``MyDescDescriptor``,
        ``load_my_data``)."""
        camel = "".join(part[:1].upper() + part[1:] for part in name.split("_") if part)
        suffix = self.name.capitalize()
        if "{camel}" in self.attr_pattern and camel.endswith(suffix):
            return camel
        return self.attr_pattern.format(camel=camel, name=name)

    def check(self, target: Any, params: dict[str, Any] | None = None, seed: int = 0,
              **options: Any) -> Any:
        """Run the kind's conformance suite on ``target`` (a name, a target or a class)."""
        unknown = sorted(set(options) - set(self.suite_options))
        if unknown:
            raise TypeError(f"the {self.name} suite takes no option {', '.join(unknown)}")
        return _load(self.suite)(target, params=params, seed=seed, **options)

    def register_target(self, target: str) -> str:
        """Register ``target`` under its ``info.name``; return that name."""
        if self.register is not None:
            return _load(self.register)(target)
        return self.registry.register_plugin(target)

    def info_of(self, name: str, info: Any) -> Any:
        """``info`` (a registry entry's), else the kind's own record of ``name``'s."""
        if info is None and self.entry_info is not None:
            return _load(self.entry_info)(name)
        return info

    def check_name(self, name: str) -> None:
        """Raise the kind's error (did-you-mean) when ``name`` names none of its components."""
        if self.resolve is not None:
            _load(self.resolve)(name)
        else:
            self.registry.resolve(name)


def _load(target: str) -> Any:
    module, _, attr = target.partition(":")
    return getattr(import_module(module, target), attr)


#: The sections of every scaffold's ``example.toml`` (the tiny synthetic dataset, WKS,
#: nearest neighbours), before a kind's own :attr:`Kind.example`.
EXAMPLE_SECTIONS: dict[str, tuple[str, ...]] = {
    "metrics": ("geodesic_error",), "datasets": ("synthetic",), "descriptors": ("wks",),
    "matchers": ("nn",), "methods": ()}
_CONFORMANCE = "shapebench.kinds.conformance"
KINDS: dict[str, Kind] = {
    "descriptor": Kind(
        "descriptor", "descriptors", Descriptor, DESCRIPTORS,
        suite="shapebench.kinds.testing:check_descriptor",
        suite_options=("quick", "use_conformance_params"),
        template="descriptor.py.tmpl", learned_template="descriptor_learned.py.tmpl",
        attr_pattern="{camel}Descriptor", listing=("kind", "learned"),
        example={"descriptors": ("{name}", "hks")},
        summary="scale-normalised heat kernel signature (shapebench plugin template)",
        learned_summary="learned linear map of heat kernel features (shapebench plugin "
                        "template)",
        notes="Edit `$package/descriptor.py`: keep `__init__` to storing its keyword "
              "parameters, put the computation in `_compute(shape) -> (n_vertices, d)` and "
              "describe the descriptor in `info` (name, version, learned, invariances, "
              "requires, citation)."),
    "matcher": Kind(
        "matcher", "matchers", Matcher, MATCHERS,
        suite="shapebench.matching.conformance:check_matcher",
        template="matcher.py.tmpl", attr_pattern="{camel}Matcher",
        resolve="shapebench.matching.registry:resolve_matcher",
        listing=("needs", "refiner"), example={"matchers": ("nn", "{name}")},
        summary="standardised nearest neighbours in descriptor space (shapebench plugin "
                "template)",
        notes="Edit `$package/matcher.py`: `match(source, target, queries=None, seed=0)` "
              "returns a `Correspondence` from source to target vertices; `info.needs` says "
              "what the benchmark hands it (descriptors, spectra, geodesics)."),
    "metric": Kind(
        "metric", "metrics", Metric, METRICS, suite=f"{_CONFORMANCE}:check_metric",
        template="metric.py.tmpl", attr_pattern="{camel}Metric",
        listing=("cells", "columns"), example={"metrics": ("geodesic_error", "{name}")},
        summary="exact and near hits of a correspondence (shapebench plugin template)",
        notes="Edit `$package/metric.py`: `update(pair, correspondence)` accumulates one pair "
              "and returns its rows; `compute()` returns the cell's `scores` (and `curves`); "
              "`info.columns` are the columns of the report's ranked tables."),
    "method": Kind(
        "method", "methods", Method, METHODS, suite=f"{_CONFORMANCE}:check_method",
        template="method.py.tmpl", attr_pattern="{camel}Method",
        example={"methods": ("{name}",)},
        summary="principal-axes alignment and nearest neighbours (shapebench plugin template)",
        notes="Edit `$package/method.py`: `fit(shapes, template_to_vertex)` returns self, "
              "`match(source, target, queries)` the target vertex of every query."),
    "dataset": Kind(
        "dataset", "datasets", None, dataset_registry.REGISTRY,
        suite=f"{_CONFORMANCE}:check_dataset",
        template="dataset.py.tmpl", attr_pattern="load_{name}",
        register="shapebench.datasets.registry:register_plugin",
        resolve="shapebench.datasets.registry:get_entry",
        entry_info="shapebench.datasets.registry:dataset_info",
        example={"datasets": ("{name}",), "descriptors": ("wks", "xyz")},
        summary="jittered synthetic shapes with exact ground truth (shapebench plugin template)",
        notes="Edit `$package/dataset.py`: the loader returns a `Dataset` of `MeshRecord`s "
              "(shape and `template_to_vertex` ground truth), splits and test pairs."),
}


def get_kind(text: str) -> Kind:
    """The kind named ``text`` (singular or plural, any case); ``ValueError`` otherwise."""
    key = text.strip().lower()
    for kind in KINDS.values():
        if key in (kind.name, kind.plural):
            return kind
    names = [k.name for k in KINDS.values()]
    raise ValueError(f"unknown component kind {text!r}.{did_you_mean(key, names)} "
                     f"Kinds: {', '.join(names)}")


def kind_of(obj: Any) -> Kind:
    """The kind of a loaded plugin object, read from its base class.

    A dataset loader is a function marked with
    :func:`~shapebench.datasets.registry.dataset_loader` (its ``info`` is a
    :class:`~shapebench.core.plugins.DatasetInfo`).
    """
    for kind in KINDS.values():
        if kind.base is not None and isinstance(obj, type) and issubclass(obj, kind.base):
            return kind
    if dataset_registry.is_dataset_loader(obj) and hasattr(obj, "info"):
        return KINDS["dataset"]
    bases = ", ".join(f"{k.base.__module__}.{k.base.__qualname__}" for k in KINDS.values()
                      if k.base is not None)
    raise PluginLoadError(f"{obj!r} is no shapebench component: subclass one of {bases}, or "
                          "mark a dataset loader with @shapebench.datasets.registry."
                          "dataset_loader(name)")


def load_plugin(target: str) -> tuple[Kind, Any]:
    """Import a ``"module:attr"`` / ``"path.py:attr"`` target; ``(kind, object)``."""
    module, qualname = split_target(target)
    obj: Any = import_module(module, target)
    for part in qualname.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as exc:
            raise PluginLoadError(f"plugin {target!r}: {module!r} has no attribute "
                                  f"{qualname!r}") from exc
    return kind_of(obj), obj


def register_plugin(target: str) -> tuple[str, str]:
    """Register a plugin of any kind under its ``info.name``; ``(kind, name)``.

    Raises
    ------
    PluginLoadError
        The target cannot be imported, or is no component (the message says what to
        subclass); :class:`~shapebench.core.plugins.PluginMissingRequirementError` when it
        imports a package that is not installed.
    """
    kind, _ = load_plugin(target)
    return kind.name, kind.register_target(target)


def register_plugins(targets: list[str]) -> list[tuple[str, str]]:
    """:func:`register_plugin` for each target, in order."""
    return [register_plugin(target) for target in targets]


__all__ = ["KINDS", "Kind", "get_kind", "kind_of", "load_plugin", "register_plugin",
           "register_plugins"]
