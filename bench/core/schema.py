"""What one configuration value must be (:class:`Key`), and the checks that say so.

The lowest layer of the configuration (standard library only): :mod:`shapebench.evaluation.config`
builds its tables from it, and components declare the types of their parameters with it
(``param_schema``), so that a configuration is checked when it loads or is planned.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


def did_you_mean(name: str, names: list[str]) -> str:
    """``" Did you mean 'a' or 'b'?"`` for close matches of ``name`` (empty if none)."""
    close = difflib.get_close_matches(name.lower(), names, n=3, cutoff=0.5)
    return f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""


class ConfigError(ValueError):
    """An invalid configuration (the message names the file and the key)."""


@dataclass(frozen=True)
class Key:
    """What one configuration value must be.

    ``kind`` is ``"int"``, ``"float"`` (an int is accepted), ``"bool"``, ``"str"`` (non-empty),
    ``"table"``, ``"list[str]"`` or ``"list[int]"``; booleans are never numbers. ``low``
    (inclusive) and ``above`` (exclusive) bound numbers; ``choices`` enumerates strings
    (each item, for lists); ``none`` lets the value be absent/``None``.
    """

    kind: str
    low: float | None = None
    above: float | None = None
    choices: tuple[str, ...] | None = None
    none: bool = False


_KIND_NAMES = {"int": "an integer", "float": "a number", "bool": "true or false",
               "str": "a non-empty string", "table": "a table", "list[str]": "a list of strings",
               "list[int]": "a list of integers", "list[table]": "a list of tables",
               "list[pair]": "a list of [source, target] pairs of names"}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def check_value(value: Any, key: Key, where: str, source: str) -> Any:
    """Check one value against its :class:`Key`; raise :class:`ConfigError` naming it."""
    def fail(rule: str) -> ConfigError:
        shown = repr(value) if len(repr(value)) <= 40 else f"a {type(value).__name__}"
        return ConfigError(f"{source}: {where} must be {rule}, got {shown}")

    if value is None:
        if key.none:
            return None
        raise fail(_KIND_NAMES[key.kind])
    kind = key.kind
    ok = {"int": _is_int(value),
          "float": _is_int(value) or isinstance(value, float),
          "bool": isinstance(value, bool),
          "str": isinstance(value, str) and bool(value.strip()),
          "table": isinstance(value, Mapping),
          "list[str]": isinstance(value, list) and all(
              isinstance(v, str) and v.strip() for v in value),
          "list[int]": isinstance(value, list) and all(map(_is_int, value)),
          "list[pair]": isinstance(value, list) and all(
              isinstance(v, (list, tuple)) and len(v) == 2
              and all(isinstance(x, str) and x.strip() for x in v) for v in value),
          "list[table]": isinstance(value, list) and all(
              isinstance(v, (Mapping, str)) for v in value)}[kind]
    if not ok:
        raise fail(_KIND_NAMES[kind])
    items = value if kind.startswith("list[") and kind not in ("list[table]", "list[pair]") \
        else [value]
    for item in items:
        if kind in ("int", "float", "list[int]"):
            if key.low is not None and item < key.low:
                raise fail(f"{_KIND_NAMES[kind]} >= {key.low:g}")
            if key.above is not None and item <= key.above:
                raise fail(f"{_KIND_NAMES[kind]} > {key.above:g}")
            if kind == "float" and item != item:
                raise fail("a number (not nan)")
        if key.choices is not None and item not in key.choices:
            raise ConfigError(f"{source}: {where} must be one of {list(key.choices)}, "
                              f"got {item!r}")
    return float(value) if kind == "float" else value


def check_table(mapping: Any, schema: Mapping[str, Key], where: str, source: str,
                required: tuple[str, ...] = ()) -> dict[str, Any]:
    """Check every key of a section against its schema; unknown keys are errors."""
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{source}: {where} must be a table, got {type(mapping).__name__}")
    unknown = sorted(set(mapping) - set(schema))
    if unknown:
        hint = "".join(did_you_mean(str(name), sorted(schema)) for name in unknown)
        raise ConfigError(f"{source}: unknown key(s) {unknown} in {where}; "
                          f"allowed: {sorted(schema)}.{hint}")
    for name in required:
        if name not in mapping:
            raise ConfigError(f"{source}: {where} needs a {name}")
    prefix = "" if where == "the top level" else f"{where}."
    return {name: check_value(value, schema[name], f"{prefix}{name}", source)
            for name, value in mapping.items()}
