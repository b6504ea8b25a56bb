"""Find matchers by name: built-ins, installed plugins, ad hoc targets, and chains.

Names resolve through a :class:`shapebench.core.plugins.PluginRegistry` (the same machinery as
the descriptors'): ad hoc registrations, then :data:`BUILTINS`, then entry points of the
group ``shapebench.matchers``::

    [project.entry-points."shapebench.matchers"]
    my_matcher = "my_pkg.matcher:MyMatcher"

A target ``"module:Class"`` or ``"path/to/file.py:Class"`` is accepted anywhere a name is.
``"a+b"`` chains: ``a`` matches, then each later part (a refiner, e.g. ``zoomout``) refines.
Parameters of a chain are routed by prefix (``"zoomout.k_end"``); a plain key goes to every
step that takes it (an error if none does).

>>> from shapebench.matching.registry import make_matcher
>>> m = make_matcher("nn+zoomout", k_end=60)              # doctest: +SKIP
>>> corr = m.match(MatchInput(shape_a, da), MatchInput(shape_b, db))  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

from shapebench.core.plugins import PluginLoadError, PluginRegistry, UnknownPluginError, builtin_targets
from shapebench.matching.base import ChainedMatcher, Matcher

ENTRY_POINT_GROUP = "shapebench.matchers"

#: Built-in matchers: name -> "module:Class" (from ``builtins.toml``, imported on first use).
BUILTINS: dict[str, str] = builtin_targets("matcher")

REGISTRY = PluginRegistry("matcher", ENTRY_POINT_GROUP, BUILTINS, Matcher)

UnknownMatcherError = UnknownPluginError
MatcherLoadError = PluginLoadError


def register_matcher(name: str, target: str | type[Matcher], *, overwrite: bool = False) -> None:
    """Register a matcher class (or ``"module:Class"``) under ``name`` for this process."""
    REGISTRY.register(name, target, overwrite=overwrite)


def unregister_matcher(name: str) -> None:
    REGISTRY.unregister(name)


def register_plugin(target: str) -> str:
    """Import ``"module:Class"``, register it under its ``info.name``; return that name."""
    return REGISTRY.register_plugin(target)


def registered_names() -> list[str]:
    """Sorted names of every registered matcher (nothing is imported)."""
    return REGISTRY.names()


def split_chain(name: str) -> list[str]:
    """``"spectral+zoomout"`` -> ``["spectral", "zoomout"]`` (stripped; no empty parts)."""
    parts = [p.strip() for p in str(name).split("+")]
    if not name or any(not p for p in parts):
        raise UnknownMatcherError(f"bad matcher name {name!r}: expected 'name' or 'name+refiner'")
    return parts


def resolve_matcher(name: str | type[Matcher]) -> list[type[Matcher]]:
    """The classes of a matcher name or chain; checks that every later part is a refiner.

    Raises
    ------
    UnknownMatcherError
        A part is not registered (the message suggests close names).
    MatcherLoadError
        A target cannot be imported or is not a :class:`Matcher`.
    ValueError
        A part after the first is not a refiner.
    """
    if isinstance(name, type):
        return [REGISTRY.get_class(name)]
    classes = [REGISTRY.get_class(part) for part in split_chain(name)]
    for cls in classes[1:]:
        if not cls.info.refiner:
            refiners = [n for n in registered_names() if _is_refiner(n)]
            raise ValueError(f"matcher {name!r}: {cls.info.name!r} cannot follow another matcher "
                             f"(not a refiner); refiners: {refiners}")
    return classes


def _is_refiner(name: str) -> bool:
    try:
        return bool(REGISTRY.get_class(name).info.refiner)
    except Exception:  # a broken plugin must not break the message
        return False


def _construct(cls: type[Matcher], params: dict[str, Any]) -> Matcher:
    try:
        return cls(**params)
    except TypeError as exc:
        raise TypeError(f"{cls.__name__}: bad parameters {sorted(params)} ({exc}); valid "
                        f"parameters: {cls._param_names()}") from exc


def make_matcher(name: str | type[Matcher], **params: Any) -> Matcher:
    """An instance of the named matcher (or chain) with the given keyword parameters."""
    classes = resolve_matcher(name)
    if len(classes) == 1:
        return _construct(classes[0], params)
    names = [c.info.name for c in classes]
    per_step: list[dict[str, Any]] = [{} for _ in classes]
    for key, value in params.items():
        prefix, _, param = key.rpartition(".")
        if prefix:
            if prefix not in names:
                raise ValueError(f"matcher {name!r}: parameter {key!r} names no step of {names}")
            targets = [i for i, n in enumerate(names) if n == prefix]
        else:
            targets = [i for i, c in enumerate(classes) if param in c._param_names()]
            if not targets:
                valid = {n: c._param_names() for n, c in zip(names, classes, strict=True)}
                raise ValueError(f"matcher {name!r}: no step takes parameter {key!r}; "
                                 f"valid: {valid}")
        for i in targets:
            per_step[i][param] = value
    return ChainedMatcher([_construct(c, p) for c, p in zip(classes, per_step, strict=True)])


def list_matchers(load: bool = False) -> list[dict[str, Any]]:
    """Every registered matcher: ``name, target, origin, available, problem`` (and ``info``).

    With ``load``, each available class is imported to fill ``info``.
    """
    return [{"name": e.name, "target": e.target, "origin": e.origin, "available": e.available,
             "problem": e.problem, "info": e.info} for e in REGISTRY.entries(load=load)]
