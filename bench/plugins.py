"""Name -> class registries with lazy ``"module:attr"`` targets, entry points and did-you-mean.

The one implementation behind :mod:`shapebench.descriptors.registry` and
:mod:`shapebench.matching.registry` (standard library only, so importing it is free).

A :class:`PluginRegistry` looks a name up in three sources, in this order:

1. ad hoc registrations (:meth:`PluginRegistry.register`, a CLI's ``--plugin``);
2. the built-ins, ``name -> "module:Class"``;
3. installed plugins: entry points of the registry's group, e.g.::

       [project.entry-points."shapebench.matchers"]
       my_matcher = "my_pkg.matcher:MyMatcher"

Anywhere a name is accepted a target ``"module:Class"`` (or ``"path/to/file.py:Class"``) is
accepted too. Nothing is imported until a class is asked for.
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import logging
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


class Parametrized:
    """scikit-learn's parameter contract, shared by descriptors and matchers.

    Subclasses declare every parameter as a keyword argument of ``__init__`` and store it
    unchanged under the same attribute name (what :meth:`get_params` reads).
    """

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p.name for p in sig.parameters.values()
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]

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


def entry_points(group: str) -> list[tuple[str, str, str]]:
    """``(name, target, origin)`` of each installed entry point of ``group``."""
    found = []
    for ep in importlib.metadata.entry_points(group=group):
        dist = getattr(ep, "dist", None)
        dist_name = dist.metadata["Name"] if dist is not None else "unknown"
        found.append((ep.name, ep.value.strip(), f"entry-point:{dist_name}"))
    return found


def did_you_mean(name: str, names: list[str]) -> str:
    """``" Did you mean 'a' or 'b'?"`` for close matches of ``name`` (empty if none)."""
    close = difflib.get_close_matches(name.lower(), names, n=3, cutoff=0.5)
    return f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""


# -- a registry ------------------------------------------------------------------------
class PluginRegistry:
    """Classes of one kind (``"matcher"``, ...) by name: built-ins, entry points, ad hoc.

    Parameters
    ----------
    kind : str
        What the registry holds, for messages.
    group : str
        Entry-point group of third-party plugins.
    builtins : dict
        ``name -> "module:Class"``.
    base : type
        Every class must subclass it.
    builtin_requires : dict, optional
        ``name -> import names`` a built-in needs, known without importing it.
    """

    def __init__(self, kind: str, group: str, builtins: dict[str, str], base: type,
                 builtin_requires: dict[str, tuple[str, ...]] | None = None) -> None:
        self.kind = kind
        self.group = group
        self.builtins = builtins
        self.base = base
        self.builtin_requires = builtin_requires or {}
        self.ad_hoc: dict[str, str | type] = {}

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
            split_target(target, self.kind)
            target = absolute_target(target)
        elif not (isinstance(target, type) and issubclass(target, self.base)):
            raise TypeError(f"target must be 'module:Class' or a {self.base.__name__} subclass, "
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
        return UnknownPluginError(
            f"unknown {self.kind} {name!r}.{did_you_mean(name, names)} Registered: "
            f"{', '.join(names)}. A plugin class can also be given as 'module:Class'.")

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
    def load_target(self, target: str, label: str | None = None) -> type:
        """Import ``"module:Class"`` and check that it subclasses the registry's base."""
        label = label or target
        module, qualname = split_target(target, self.kind)
        obj: Any = import_module(module, label, self.kind)
        for part in qualname.split("."):
            try:
                obj = getattr(obj, part)
            except AttributeError as exc:
                raise PluginLoadError(f"{self.kind} {label!r}: {module!r} has no attribute "
                                      f"{qualname!r}") from exc
        if not (isinstance(obj, type) and issubclass(obj, self.base)):
            raise PluginLoadError(f"{self.kind} {label!r}: {target} is {obj!r}, not a subclass "
                                  f"of {self.base.__module__}.{self.base.__qualname__}")
        return obj

    def get_class(self, name_or_target: str | type) -> type:
        """The class for a name, a target or a class; raises the errors above."""
        if isinstance(name_or_target, type):
            if not issubclass(name_or_target, self.base):
                raise TypeError(f"{name_or_target!r} is not a {self.base.__name__} subclass")
            return name_or_target
        label, target, _ = self.resolve(name_or_target)
        if isinstance(target, type):
            return target
        missing = missing_requirements(self.builtin_requires.get(label, ()))
        if missing:
            raise PluginMissingRequirementError(self.kind, label, missing)
        return self.load_target(target, label)

    def describe(self, name: str, target: str | type, origin: str) -> dict[str, Any]:
        """``{name, target, origin, available, problem}`` without importing anything."""
        problem = ""
        if isinstance(target, str):
            module = target.rpartition(":")[0]
            if not module or not module_exists(module, namespace_ok=False):
                problem = f"module {module or target!r} not found"
        missing = missing_requirements(self.builtin_requires.get(name, ()))
        if missing and not problem:
            problem = f"missing {', '.join(missing)} (pip install " \
                      f"{' '.join(pip_name(m) for m in missing)})"
        return {"name": name, "target": target_string(target), "origin": origin,
                "available": not problem, "problem": problem}


def target_string(target: str | type) -> str:
    """``"module:Class"`` of a target or class (a ``.py`` file's path made absolute)."""
    if isinstance(target, str):
        return absolute_target(target)
    return f"{target.__module__}:{target.__qualname__}"
