"""The component model every plugin kind shares: one ``Info``, one parameter contract, one
registry class.

Five kinds of component plug into shapebench: descriptors, matchers, metrics, methods and
datasets. Each kind has a base (:class:`~shapebench.descriptors.base.Descriptor`,
:class:`~shapebench.matching.base.Matcher`, :class:`~shapebench.evaluation.metrics.Metric`,
:class:`~shapebench.matching.base.Method`, a dataset loader function carrying a
:class:`DatasetInfo`), an :class:`Info` subclass for its metadata, and one
:class:`PluginRegistry` instance (in :mod:`shapebench.descriptors.registry`,
:mod:`shapebench.matching.registry`, :mod:`shapebench.evaluation.metrics`,
:mod:`shapebench.evaluation.methods`, :mod:`shapebench.datasets.registry`;
the table of kinds is :mod:`shapebench.kinds.table`).
This module is the lowest layer: standard library only, so importing it is free.

A :class:`PluginRegistry` looks a name up in three sources, in this order:

1. ad hoc registrations (:meth:`PluginRegistry.register`, ``--plugin``, a config's
   ``plugins``);
2. the built-ins, ``name -> "module:attr"``;
3. installed plugins: entry points of the registry's group, e.g.::

       [project.entry-points."shapebench.matchers"]
       my_matcher = "my_pkg.matcher:MyMatcher"

Anywhere a name is accepted a target ``"module:Class"`` (or ``"path/to/file.py:Class"``) is
accepted too. Nothing is imported until a class is asked for; an unknown name gets
did-you-mean suggestions.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import logging
import re
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from shapebench.core.schema import ConfigError, Key, check_value, did_you_mean  # noqa: F401

logger = logging.getLogger(__name__)

#: Import name -> what to ``pip install`` where the two differ.
PIP_NAMES: dict[str, str] = {
    "sklearn": "scikit-learn",
    "robust_laplacian": "robust-laplacian",
    "yaml": "pyyaml",
    "cv2": "opencv-python",
    "PIL": "pillow",
    "torch_geometric": "torch-geometric",
    "pyFM": "pyfmaps",
}


class UnknownPluginError(KeyError):
    """No plugin of that name is registered."""

    def __str__(self) -> str:  # KeyError quotes its message; show it plainly
        return str(self.args[0]) if self.args else ""


class PluginLoadError(ImportError):
    """A registered target cannot be imported (module or class missing, or the wrong type)."""


class PluginMissingRequirementError(PluginLoadError):
    """A plugin needs a third-party package that is not installed."""

    def __init__(self, kind: str, label: str, missing: tuple[str, ...] | list[str]) -> None:
        self.label = label
        self.missing = tuple(missing)
        install = " ".join(pip_name(m) for m in self.missing)
        super().__init__(f"{kind} {label!r} needs {', '.join(self.missing)}, which is not "
                         f"installed: pip install {install}")


@dataclass(frozen=True)
class Info:
    """What every component says of itself (a class attribute ``info``).

    ``version`` enters the id of every cell and fit the component takes part in (with its
    distribution's version and, for a ``.py`` file plugin, the file's hash), so bumping
    it recomputes them. ``requires`` are import names (``"torch"``) checked before the
    component is used. Each kind adds its own needs in a subclass
    (:class:`~shapebench.descriptors.base.DescriptorInfo`,
    :class:`~shapebench.matching.base.MatcherInfo`, :class:`~shapebench.evaluation.metrics.MetricInfo`,
    :class:`~shapebench.matching.base.MethodInfo`, :class:`DatasetInfo`), as keyword-only
    fields.
    """

    name: str
    version: str = "1"
    citation: str = ""
    summary: str = ""
    requires: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class DatasetInfo(Info):
    """A dataset loader's :class:`Info`; ``files``: whether it reads files (else generated)."""

    files: bool = True


class ParameterError(ConfigError, TypeError):
    """A component's parameter is unknown or has a value its ``param_schema`` refuses."""


class Parametrized:
    """scikit-learn's parameter contract, shared by every component kind.

    Subclasses declare every parameter as a keyword argument of ``__init__`` and store it
    unchanged under the same attribute name (what :meth:`get_params` reads).
    :attr:`param_schema` may declare what each value must be (a
    :class:`~shapebench.core.schema.Key`: type, range, choices); :meth:`check_params` checks a
    configuration's values against it at plan time, before any work.
    """

    #: ``parameter -> Key``; parameters left out are not type-checked (only their names).
    param_schema: ClassVar[dict[str, Key]] = {}

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values()
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]

    def _store_params(self, values: Mapping[str, Any]) -> None:
        """Store every ``__init__`` parameter unchanged under its own name.

        ``self._store_params(locals())`` as the whole body of an ``__init__`` with many
        parameters (the learned descriptors') does what one ``self.name = name`` line per
        parameter does, and nothing else.
        """
        for name in self._param_names():
            setattr(self, name, values[name])

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters, as passed."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any):
        """Set constructor parameters (unknown names raise ``ValueError``); returns self."""
        valid = set(self._param_names())
        for key, value in params.items():
            if key not in valid:
                raise ValueError(f"{type(self).__name__} has no parameter {key!r}; "
                                 f"valid: {sorted(valid)}")
            setattr(self, key, value)
        return self

    @classmethod
    def check_params(cls, params: Mapping[str, Any], where: str = "") -> None:
        """Check parameter names (did-you-mean) and values against :attr:`param_schema`.

        Raises
        ------
        ParameterError
            Naming ``where`` (e.g. ``"matcher 'nn'"``), the parameter and the rule.
        """
        where = where or f"{cls.__name__}"
        names = cls._param_names()
        takes_kwargs = any(p.kind == p.VAR_KEYWORD
                           for p in inspect.signature(cls.__init__).parameters.values())
        for key, value in params.items():
            if key not in names and not takes_kwargs:
                raise ParameterError(f"{where}: unknown parameter {key!r}."
                                     f"{did_you_mean(key, names)} (valid: {sorted(names)})")
            if key in cls.param_schema:
                try:
                    check_value(value, cls.param_schema[key], f"parameter {key}", where)
                except ConfigError as exc:
                    raise ParameterError(str(exc)) from None


# -- helpers ---------------------------------------------------------------------------
def pip_name(module: str) -> str:
    """The distribution to ``pip install`` for an import name."""
    top = module.split(".")[0]
    return PIP_NAMES.get(top, top)


def is_file_target(module: str) -> bool:
    return module.endswith(".py") or "/" in module or "\\" in module


def module_exists(module: str, namespace_ok: bool = True) -> bool:
    """Whether ``module`` can be found, without importing it (its parents may be imported)."""
    if is_file_target(module):
        return Path(module).is_file()
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):  # a parent package is missing, or a bad name
        return False
    if spec is None:
        return False
    # An empty folder is a namespace package: it imports, but can define no class.
    return namespace_ok or spec.origin is not None


def missing_requirements(requires: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The import names among ``requires`` that cannot be found (nothing is imported)."""
    return tuple(name for name in requires if not module_exists(name))


def is_target(text: str) -> bool:
    """True for ``"module:Class"`` strings (as opposed to registry names)."""
    return ":" in text


def split_target(target: str, kind: str = "plugin",
                 error: type[Exception] = PluginLoadError) -> tuple[str, str]:
    module, sep, qualname = target.rpartition(":")
    if not sep or not module or not qualname:
        raise error(f"bad {kind} target {target!r}: expected 'module:Class' or "
                    "'path/to/file.py:Class'")
    return module, qualname


def absolute_target(target: str) -> str:
    """``target`` with a ``.py`` file's path made absolute (a worker in another folder, or
    another process, then imports the same file); other targets unchanged."""
    module, sep, qualname = target.rpartition(":")
    if sep and is_file_target(module):
        return f"{Path(module).expanduser().resolve()}:{qualname}"
    return target


def import_module(module: str, label: str, kind: str = "plugin",
                  error: type[Exception] = PluginLoadError,
                  missing_error: Callable[[str, tuple[str, ...]], Exception] | None = None):
    """Import a module by name or a ``.py`` file by path.

    A module that imports a missing third-party package raises ``missing_error(label,
    (name,))`` (default :class:`PluginMissingRequirementError`); a missing target module
    raises ``error``.
    """
    if missing_error is None:
        def missing_error(lbl, missing):
            return PluginMissingRequirementError(kind, lbl, missing)
    if is_file_target(module):
        path = Path(module).expanduser().resolve()
        if not path.is_file():
            raise error(f"{kind} {label!r}: no such file {path}")
        mod_name = file_module_name(path)
        if mod_name in sys.modules:
            return sys.modules[mod_name]
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise error(f"{kind} {label!r}: cannot import {path}")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = mod  # so that pickle finds classes defined there
        try:
            spec.loader.exec_module(mod)
        except BaseException:
            del sys.modules[mod_name]
            raise
        return mod
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = exc.name or ""
        # The target module itself (or its package) is absent: not a requirement problem.
        if missing and (module == missing or module.startswith(missing + ".")):
            raise error(f"{kind} {label!r}: module {module!r} not found ({exc})") from exc
        raise missing_error(label, (missing or str(exc),)) from exc


def file_module_name(path: Path) -> str:
    """The module name a ``.py`` plugin file is imported under: the same in every process.

    It is made of the file's stem and the sha1 of its resolved path and contents, so a
    class defined there has the same ``module:Class`` (and the same descriptor cache
    key) in every process and every run, and an edited file is a new module.
    """
    digest = hashlib.sha1(str(path).encode() + b"\0" + path.read_bytes()).hexdigest()[:12]
    stem = re.sub(r"\W", "_", path.stem)
    return f"_shapebench_plugin_{stem}_{digest}"


def builtin_targets(kind: str) -> dict[str, str]:
    """The built-in components of ``kind`` (``"descriptor"``, ``"matcher"``, ``"metric"``,
    ``"method"``): name -> ``"module:Class"``, in the order of ``builtins.toml`` (the one
    table of every kind's built-ins, read here; nothing is imported)."""
    table = _builtins_table()
    if kind not in table:
        raise KeyError(f"builtins.toml has no [{kind}] section (sections: {', '.join(table)})")
    return dict(table[kind])


@functools.lru_cache(maxsize=1)
def _builtins_table() -> dict[str, dict[str, str]]:
    import tomllib
    from importlib import resources

    text = resources.files("shapebench").joinpath("builtins.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def entry_points(group: str) -> list[tuple[str, str, str]]:
    """``(name, target, origin)`` of each installed entry point of ``group``."""
    found = []
    for ep in importlib.metadata.entry_points(group=group):
        dist = getattr(ep, "dist", None)
        dist_name = dist.metadata["Name"] if dist is not None else "unknown"
        found.append((ep.name, ep.value.strip(), f"entry-point:{dist_name}"))
    return found


# -- a registry ------------------------------------------------------------------------
@dataclass(frozen=True)
class RegistryEntry:
    """One registered component, as :meth:`PluginRegistry.entries` sees it.

    Attributes
    ----------
    name : str
        The registry name.
    target : str
        ``"module:attr"``.
    origin : str
        ``"builtin"``, ``"entry-point:<distribution>"`` or ``"ad hoc"``.
    available : bool
        The module exists and every known requirement is importable.
    missing : tuple of str
        Requirements (import names) that are not installed.
    problem : str
        Why it is unavailable (empty when available).
    info : Info or None
        Filled only with ``load=True``.
    """

    name: str
    target: str
    origin: str
    available: bool
    missing: tuple[str, ...] = ()
    problem: str = ""
    info: Any = None


class PluginRegistry:
    """Components of one kind (``"matcher"``, ...) by name: built-ins, entry points, ad hoc.

    Parameters
    ----------
    kind : str
        What the registry holds, for messages.
    group : str
        Entry-point group of third-party plugins.
    builtins : dict
        ``name -> "module:attr"`` (the registry reads this very dict, so later additions
        count).
    base : type or None
        Every class must subclass it; ``None`` for kinds whose components are functions
        (dataset loaders), which ``accepts`` then checks.
    builtin_requires : dict, optional
        ``name -> import names`` a built-in needs, known without importing it.
    unknown_error, load_error : exception classes, optional
        What an unknown name and an unloadable target raise (subclasses of
        :class:`UnknownPluginError` and :class:`PluginLoadError`, for kinds that name
        their own).
    missing_error : callable, optional
        ``missing_error(label, missing) -> Exception`` for a missing requirement.
    accepts : callable, optional
        ``accepts(obj) -> bool``: whether a loaded object is a component of this kind
        (default: a subclass of ``base``).
    """

    def __init__(self, kind: str, group: str, builtins: dict[str, str], base: type | None,
                 builtin_requires: dict[str, tuple[str, ...]] | None = None, *,
                 unknown_error: type[UnknownPluginError] = UnknownPluginError,
                 load_error: type[PluginLoadError] = PluginLoadError,
                 missing_error: Callable[[str, tuple[str, ...]], Exception] | None = None,
                 accepts: Callable[[Any], bool] | None = None) -> None:
        self.kind = kind
        self.group = group
        self.builtins = builtins
        self.base = base
        self.builtin_requires = builtin_requires if builtin_requires is not None else {}
        self.ad_hoc: dict[str, str | type] = {}
        self.unknown_error = unknown_error
        self.load_error = load_error
        self.missing_error = missing_error or (
            lambda label, missing: PluginMissingRequirementError(kind, label, missing))
        self.accepts = accepts or (lambda obj: isinstance(obj, type) and base is not None
                                   and issubclass(obj, base))

    @property
    def base_name(self) -> str:
        return f"{self.base.__module__}.{self.base.__qualname__}" if self.base else "callable"

    # -- sources ---------------------------------------------------------------------
    def sources(self) -> dict[str, tuple[str | type, str]]:
        """Every known name -> (target or class, origin); built-ins beat entry points."""
        table: dict[str, tuple[str | type, str]] = {}
        for name, target, origin in entry_points(self.group):
            key = name.lower()
            if key in table:
                logger.warning("%s %r is provided twice (%s and %s); using the first",
                               self.kind, name, table[key][1], origin)
                continue
            table[key] = (target, origin)
        for name, target in self.builtins.items():
            if name in table:
                logger.warning("plugin %s defines %r, which is a built-in %s name: the built-in "
                               "wins", table[name][1], name, self.kind)
            table[name] = (target, "builtin")
        for name, target in self.ad_hoc.items():
            table[name] = (target, "ad hoc")
        return table

    def names(self) -> list[str]:
        """Sorted registered names (nothing is imported)."""
        return sorted(self.sources())

    def register(self, name: str, target: str | type, *, overwrite: bool = False) -> None:
        """Register ``target`` (``"module:Class"`` or a class) under ``name`` for this process."""
        key = name.lower()
        if not key:
            raise ValueError(f"{self.kind} name must not be empty")
        if isinstance(target, str):
            split_target(target, self.kind, self.load_error)
            target = absolute_target(target)
        elif not self.accepts(target):
            raise TypeError(f"target must be 'module:Class' or a {self.base_name} subclass, "
                            f"got {target!r}")
        old = self.ad_hoc.get(key)
        if old is not None and not overwrite and target_string(old) != target_string(target):
            raise ValueError(f"{self.kind} {name!r} is already registered ad hoc as "
                             f"{target_string(old)}; pass overwrite=True to replace it")
        self.ad_hoc[key] = target

    def unregister(self, name: str) -> None:
        self.ad_hoc.pop(name.lower(), None)

    def unknown(self, name: str) -> UnknownPluginError:
        names = self.names()
        return self.unknown_error(
            f"unknown {self.kind} {name!r}.{did_you_mean(name, names)} Registered: "
            f"{', '.join(names)}. A plugin can also be given as 'module:Class' or "
            "'path/to/file.py:Class'.")

    def resolve(self, name_or_target: str) -> tuple[str, str | type, str]:
        """``(name, target or class, origin)`` for a registry name or a target."""
        if is_target(name_or_target):
            return name_or_target, name_or_target, "ad hoc"
        table = self.sources()
        key = name_or_target.lower()
        if key not in table:
            raise self.unknown(name_or_target)
        target, origin = table[key]
        return key, target, origin

    # -- loading ---------------------------------------------------------------------
    def load_target(self, target: str, label: str | None = None) -> Any:
        """Import ``"module:attr"`` and check that it is a component of this kind."""
        label = label or target
        module, qualname = split_target(target, self.kind, self.load_error)
        obj: Any = import_module(module, label, self.kind, self.load_error, self.missing_error)
        for part in qualname.split("."):
            try:
                obj = getattr(obj, part)
            except AttributeError as exc:
                raise self.load_error(f"{self.kind} {label!r}: {module!r} has no attribute "
                                      f"{qualname!r}") from exc
        if not self.accepts(obj):
            raise self.load_error(f"{self.kind} {label!r}: {target} is {obj!r}, not a "
                                  f"{'subclass of ' if self.base else ''}{self.base_name}")
        return obj

    def get_class(self, name_or_target: str | type, *, check_requirements: bool = True) -> Any:
        """The class for a name, a target or a class; raises the errors above.

        With ``check_requirements``, a built-in's known requirements and the class's
        ``info.requires`` must be importable (else the kind's missing-requirement error,
        saying what to ``pip install``).
        """
        if isinstance(name_or_target, type):
            if not self.accepts(name_or_target):
                raise TypeError(f"{name_or_target!r} is not a {self.base_name} subclass")
            cls, label = name_or_target, name_or_target.info.name
        else:
            label, target, origin = self.resolve(name_or_target)
            if isinstance(target, type):
                cls = target
            else:
                known = self.builtin_requires.get(label, ()) if origin == "builtin" else ()
                missing = missing_requirements(known)
                if missing and check_requirements:
                    raise self.missing_error(label, missing)
                cls = self.load_target(target, label)
        info = getattr(cls, "info", None)
        if check_requirements and info is not None:
            missing = missing_requirements(tuple(getattr(info, "requires", ()) or ()))
            if missing:
                raise self.missing_error(label, missing)
        return cls

    def make(self, name_or_target: str | type, **params: Any) -> Any:
        """An instance of the named component with the given keyword parameters."""
        cls = self.get_class(name_or_target)
        try:
            return cls(**params)
        except TypeError as exc:
            valid = cls._param_names() if hasattr(cls, "_param_names") else "?"
            raise TypeError(f"{cls.__name__}: bad parameters {sorted(params)} ({exc}); "
                            f"valid parameters: {valid}") from exc

    def register_plugin(self, target: str) -> str:
        """Import ``"module:attr"``, register it under its ``info.name``; return that name."""
        obj = self.load_target(target)
        self.register(obj.info.name, target, overwrite=True)
        return obj.info.name.lower()

    def describe(self, name: str, target: str | type, origin: str, *,
                 load: bool = False) -> RegistryEntry:
        """A :class:`RegistryEntry`; with ``load``, imports the target to read its ``info``."""
        missing = missing_requirements(self.builtin_requires.get(name, ())
                                       if origin == "builtin" else ())
        problem = ""
        info = None
        if isinstance(target, str):
            module = target.rpartition(":")[0]
            if not module or not module_exists(module, namespace_ok=False):
                problem = f"module {module or target!r} not found"
        if not problem and load:
            try:
                info = getattr(self.get_class(target, check_requirements=False), "info", None)
                missing = tuple(dict.fromkeys(missing + missing_requirements(
                    tuple(getattr(info, "requires", ()) or ()))))
            except PluginMissingRequirementError as exc:
                missing = tuple(dict.fromkeys(missing + exc.missing))
            except Exception as exc:  # noqa: BLE001 - a broken plugin must not break the listing
                problem = f"{type(exc).__name__}: {exc}"
        if missing and not problem:
            problem = f"missing {', '.join(missing)} (pip install " \
                      f"{' '.join(pip_name(m) for m in missing)})"
        return RegistryEntry(name, target_string(target), origin, not problem, missing,
                             problem, info)

    def entries(self, load: bool = False) -> list[RegistryEntry]:
        """Every registered component, sorted by name (see :meth:`describe`)."""
        return [self.describe(name, target, origin, load=load)
                for name, (target, origin) in sorted(self.sources().items())]


def target_string(target: str | type) -> str:
    """``"module:Class"`` of a target or class (a ``.py`` file's path made absolute)."""
    if isinstance(target, str):
        return absolute_target(target)
    return f"{target.__module__}:{target.__qualname__}"
