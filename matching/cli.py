"""``shapebench matchers`` (list, info, check); ``shapebench match`` (one pair) is
:mod:`shapebench.match_cli`.

::

    shapebench matchers list                           # every registered matcher
    shapebench matchers info zoomout                   # metadata and parameters
    shapebench matchers check fmap+zoomout             # run the conformance suite
    shapebench matchers check my_pkg.mod:MyMatcher     # ... on a plugin class

Every subcommand takes ``--plugin module:Class`` (repeatable) to register a matcher class
for that run. Exit codes: 0 success, 1 a conformance check failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import sys

from shapebench.matching import registry

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


def _parse_params(items: list[str] | None) -> dict:
    from shapebench.descriptors.cli import parse_params

    return parse_params(items)


def _register_plugins(args: argparse.Namespace) -> None:
    for target in getattr(args, "plugin", None) or []:
        name = registry.register_plugin(target)
        logger.info("registered matcher %s as %r", target, name)


# -- matchers ------------------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    entries = registry.list_matchers(load=True)
    if args.json:
        _out(json.dumps([{k: v for k, v in e.items() if k != "info"}
                         | {"needs": list(e["info"].needs) if e["info"] else None,
                            "refiner": bool(e["info"].refiner) if e["info"] else None}
                         for e in entries], indent=2))
        return 0
    rows = []
    for e in entries:
        info = e["info"]
        rows.append([e["name"], e["origin"], "yes" if e["available"] else f"no ({e['problem']})",
                     ", ".join(info.needs) if info else "?",
                     "yes" if info and info.refiner else "no", info.summary if info else ""])
    header = ["name", "origin", "available", "needs", "refiner", "summary"]
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, ["-" * w for w in widths], *rows]:
        _out("  ".join(f"{str(c):<{w}}" for c, w in zip(r, widths, strict=True)).rstrip())
    _out("chain a matcher with refiners as 'a+zoomout'; plugins: 'module:Class'")
    return 0


def _info(args: argparse.Namespace) -> int:
    from shapebench.descriptors.cli import _parameters as parameters

    classes = registry.resolve_matcher(args.name)
    for cls in classes:
        info = cls.info
        _out(f"{info.name}: {cls.__module__}:{cls.__qualname__}")
        _out(f"  version     {info.version}")
        _out(f"  needs       {', '.join(info.needs) or '(nothing)'}")
        chain = f"yes (may follow another matcher: a+{info.name})"
        _out(f"  refiner     {chain if info.refiner else 'no'}")
        _out(f"  dense       {'yes' if info.dense else 'no (matches a subset of points)'}")
        _out(f"  parameters  {', '.join(parameters(cls)) or '(none)'}")
        if info.summary:
            _out(f"  summary     {info.summary}")
        if info.citation:
            _out(f"  citation    {info.citation}")
        doc = inspect.getdoc(cls)
        if doc:
            _out("")
            _out(doc)
    if len(classes) > 1:
        _out("")
        _out("chain parameters: 'step.param=value' (e.g. zoomout.k_end=100); a plain name goes "
             "to every step that takes it")
    return 0


def _check(args: argparse.Namespace) -> int:
    from shapebench.matching.conformance import check_matcher

    report = check_matcher(args.target, params=_parse_params(args.param), seed=args.seed)
    if args.json:
        _out(json.dumps({"target": report.target, "passed": report.passed, "results": [
            {"name": r.name, "status": r.status, "message": r.message,
             "seconds": round(r.seconds, 3)} for r in report.results]}, indent=2))
    else:
        _out(report.format_table())
    return 0 if report.passed else 1


def _guarded(func):
    """Turn registry, reader and parameter errors into a message and exit code 2."""
    from shapebench.plugins import PluginLoadError, UnknownPluginError

    def run(args: argparse.Namespace) -> int:
        try:
            _register_plugins(args)
            return func(args)
        except (UnknownPluginError, PluginLoadError, ImportError, KeyError, ValueError,
                TypeError, OSError) as exc:
            logger.debug("%s failed", func.__name__, exc_info=True)
            _err(f"error: {exc}")
            return 2

    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--plugin", action="append", metavar="MODULE:CLASS",
                        help="register a matcher class for this run (repeatable)")

    parser = subparsers.add_parser("matchers", help="list, inspect and check matchers",
                                   description="List, inspect and check matchers.")
    sub = parser.add_subparsers(dest="matchers_command", metavar="SUBCOMMAND", required=True)
    p = sub.add_parser("list", parents=[common], help="registered matchers")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_guarded(_list))
    p = sub.add_parser("info", parents=[common], help="metadata and parameters of one (or a chain)")
    p.add_argument("name", help="registry name, chain (a+zoomout) or module:Class")
    p.set_defaults(func=_guarded(_info))
    p = sub.add_parser("check", parents=[common], help="run the conformance suite")
    p.add_argument("target", help="registry name, chain or module:Class")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="matcher parameter")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_guarded(_check))
