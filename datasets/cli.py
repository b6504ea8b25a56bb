"""``shapebench datasets list``, ``info NAME`` and ``inspect ROOT``.

``list`` shows every registered dataset, its summary and whether its files were found
(under ``--data-root``, else ``$SHAPEBENCH_DATA``). ``info`` loads one dataset and shows
its shape and vertex counts, groups, splits and published pairs. ``inspect`` shows what a
loader (``--loader``, default ``folder``) would load from a folder, without computing
anything (:mod:`shapebench.datasets.inspect`). Loader options are given as
``-o key=value`` (values are read as JSON when they parse, e.g. ``-o index_base=0``,
``-o symmetric=false``, ``-o 'mesh_dirs={"train": "shapes_train"}'``, else as strings).

Every command that reads data takes ``--data-root`` (``--root`` is kept as a hidden
alias), like ``shapebench run``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from shapebench.datasets.base import DatasetError
from shapebench.geometry.jsonable import jsonable


def _parse_options(items: list[str] | None) -> dict[str, Any]:
    options: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"shapebench datasets: option {item!r} is not key=value")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    return options


def _list(args: argparse.Namespace) -> int:
    from shapebench.datasets.registry import list_datasets

    rows = list_datasets(args.data_root)
    if args.json:
        sys.stdout.write(json.dumps([row.__dict__ for row in rows], indent=2) + "\n")
        return 0
    width = max(len(row.name) for row in rows)
    for row in rows:
        status = "found" if row.found else "missing"
        where = row.path or row.note
        sys.stdout.write(f"{row.name:<{width}}  {status:<7}  {row.summary}\n")
        if where:
            sys.stdout.write(f"{'':<{width}}           {where}\n")
    return 0


def _info(args: argparse.Namespace) -> int:
    from shapebench.datasets.registry import load_dataset

    options = _parse_options(args.option)
    try:
        dataset = load_dataset(args.name, root=args.data_root, **options)
    except (DatasetError, KeyError, ValueError, TypeError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        sys.stderr.write(f"shapebench datasets info: {message}\n")
        return 2
    summary = dataset.summary()
    if args.json:
        sys.stdout.write(json.dumps(jsonable(summary), indent=2) + "\n")
        return 0
    lo, hi = summary["vertices"]
    lines = [
        f"{summary['name']}  ({summary['root']})",
        f"  shapes           {summary['shapes']}  ({lo}-{hi} vertices)",
        f"  template points  {', '.join(map(str, summary['template_points']))}",
        f"  symmetric map    {summary['symmetric']} of {summary['shapes']} shapes",
        "  groups           " + ", ".join(f"{g} {n}" for g, n in summary["groups"].items()),
        "  splits           " + ", ".join(f"{s} {n}" for s, n in summary["splits"].items()),
        "  templates        " + (", ".join(f"{t} {n}" for t, n in summary["templates"].items())
                                 if len(summary["templates"]) <= 6 else
                                 f"{len(summary['templates'])} (one per shape)"),
        f"  published pairs  {summary['test_pairs']}",
    ]
    if summary["template_links"]:
        lines.append(f"  template links   {summary['template_links']} (ground truth across "
                     f"templates; pairs scored: {summary['pair_scope']})")
    if not dataset.test_pairs:
        test = len(dataset.all_pairs("test")) if dataset.splits.get("test") else 0
        scope = "same template" if dataset.pair_scope == "template" else "linked"
        lines.append(f"  test-split pairs {test} (ordered, {scope})")
    lines.append("  loader options   " + json.dumps(jsonable(summary["info"])))
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from shapebench.datasets.inspect import format_inspection, inspect_dataset

    options = _parse_options(args.option)
    try:
        report = inspect_dataset(args.root_dir, args.loader, **options)
    except KeyError as exc:
        sys.stderr.write(f"shapebench datasets inspect: {exc.args[0] if exc.args else exc}\n")
        return 2
    if args.json:
        sys.stdout.write(json.dumps(jsonable(report), indent=2) + "\n")
    else:
        sys.stdout.write(format_inspection(report))
    return 0 if report["dataset"] is not None else 1


def add_data_root(parser: argparse.ArgumentParser, help: str) -> None:
    """``--data-root`` (and the hidden alias ``--root``), stored as ``args.data_root``."""
    parser.add_argument("--data-root", dest="data_root", help=help)
    parser.add_argument("--root", dest="data_root", help=argparse.SUPPRESS)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("datasets", help="list datasets and show their contents")
    commands = parser.add_subparsers(dest="datasets_command", metavar="COMMAND")
    parser.set_defaults(func=lambda args: (parser.print_help(), 0)[1])

    listing = commands.add_parser("list", help="every registered dataset and whether it is found")
    add_data_root(listing, "data folder (default: $SHAPEBENCH_DATA)")
    listing.add_argument("--json", action="store_true", help="print JSON")
    listing.set_defaults(func=_list)

    info = commands.add_parser("info", help="counts, splits and pairs of one dataset")
    info.add_argument("name", help="dataset name (see 'shapebench datasets list')")
    add_data_root(info, "data folder (default: $SHAPEBENCH_DATA)")
    info.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                      help="loader option, repeatable (e.g. -o split=ren)")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_info)

    inspect = commands.add_parser(
        "inspect", help="what a loader would load from a folder (nothing is computed)")
    inspect.add_argument("root_dir", metavar="ROOT", help="the dataset folder")
    inspect.add_argument("--loader", default=None,
                         help="registered dataset / loader name (default: the benchmark the "
                              "folder's layout is the release of, else folder)")
    inspect.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                         help="loader option, repeatable (e.g. -o mesh_dirs=shapes_test)")
    inspect.add_argument("--json", action="store_true", help="print JSON")
    inspect.set_defaults(func=_inspect)
