"""End-to-end correspondence methods by name (the paper's ``rf`` and ``cn`` baselines, plugins).

A method needs no descriptor: it is fitted on a dataset's training split and maps query
vertices of a source shape to a target shape. It follows scikit-learn's estimator
contract (:class:`Method`). Names resolve through a :class:`shapebench.plugins.PluginRegistry`:
ad hoc registrations, :data:`BUILTINS`, then entry points of the group
``shapebench.methods``::

    [project.entry-points."shapebench.methods"]
    my_method = "my_pkg.method:MyMethod"
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from shapebench.plugins import Parametrized, PluginRegistry, UnknownPluginError

ENTRY_POINT_GROUP = "shapebench.methods"

#: Built-in methods: name -> "module:Class" (imported on first use).
BUILTINS: dict[str, str] = {
    "rf": "shapebench.matching.template_classifiers:RandomForestMatcher",
    "cn": "shapebench.matching.template_classifiers:ClassifierNetworkMatcher",
    "maps": "shapebench.map_files:MapFiles",  # another codebase's maps, read from files
}


@dataclass(frozen=True)
class MethodInfo:
    """Name, one-line summary, reference and version of a method (the version enters cell ids)."""

    name: str
    summary: str = ""
    reference: str = ""
    version: str = "1"


class Method(Parametrized):
    """An end-to-end correspondence method on scikit-learn's estimator contract.

    ``__init__`` only stores its keyword parameters (one of them may be ``seed``, which
    the benchmark sets to the run's seed unless the configuration gives one); :meth:`fit`
    returns ``self`` and leaves fitted state in attributes ending in ``_``.
    """

    info: MethodInfo

    def fit(self, shapes: Sequence[Any], correspondences: Sequence[np.ndarray]) -> Method:
        """Fit on training shapes and their ``template_to_vertex`` ground truth ``(n_template,)``."""
        raise NotImplementedError

    def match(self, source: Any, target: Any, queries: np.ndarray) -> np.ndarray:
        """Target vertex ``(n_queries,) int64`` of each query vertex of ``source`` (``-1``: none)."""
        raise NotImplementedError


REGISTRY = PluginRegistry("method", ENTRY_POINT_GROUP, BUILTINS, Method)
UnknownMethodError = UnknownPluginError


def register_method(name: str, target: str | type[Method], *, overwrite: bool = False) -> None:
    """Register a method class (or ``"module:Class"``) under ``name`` for this process."""
    REGISTRY.register(name, target, overwrite=overwrite)


def method_names() -> list[str]:
    """Sorted names of every registered method (nothing is imported)."""
    return REGISTRY.names()


def get_method_class(name: str | type[Method]) -> type[Method]:
    """The class of a method name or target (did-you-mean on unknown names)."""
    return REGISTRY.get_class(name)


def make_method(name: str, **params: Any) -> Method:
    """A new, unfitted method with the given parameters."""
    return get_method_class(name)(**params)
