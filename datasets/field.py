"""The field's benchmarks, one record each: ``datasets/benchmarks/<name>.toml``.

A record holds everything the tool knows of one benchmark of the field's table:

``name``, ``title``
    The registered dataset name (``"smal_r"``) and the release's name (``"SMAL_r"``,
    in recognition messages and the loaders' errors).
``column``
    The benchmark's place among the field table's columns (shown in this order).
``folders``
    The release folder's published names, searched under a data root.
``summary``, ``loader``, ``locate``
    The registry's one-line summary and the ``"module:function"`` targets of the loader
    (``loader(root=None, **options) -> Dataset``) and of ``locate(root) -> Path | None``
    (a ``path/to/file.py:function`` target works too).
``recognise``
    Optional: ``{ test = "module:predicate", reason = "...", order = N }``, a predicate on a
    folder that tells this benchmark's release layout from the others (tried in ``order``,
    before the folder's name and the shape count); ``count``: the shape count that names
    the release layout when nothing else does (FAUST_r 100, SCAPE_r 71).
``split``, ``pairs``
    The splits the loader offers (the default first) and the pair rule of its test pairs,
    as the loader's options and docstring define them.
``published``
    The field's published numbers on this benchmark, one inline table per row, with the
    keys of ``reports/references/published.toml`` (whose header says what each means and
    where the values come from) less ``benchmark``.

Adding a benchmark is its record and its loader's module: nothing else names it. A record
outside the package joins with :func:`add_record` (the dataset registry, layout
recognition, the published rows and the field table's columns read :func:`records`;
:func:`shapebench.datasets.registry.register_benchmark` adds one and registers its loader).
Only the standard library is imported here, so the lowest layers may read the records.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

KEYS = {"name", "title", "column", "folders", "summary", "loader", "locate", "recognise",
        "count", "split", "pairs", "published"}
REQUIRED = ("name", "title", "column", "folders", "summary", "loader", "locate")


class BenchmarkRecordError(ValueError):
    """A benchmark record is malformed (the message names the file and the key)."""


@dataclass(frozen=True)
class FieldBenchmark:
    """One benchmark of the field (see the module docstring for the keys)."""

    name: str
    title: str
    column: int
    folders: tuple[str, ...]
    summary: str
    loader: str
    locate: str
    recognise: dict[str, Any] | None = None
    count: int | None = None
    split: str = ""
    pairs: str = ""
    published: tuple[dict[str, Any], ...] = field(default=(), repr=False)
    source: str = ""


def parse_record(text: str, where: str) -> FieldBenchmark:
    """One record from its TOML ``text``; ``where`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BenchmarkRecordError(f"{where}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - KEYS)
    if unknown:
        raise BenchmarkRecordError(f"{where}: unknown keys {unknown} (keys: {sorted(KEYS)})")
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise BenchmarkRecordError(f"{where}: missing {missing}")
    for key in ("loader", "locate"):
        if ":" not in str(data[key]):
            raise BenchmarkRecordError(f"{where}: {key} must be a 'module:function' target, "
                                       f"got {data[key]!r}")
    recognise = data.get("recognise")
    if recognise is not None and not {"test", "reason", "order"} <= set(recognise):
        raise BenchmarkRecordError(f"{where}: recognise needs test, reason and order")
    published = tuple(dict(row) for row in data.get("published", ()))
    for i, row in enumerate(published):
        if "benchmark" in row:
            raise BenchmarkRecordError(f"{where}: published row {i} names a benchmark; a "
                                       "record's rows are its own benchmark's")
    return FieldBenchmark(
        name=str(data["name"]), title=str(data["title"]), column=int(data["column"]),
        folders=tuple(str(f) for f in data["folders"]), summary=str(data["summary"]),
        loader=str(data["loader"]), locate=str(data["locate"]), recognise=recognise,
        count=None if data.get("count") is None else int(data["count"]),
        split=str(data.get("split", "")), pairs=str(data.get("pairs", "")),
        published=published, source=where)


def _builtin_records() -> list[FieldBenchmark]:
    folder = resources.files("shapebench.datasets") / "benchmarks"
    return [parse_record(entry.read_text(encoding="utf-8"), f"benchmarks/{entry.name}")
            for entry in sorted(folder.iterdir(), key=lambda e: e.name)
            if entry.name.endswith(".toml")]


_RECORDS: dict[str, FieldBenchmark] = {}


def records() -> dict[str, FieldBenchmark]:
    """Every benchmark record, ``name -> record``, in field-table column order."""
    if not _RECORDS:
        for record in _builtin_records():
            _add(record)
    return dict(sorted(_RECORDS.items(), key=lambda item: (item[1].column, item[0])))


def _add(record: FieldBenchmark) -> None:
    if record.name in _RECORDS and _RECORDS[record.name].source != record.source:
        raise BenchmarkRecordError(f"{record.source}: benchmark {record.name!r} is already "
                                   f"recorded in {_RECORDS[record.name].source}")
    _RECORDS[record.name] = record


def add_record(path: str | os.PathLike) -> FieldBenchmark:
    """Add the record at ``path`` (a ``.toml`` file) to the field's benchmarks; return it.
    Its ``loader`` / ``locate`` may be ``path/to/file.py:function`` targets (relative paths
    are taken from the record's folder). The dataset registry's
    :func:`~shapebench.datasets.registry.register_benchmark` also registers its loader."""
    path = Path(path)
    record = parse_record(path.read_text(encoding="utf-8"), str(path))
    targets = {}
    for key in ("loader", "locate"):
        module, _, attr = getattr(record, key).rpartition(":")
        if module.endswith(".py") and not Path(module).is_absolute():
            module = str((path.parent / module).resolve())
        targets[key] = f"{module}:{attr}"
    record = replace(record, **targets)
    records()  # the built-ins first
    _add(record)
    return record


def field_benchmarks() -> tuple[str, ...]:
    """The field's benchmark names, in column order."""
    return tuple(records())


__all__ = ["BenchmarkRecordError", "FieldBenchmark", "add_record", "field_benchmarks",
           "parse_record", "records"]
