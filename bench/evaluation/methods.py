"""End-to-end correspondence methods by name (the paper's ``rf`` and ``cn`` baselines, plugins).

A method needs no descriptor: it is fitted on a dataset's training split and maps query
vertices of a source shape to a target shape. It follows scikit-learn's estimator
contract (:class:`~shapebench.matching.base.Method`, defined beside the matchers so that
the built-ins in :mod:`shapebench.matching` need nothing above them). Names resolve
through a :class:`shapebench.core.plugins.PluginRegistry`: ad hoc registrations,
:data:`BUILTINS`, then entry points of the group ``shapebench.methods``::

    [project.entry-points."shapebench.methods"]
    my_method = "my_pkg.method:MyMethod"
"""

from __future__ import annotations

from typing import Any

from shapebench.core.plugins import PluginRegistry, UnknownPluginError, builtin_targets
from shapebench.matching.base import Method, MethodInfo  # noqa: F401  (the kind's base, public here)

ENTRY_POINT_GROUP = "shapebench.methods"

#: Built-in methods: name -> "module:Class" (from ``builtins.toml``, imported on first use).
BUILTINS: dict[str, str] = builtin_targets("method")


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
