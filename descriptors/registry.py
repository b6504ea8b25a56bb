"""Find descriptor classes by name: built-ins, installed plugins and ad hoc targets.

Three sources, looked up in this order:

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
from dataclasses import dataclass
from typing import Any

from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.plugins import (  # noqa: F401  (PIP_NAMES, pip_name, is_target: public here too)
    PIP_NAMES,
    did_you_mean,
    entry_points,
    import_module,
    is_target,
    missing_requirements,
    module_exists,
    pip_name,
    split_target,
)

logger = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "shapebench.descriptors"

#: Built-in descriptors: name -> "module:Class". Modules are imported on first use.
BUILTINS: dict[str, str] = {
    "hks": "shapebench.descriptors.spectral:HKS",
    "wks": "shapebench.descriptors.spectral:WKS",
    "gps": "shapebench.descriptors.spectral:GPS",
    "osd": "shapebench.descriptors.osd:OSD",
    "xyz": "shapebench.descriptors.baselines:XYZ",
    "random": "shapebench.descriptors.baselines:RandomDescriptor",
    "triplet_cnn": "shapebench.descriptors.triplet_cnn:TripletCNNDescriptor",
    "diffusionnet": "shapebench.descriptors.diffusionnet:DiffusionNetDescriptor",
}

#: Third-party modules a built-in needs, known without importing it (for ``list``).
BUILTIN_REQUIRES: dict[str, tuple[str, ...]] = {
    "triplet_cnn": ("torch",),
    "diffusionnet": ("torch", "safetensors"),
}

_AD_HOC: dict[str, str | type[Descriptor]] = {}


class UnknownDescriptorError(KeyError):
    """No descriptor of that name is registered."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly
        return str(self.args[0]) if self.args else ""


class DescriptorLoadError(ImportError):
    """A registered target cannot be imported (module or class missing, or not a Descriptor)."""


class MissingRequirementError(DescriptorLoadError):
    """A descriptor needs a third-party package that is not installed."""

    def __init__(self, descriptor: str, missing: tuple[str, ...] | list[str]) -> None:
        self.descriptor = descriptor
        self.missing = tuple(missing)
        install = " ".join(pip_name(m) for m in self.missing)
        super().__init__(f"descriptor {descriptor!r} needs {', '.join(self.missing)}, which is "
                         f"not installed: pip install {install}")


@dataclass(frozen=True)
class RegistryEntry:
    """One registered descriptor, as :func:`list_descriptors` sees it.

    Attributes
    ----------
    name : str
        The registry name (what ``make_descriptor`` takes).
    target : str
        ``"module:Class"``.
    origin : str
        ``"builtin"``, ``"entry-point:<distribution>"`` or ``"ad hoc"``.
    available : bool
        The module exists and every known requirement is importable.
    missing : tuple of str
        Requirements (import names) that are not installed.
    problem : str
        Why it is unavailable (empty when available).
    info : DescriptorInfo or None
        Filled only by ``list_descriptors(load=True)``.
    """

    name: str
    target: str
    origin: str
    available: bool
    missing: tuple[str, ...] = ()
    problem: str = ""
    info: DescriptorInfo | None = None


# -- helpers (the generic machinery is in shapebench.plugins) -------------------------
def _module_exists(module: str, namespace_ok: bool = True) -> bool:
    return module_exists(module, namespace_ok)


def _split_target(target: str) -> tuple[str, str]:
    return split_target(target, "descriptor", DescriptorLoadError)


def _import_module(module: str, label: str):
    return import_module(module, label, "descriptor", DescriptorLoadError, MissingRequirementError)


def _entry_points() -> list[tuple[str, str, str]]:
    """``(name, target, origin)`` of each installed plugin entry point."""
    return entry_points(ENTRY_POINT_GROUP)


def load_target(target: str, label: str | None = None) -> type[Descriptor]:
    """Import ``"module:Class"`` and check that it is a :class:`Descriptor` subclass."""
    label = label or target
    module, qualname = _split_target(target)
    obj: Any = _import_module(module, label)
    for part in qualname.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as exc:
            raise DescriptorLoadError(f"descriptor {label!r}: {module!r} has no attribute "
                                      f"{qualname!r}") from exc
    if not (isinstance(obj, type) and issubclass(obj, Descriptor)):
        raise DescriptorLoadError(f"descriptor {label!r}: {target} is {obj!r}, not a subclass "
                                  "of shapebench.descriptors.base.Descriptor")
    return obj


def _sources() -> dict[str, tuple[str | type[Descriptor], str]]:
    """Every known name -> (target or class, origin), earlier sources winning."""
    table: dict[str, tuple[str | type[Descriptor], str]] = {}
    for name, target, origin in _entry_points():
        key = name.lower()
        if key in table:
            logger.warning("descriptor %r is provided twice (%s and %s); using the first",
                           name, table[key][1], origin)
            continue
        table[key] = (target, origin)
    for name, target in BUILTINS.items():
        if name in table:
            logger.warning("plugin %s defines %r, which is a built-in name: the built-in wins",
                           table[name][1], name)
        table[name] = (target, "builtin")
    for name, target in _AD_HOC.items():
        table[name] = (target, "ad hoc")
    return table


def _target_string(target: str | type[Descriptor]) -> str:
    if isinstance(target, str):
        return target
    return f"{target.__module__}:{target.__qualname__}"


# -- public API ------------------------------------------------------------------------
def register_descriptor(name: str, target: str | type[Descriptor], *,
                        overwrite: bool = False) -> None:
    """Register a descriptor under ``name`` for this process (ad hoc plugins).

    Parameters
    ----------
    name : str
        Registry name (case-insensitive).
    target : str or Descriptor subclass
        ``"module:Class"``, ``"path/to/file.py:Class"`` or the class itself. Strings are
        imported lazily, when the descriptor is first asked for.
    overwrite : bool
        Replace an earlier ad hoc registration of the same name.
    """
    key = name.lower()
    if not key:
        raise ValueError("descriptor name must not be empty")
    if isinstance(target, str):
        _split_target(target)
    elif not (isinstance(target, type) and issubclass(target, Descriptor)):
        raise TypeError(f"target must be 'module:Class' or a Descriptor subclass, got {target!r}")
    if key in _AD_HOC and not overwrite and _target_string(_AD_HOC[key]) != _target_string(target):
        raise ValueError(f"descriptor {name!r} is already registered ad hoc as "
                         f"{_target_string(_AD_HOC[key])}; pass overwrite=True to replace it")
    _AD_HOC[key] = target


def unregister_descriptor(name: str) -> None:
    """Remove an ad hoc registration (built-ins and entry points stay)."""
    _AD_HOC.pop(name.lower(), None)


def register_plugin(target: str) -> str:
    """Import ``"module:Class"``, register it ad hoc under its ``info.name``; return that name."""
    cls = load_target(target)
    register_descriptor(cls.info.name, target, overwrite=True)
    return cls.info.name.lower()


def registered_names() -> list[str]:
    """Sorted names of every registered descriptor (nothing is imported)."""
    return sorted(_sources())


def _unknown(name: str) -> UnknownDescriptorError:
    names = registered_names()
    hint = did_you_mean(name, names)
    return UnknownDescriptorError(
        f"unknown descriptor {name!r}.{hint} Registered: {', '.join(names)}. A plugin class "
        "can also be given as 'module:Class'.")


def resolve(name_or_target: str) -> tuple[str, str | type[Descriptor], str]:
    """``(name, target or class, origin)`` for a registry name or a ``module:Class`` target."""
    if is_target(name_or_target):
        return name_or_target, name_or_target, "ad hoc"
    table = _sources()
    key = name_or_target.lower()
    if key not in table:
        raise _unknown(name_or_target)
    target, origin = table[key]
    return key, target, origin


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
    if isinstance(name_or_target, type):
        if not issubclass(name_or_target, Descriptor):
            raise TypeError(f"{name_or_target!r} is not a Descriptor subclass")
        cls = name_or_target
        label = cls.info.name
    else:
        label, target, _ = resolve(name_or_target)
        if isinstance(target, type):
            cls = target
        else:
            hint = BUILTIN_REQUIRES.get(label, ())
            missing = missing_requirements(hint)
            if missing and check_requirements:
                raise MissingRequirementError(label, missing)
            cls = load_target(target, label)
    if check_requirements:
        missing = missing_requirements(tuple(cls.info.requires))
        if missing:
            raise MissingRequirementError(label, missing)
    return cls


def make_descriptor(name_or_target: str | type[Descriptor], **params: Any) -> Descriptor:
    """An instance of the named descriptor with the given keyword parameters."""
    cls = get_descriptor_class(name_or_target)
    try:
        return cls(**params)
    except TypeError as exc:
        valid = cls._param_names()
        raise TypeError(f"{cls.__name__}: bad parameters {sorted(params)} ({exc}); "
                        f"valid parameters: {valid}") from exc


def describe(name: str, target: str | type[Descriptor], origin: str, *,
             load: bool = False) -> RegistryEntry:
    """A :class:`RegistryEntry` for one source; with ``load``, imports it to read ``info``."""
    target_str = _target_string(target)
    missing = missing_requirements(BUILTIN_REQUIRES.get(name, ()) if origin == "builtin" else ())
    problem = ""
    info = None
    if isinstance(target, str):
        module = target.rpartition(":")[0]
        if not module or not _module_exists(module, namespace_ok=False):
            problem = f"module {module or target!r} not found"
    if not problem and load:
        try:
            cls = get_descriptor_class(target, check_requirements=False)
            info = cls.info
            missing = tuple(dict.fromkeys(missing + missing_requirements(tuple(info.requires))))
        except MissingRequirementError as exc:
            missing = tuple(dict.fromkeys(missing + exc.missing))
        except Exception as exc:  # a broken plugin must not break the listing
            problem = f"{type(exc).__name__}: {exc}"
    if missing and not problem:
        install = " ".join(pip_name(m) for m in missing)
        problem = f"missing {', '.join(missing)} (pip install {install})"
    available = not problem and not missing
    return RegistryEntry(name, target_str, origin, available, missing, problem, info)


def list_descriptors(load: bool = False) -> list[RegistryEntry]:
    """Every registered descriptor, sorted by name.

    Parameters
    ----------
    load : bool
        Import each available module to fill :attr:`RegistryEntry.info` and check its
        declared ``requires``. Without it nothing is imported (no torch): availability
        then means "the module exists and its known requirements are installed".
    """
    return [describe(name, target, origin, load=load)
            for name, (target, origin) in sorted(_sources().items())]


def available_descriptors() -> list[str]:
    """Names of registered descriptors that can be built here (imports their modules)."""
    return [e.name for e in list_descriptors(load=True) if e.available]
