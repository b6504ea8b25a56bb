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

from dataclasses import dataclass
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
    """One component kind: its name, plural (config section, CLI), base and registry."""

    name: str
    plural: str
    base: type | None
    registry: PluginRegistry


KINDS: dict[str, Kind] = {
    "descriptor": Kind("descriptor", "descriptors", Descriptor, DESCRIPTORS),
    "matcher": Kind("matcher", "matchers", Matcher, MATCHERS),
    "metric": Kind("metric", "metrics", Metric, METRICS),
    "method": Kind("method", "methods", Method, METHODS),
    "dataset": Kind("dataset", "datasets", None, dataset_registry.REGISTRY),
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
    if kind.name == "dataset":
        return kind.name, dataset_registry.register_plugin(target)
    return kind.name, kind.registry.register_plugin(target)


def register_plugins(targets: list[str]) -> list[tuple[str, str]]:
    """:func:`register_plugin` for each target, in order."""
    return [register_plugin(target) for target in targets]


__all__ = ["KINDS", "Kind", "get_kind", "kind_of", "load_plugin", "register_plugin",
           "register_plugins"]
