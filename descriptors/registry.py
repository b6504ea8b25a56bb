"""Find descriptor classes by name: built-ins, installed plugins and ad hoc targets.

A thin use of :class:`shapebench.core.plugins.PluginRegistry` (the one registry class of every
component kind). Three sources, looked up in this order:

1. ad hoc registrations (:func:`register_descriptor`, the CLI's ``--plugin``);
2. the built-ins in :data:`BUILTINS`;
3. installed plugins, i.e. entry points of the group ``shapebench.descriptors``::

       [project.entry-points."shapebench.descriptors"]
       my_desc = "my_pkg.descriptor:MyDescriptor"

Anywhere a name is accepted, a *target* ``"module:Class"`` (or ``"path/to/file.py:Class"``)
is accepted too. Nothing is imported until a class is asked for, so listing names
(:func:`list_descriptors`) imports no descriptor module and no torch.

Errors: an unknown name raises :class:`UnknownDescriptorError` with close matches; a
descriptor whose third-party package is missing raises :class:`MissingRequirementError`
saying what to ``pip install``.

Example
-------
>>> from shapebench.descriptors.registry import make_descriptor
>>> hks = make_descriptor("hks")                          # doctest: +SKIP
>>> X = hks.compute(shape)                                # (n_vertices, d) float32
"""

from __future__ import annotations

import logging
from typing import Any

from shapebench.core.plugins import (  # noqa: F401  (PIP_NAMES, pip_name, is_target: public here too)
    PIP_NAMES,
    PluginLoadError,
    PluginMissingRequirementError,
    PluginRegistry,
    RegistryEntry,
    UnknownPluginError,
    builtin_targets,
    did_you_mean,
    is_target,
    missing_requirements,
    pip_name,
)
from shapebench.descriptors.base import Descriptor

logger = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "shapebench.descriptors"

#: Built-in descriptors: name -> "module:Class" (from ``builtins.toml``, imported on first use).
BUILTINS: dict[str, str] = builtin_targets("descriptor")

#: Third-party modules a built-in needs, known without importing it (for ``list``).
BUILTIN_REQUIRES: dict[str, tuple[str, ...]] = {
    "triplet_cnn": ("torch",),
    "diffusionnet": ("torch", "safetensors"),
}


class UnknownDescriptorError(UnknownPluginError):
    """No descriptor of that name is registered."""


class DescriptorLoadError(PluginLoadError):
    """A registered target cannot be imported (module or class missing, or not a Descriptor)."""


class MissingRequirementError(DescriptorLoadError, PluginMissingRequirementError):
    """A descriptor needs a third-party package that is not installed."""

    def __init__(self, descriptor: str, missing: tuple[str, ...] | list[str]) -> None:
        PluginMissingRequirementError.__init__(self, "descriptor", descriptor, missing)
        self.descriptor = descriptor


#: The descriptor registry (the one :class:`~shapebench.core.plugins.PluginRegistry` class).
REGISTRY = PluginRegistry("descriptor", ENTRY_POINT_GROUP, BUILTINS, Descriptor, BUILTIN_REQUIRES,
                          unknown_error=UnknownDescriptorError, load_error=DescriptorLoadError,
                          missing_error=MissingRequirementError)
_AD_HOC = REGISTRY.ad_hoc


def register_descriptor(name: str, target: str | type[Descriptor], *,
                        overwrite: bool = False) -> None:
    """Register a descriptor under ``name`` for this process (ad hoc plugins).

    ``target`` is ``"module:Class"``, ``"path/to/file.py:Class"`` or the class itself;
    strings are imported lazily, when the descriptor is first asked for. ``overwrite``
    replaces an earlier ad hoc registration of the same name.
    """
    REGISTRY.register(name, target, overwrite=overwrite)


def unregister_descriptor(name: str) -> None:
    """Remove an ad hoc registration (built-ins and entry points stay)."""
    REGISTRY.unregister(name)


def register_plugin(target: str) -> str:
    """Import ``"module:Class"``, register it ad hoc under its ``info.name``; return that name."""
    return REGISTRY.register_plugin(target)


def load_target(target: str, label: str | None = None) -> type[Descriptor]:
    """Import ``"module:Class"`` and check that it is a :class:`Descriptor` subclass."""
    return REGISTRY.load_target(target, label)


def registered_names() -> list[str]:
    """Sorted names of every registered descriptor (nothing is imported)."""
    return REGISTRY.names()


def resolve(name_or_target: str) -> tuple[str, str | type[Descriptor], str]:
    """``(name, target or class, origin)`` for a registry name or a ``module:Class`` target."""
    return REGISTRY.resolve(name_or_target)


def get_descriptor_class(name_or_target: str | type[Descriptor], *,
                         check_requirements: bool = True) -> type[Descriptor]:
    """The descriptor class for a registry name, a ``module:Class`` target or a class.

    Raises
    ------
    UnknownDescriptorError
        ``name`` is not registered (the message suggests close names).
    MissingRequirementError
        The module imports a package that is missing, or (with ``check_requirements``)
        one of the class's ``info.requires`` is not installed.
    DescriptorLoadError
        The module or class does not exist, or it is not a :class:`Descriptor`.
    """
    return REGISTRY.get_class(name_or_target, check_requirements=check_requirements)


def make_descriptor(name_or_target: str | type[Descriptor], **params: Any) -> Descriptor:
    """An instance of the named descriptor with the given keyword parameters."""
    return REGISTRY.make(name_or_target, **params)


def describe(name: str, target: str | type[Descriptor], origin: str, *,
             load: bool = False) -> RegistryEntry:
    """A :class:`RegistryEntry` for one source; with ``load``, imports it to read ``info``."""
    return REGISTRY.describe(name, target, origin, load=load)


def list_descriptors(load: bool = False) -> list[RegistryEntry]:
    """Every registered descriptor, sorted by name.

    With ``load``, each available module is imported to fill :attr:`RegistryEntry.info`
    and check its declared ``requires``. Without it nothing is imported (no torch):
    availability then means "the module exists and its known requirements are installed".
    """
    return REGISTRY.entries(load=load)


def available_descriptors() -> list[str]:
    """Names of registered descriptors that can be built here (imports their modules)."""
    return [e.name for e in list_descriptors(load=True) if e.available]
