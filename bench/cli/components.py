"""``shapebench list [KIND]``, ``shapebench new KIND NAME`` and ``shapebench check KIND NAME``.

One command line for the five component kinds (descriptor, matcher, metric, method,
dataset)::

    shapebench list                       # every registered component, kind by kind
    shapebench list matcher               # one kind (singular or plural)
    shapebench new metric my_metric       # a plugin package: entry point, tests, README, example
    shapebench check metric my_metric     # the kind's conformance suite
    shapebench check descriptor pkg.mod:MyDesc --quick

``shapebench descriptors list/check/new`` and ``shapebench matchers list/check`` are
aliases of these. Every subcommand takes ``--plugin module:Class`` (repeatable; any kind,
read from its base class). Exit codes: 0 success, 1 a conformance check failed, 2 bad
input (unknown kind or name, missing package, a plugin that does not import).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


def plugin_parent() -> argparse.ArgumentParser:
    """A parent parser with ``--plugin`` (for every subcommand that resolves names)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--plugin", action="append", metavar="MODULE:CLASS",
                        help="register a plugin of any kind for this command (repeatable); "
                             "MODULE may also be a path/to/file.py")
    return common


def register_from_args(args: argparse.Namespace) -> None:
    """Register the ``--plugin`` targets of a parsed command line."""
    from shapebench.kinds.table import register_plugin

    for target in getattr(args, "plugin", None) or []:
        kind, name = register_plugin(target)
        logger.info("registered %s %s as %r", kind, target, name)


def guarded(func):
    """Register ``--plugin`` targets, run ``func``; bad input becomes one line and exit 2."""
    from shapebench.core.plugins import PluginLoadError, UnknownPluginError

    def run(args: argparse.Namespace) -> int:
        try:
            register_from_args(args)
            return func(args)
        except (UnknownPluginError, PluginLoadError, ImportError, KeyError, ValueError,
                TypeError, OSError) as exc:
            logger.debug("%s failed", func.__name__, exc_info=True)
            _err(f"error: {exc}")
            return 2

    return run


def table(rows: list[list[Any]], header: list[str]) -> str:
    """A plain-text table, columns padded to their widest cell."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[Any]) -> str:
        return "  ".join(f"{str(c):<{w}}" for c, w in zip(cells, widths, strict=True)).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *map(line, rows)])


# -- info ------------------------------------------------------------------------------
def parameters(cls: type) -> list[str]:
    """``name=default`` of each constructor parameter (``(required)`` without a default)."""
    import inspect

    out = []
    for p in inspect.signature(cls.__init__).parameters.values():
        if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        out.append(f"{p.name}={'(required)' if p.default is p.empty else repr(p.default)}")
    return out


def print_component(cls: type, header: str, fields: list[tuple[str, Any]]) -> None:
    """What ``descriptors info`` / ``matchers info`` print: a header, the shared ``Info``
    fields around the kind's own ``fields``, the parameters and the class docstring."""
    import inspect

    info = cls.info
    rows = [("version", info.version), *fields,
            ("requires", ", ".join(info.requires) or "(nothing extra)"),
            ("parameters", ", ".join(parameters(cls)) or "(none)")]
    rows += [(label, value) for label, value in (("summary", info.summary),
                                                 ("citation", info.citation)) if value]
    _out(header)
    for label, value in rows:
        _out(f"  {label:<11} {value}")
    doc = inspect.getdoc(cls)
    if doc:
        _out("")
        _out(doc)


# -- list ------------------------------------------------------------------------------
def _listed(value: Any) -> Any:
    """An ``info`` field as a listing shows it (tuples as lists, columns by label)."""
    if isinstance(value, (tuple, list)):
        return [getattr(v, "label", v) for v in value]
    return value


def _extras(kind: str, name: str, info: Any) -> dict[str, Any]:
    """The kind's listing columns (:attr:`~shapebench.kinds.table.Kind.listing`; ``None``
    where ``info`` is unknown), and for a dataset whether its files are here."""
    from shapebench.kinds.table import get_kind

    row = {field: _listed(getattr(info, field)) if info else None
           for field in get_kind(kind).listing}
    if get_kind(kind).base is None:  # a dataset: files, not a class
        from shapebench.datasets.registry import locate_dataset

        found = locate_dataset(name)
        row["data"] = ("generated" if found.found and found.path is None
                       else ("found" if found.found else "missing"))
    return row


def component_rows(kind: str) -> list[dict[str, Any]]:
    """Every registered component of ``kind`` (imported to read its ``info``), as dicts."""
    from shapebench.kinds.table import get_kind

    spec = get_kind(kind)
    rows = []
    for entry in spec.registry.entries(load=True):
        info = spec.info_of(entry.name, entry.info)
        rows.append({"name": entry.name, "component": spec.name, "target": entry.target,
                     "origin": entry.origin, "available": entry.available,
                     "missing": list(entry.missing), "problem": entry.problem,
                     **_extras(spec.name, entry.name, info),
                     "version": getattr(info, "version", None),
                     "summary": getattr(info, "summary", "") or ""})
    return rows


def _cell(value: Any) -> str:
    if value is None:
        return "?"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, list):
        return ",".join(map(str, value)) or "-"
    return str(value)


def print_components(kind: str, as_json: bool = False) -> int:
    """Print the listing of one kind (a table, or JSON)."""
    rows = component_rows(kind)
    if as_json:
        _out(json.dumps(rows, indent=2))
        return 0
    extra = [k for k in rows[0] if k not in ("name", "component", "target", "origin",
                                             "available", "missing", "problem", "version",
                                             "summary")] if rows else []
    header = ["name", *extra, "version", "origin", "status"]
    _out(table([[r["name"], *(_cell(r[k]) for k in extra), _cell(r["version"]), r["origin"],
                 "ok" if r["available"] else r["problem"]] for r in rows], header))
    return 0


def _list(args: argparse.Namespace) -> int:
    from shapebench.kinds.table import KINDS, get_kind

    if args.kind:
        return print_components(get_kind(args.kind).name, args.json)
    if args.json:
        _out(json.dumps({k: component_rows(k) for k in KINDS}, indent=2))
        return 0
    for i, kind in enumerate(KINDS.values()):
        _out(("\n" if i else "") + f"{kind.plural} (entry points: {kind.registry.group})")
        print_components(kind.name)
    return 0


# -- new -------------------------------------------------------------------------------
def new_component(kind: str, args: argparse.Namespace) -> int:
    """Write a plugin package and say what to do next."""
    from shapebench.kinds.scaffold import scaffold_component

    root = scaffold_component(kind, args.name, args.dir, learned=getattr(args, "learned", False),
                              force=args.force)
    _out(f"wrote {root}")
    _out("next:")
    _out(f"  pip install -e {root}")
    _out(f"  shapebench check {kind} {args.name}")
    _out(f"  shapebench run --config {root / 'example.toml'} --out runs/{args.name}")
    return 0


def _new(args: argparse.Namespace) -> int:
    from shapebench.kinds.table import get_kind

    return new_component(get_kind(args.kind).name, args)


# -- check -----------------------------------------------------------------------------
def check(kind: str, args: argparse.Namespace) -> int:
    """Run a kind's conformance suite; print its table (or JSON); 0 passed, 1 failed."""
    from shapebench.evaluation.config import parse_params
    from shapebench.kinds.conformance import check_component

    resolve_target(kind, args.target)  # an unknown name is bad input (exit 2), not a failed check
    from shapebench.kinds.table import get_kind

    flags = {"quick": getattr(args, "quick", False),
             "use_conformance_params": not getattr(args, "defaults", False)}
    options = {k: v for k, v in flags.items() if k in get_kind(kind).suite_options}
    report = check_component(kind, args.target, params=parse_params(args.param), seed=args.seed,
                             **options)
    if args.json:
        _out(json.dumps(report.to_dict(), indent=2))
    else:
        _out(report.format_table())
    return 0 if report.passed else 1


def resolve_target(kind: str, target: str) -> None:
    """Raise the registry's error (did-you-mean) when ``target`` names no ``kind``."""
    from shapebench.kinds.table import get_kind

    get_kind(kind).check_name(target)


def _check(args: argparse.Namespace) -> int:
    from shapebench.kinds.table import get_kind

    return check(get_kind(args.kind).name, args)


def add_check_arguments(parser: argparse.ArgumentParser, descriptor: bool = True) -> None:
    """The arguments of ``check`` (``descriptor``: also --quick and --defaults)."""
    parser.add_argument("target", help="registry name, chain (matchers), module:Class or "
                                       "path/to/file.py:Class")
    parser.add_argument("--param", action="append", metavar="NAME=VALUE",
                        help="constructor parameter, a TOML value (repeatable)")
    if descriptor:
        parser.add_argument("--quick", action="store_true", help="descriptors: smaller test mesh")
        parser.add_argument("--defaults", action="store_true",
                            help="descriptors: start from the constructor defaults, not the "
                                 "class's conformance_params() (small training budgets)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print JSON")


def add_alias_commands(sub: argparse._SubParsersAction, kind: str, common: argparse.ArgumentParser,
                       list_func, info_func, check_func, name_help: str) -> None:
    """The ``list``, ``info`` and ``check`` subcommands of a kind's own command group
    (``shapebench descriptors ...``, ``shapebench matchers ...``), aliases of
    ``shapebench list/check KIND``."""
    p = sub.add_parser("list", parents=[common], help=f"registered {kind}s (= shapebench list {kind})")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=guarded(list_func))
    p = sub.add_parser("info", parents=[common], help="metadata and parameters of one")
    p.add_argument("name", help=name_help)
    p.set_defaults(func=guarded(info_func))
    p = sub.add_parser("check", parents=[common],
                       help=f"run the conformance suite (= shapebench check {kind})")
    from shapebench.kinds.table import get_kind

    add_check_arguments(p, descriptor=bool(get_kind(kind).suite_options))
    p.set_defaults(func=guarded(check_func))


def save_npy(path: str, array: Any) -> Path:
    """Write ``array`` to ``path`` as ``.npy`` exactly there (``np.save(path)`` would append
    ``.npy`` to another suffix), creating the folder; returns the path."""
    import numpy as np

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as handle:
        np.save(handle, array)
    return out


def add_new_arguments(parser: argparse.ArgumentParser, learned: bool = True) -> None:
    """The arguments of ``new`` (``learned``: also --learned, for descriptors)."""
    parser.add_argument("name", help="registry name (lower case, digits, underscores)")
    if learned:
        parser.add_argument("--learned", action="store_true",
                            help="descriptors: a learned one (fit/save/load)")
    parser.add_argument("--dir", default=".", help="parent folder (default: the current one)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing folder")


def register(subparsers: argparse._SubParsersAction) -> None:
    kinds = "descriptor, matcher, metric, method or dataset"
    common = plugin_parent()
    p = subparsers.add_parser("list", parents=[common], help="registered components of every kind",
                              description=f"Components registered as built-ins, entry points or "
                                          f"ad hoc; KIND: {kinds} (default: all).")
    p.add_argument("kind", nargs="?", help=kinds)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=guarded(_list))

    p = subparsers.add_parser("new", parents=[common], help="write a plugin package of any kind",
                              description="Write a plugin package (entry point, tests, README, "
                                          "example config) for a new component.")
    p.add_argument("kind", help=kinds)
    add_new_arguments(p)
    p.set_defaults(func=guarded(_new))

    p = subparsers.add_parser("check", parents=[common], help="run a kind's conformance suite",
                              description="Run the conformance suite of a component.")
    p.add_argument("kind", help=kinds)
    add_check_arguments(p)
    p.set_defaults(func=guarded(_check))
