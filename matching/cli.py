"""``shapebench matchers`` (list, info, check); ``shapebench match`` (one pair) is
:mod:`shapebench.cli.match`.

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
import logging
import sys

from shapebench.matching import registry

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


def _parse_params(items: list[str] | None) -> dict:
    from shapebench.evaluation.config import parse_params

    return parse_params(items)


# -- matchers ------------------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    from shapebench.cli.components import print_components

    code = print_components("matcher", args.json)
    if not args.json:
        _out("chain a matcher with refiners as 'a+zoomout'; plugins: 'module:Class'")
    return code


def _info(args: argparse.Namespace) -> int:
    from shapebench.cli.components import print_component

    classes = registry.resolve_matcher(args.name)
    for cls in classes:
        info = cls.info
        chain = f"yes (may follow another matcher: a+{info.name})"
        print_component(cls, f"{info.name}: {cls.__module__}:{cls.__qualname__}",
                        [("needs", ", ".join(info.needs) or "(nothing)"),
                         ("refiner", chain if info.refiner else "no"),
                         ("dense", "yes" if info.dense else "no (matches a subset of points)")])
    if len(classes) > 1:
        _out("")
        _out("chain parameters: 'step.param=value' (e.g. zoomout.k_end=100); a plain name goes "
             "to every step that takes it")
    return 0


def _check(args: argparse.Namespace) -> int:
    from shapebench.cli.components import check

    return check("matcher", args)




def register(subparsers: argparse._SubParsersAction) -> None:
    from shapebench.cli.components import add_alias_commands, plugin_parent

    common = plugin_parent()

    parser = subparsers.add_parser("matchers", help="list, inspect and check matchers",
                                   description="List, inspect and check matchers.")
    sub = parser.add_subparsers(dest="matchers_command", metavar="SUBCOMMAND", required=True)
    add_alias_commands(sub, "matcher", common, _list, _info, _check,
                       name_help="registry name, chain (a+zoomout) or module:Class")

