"""``shapebench descriptors``: list, inspect, check, scaffold and compute descriptors.

::

    shapebench descriptors list                      # every registered descriptor
    shapebench descriptors info hks                  # metadata and parameters
    shapebench descriptors check hks                 # run the conformance suite
    shapebench descriptors check my_pkg.mod:MyDesc   # ... on a class given as module:Class
    shapebench descriptors new my_desc [--learned]   # write a plugin package
    shapebench descriptors compute hks mesh.off --out hks.npy --param k=100

``--param NAME=VALUE`` values are TOML (``100``, ``0.5``, ``true``, ``[1, 2]``, ``"a b"``;
a bare word is a string), the same grammar as ``shapebench run --param``.

Every subcommand takes ``--plugin module:Class`` (repeatable) to register a class ad hoc
for that run. Exit codes: 0 success, 1 a conformance check failed, 2 bad input (unknown
descriptor, missing package, unreadable mesh).
"""

from __future__ import annotations

import argparse
import logging
import sys

from shapebench.cli.components import (
    add_alias_commands,
    add_new_arguments,
    guarded,
    plugin_parent,
    print_component,
    save_npy,
)
from shapebench.descriptors import registry
from shapebench.evaluation.config import parse_params  # noqa: F401  (the one --param grammar, public here)

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


# -- subcommands -----------------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    from shapebench.cli.components import print_components

    return print_components("descriptor", args.json)


def _info(args: argparse.Namespace) -> int:
    name, target, origin = registry.resolve(args.name)
    entry = registry.describe(name, target, origin, load=True)
    if entry.info is None:
        _out(f"{entry.name}: {entry.target} ({entry.origin})")
        _out(f"  status      {'ok' if entry.available else entry.problem}")
        return 0 if entry.available else 2
    info = entry.info
    print_component(registry.get_descriptor_class(target, check_requirements=False),
                    f"{entry.name}: {entry.target} ({entry.origin})",
                    [("status", "ok" if entry.available else entry.problem),
                     ("kind", info.kind), ("learned", "yes" if info.learned else "no"),
                     ("invariances", ", ".join(info.invariances) or "(none)")])
    return 0


def _check(args: argparse.Namespace) -> int:
    from shapebench.cli.components import check

    return check("descriptor", args)


def _new(args: argparse.Namespace) -> int:
    from shapebench.cli.components import new_component

    return new_component("descriptor", args)


def _compute(args: argparse.Namespace) -> int:

    from shapebench.geometry.io import read_mesh

    params = parse_params(args.param)
    descriptor = registry.make_descriptor(args.name, **params)
    if args.weights:
        descriptor = descriptor.load(args.weights)  # parameters come from the file
    elif descriptor.info.learned:
        _err(f"{args.name} is learned: pass --weights FILE (written by its save())")
        return 2
    shape = read_mesh(args.mesh)
    if args.no_cache:
        X = descriptor.compute(shape)
    else:
        X = descriptor.compute_cached(shape)
    out = save_npy(args.out, X)
    _out(f"{args.name}: {shape.name} ({shape.n_vertices} vertices) -> {out} "
         f"{X.shape} {X.dtype}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "descriptors", help="list, inspect, check, scaffold and compute descriptors",
        description="Descriptors registered as built-ins, as installed plugins (entry point "
                    "group 'shapebench.descriptors') or ad hoc with --plugin module:Class.")
    sub = parser.add_subparsers(dest="descriptors_command", metavar="ACTION")
    common = plugin_parent()

    add_alias_commands(sub, "descriptor", common, _list, _info, _check,
                       name_help="registry name or module:Class")

    p = sub.add_parser("new", parents=[common], help="write a descriptor plugin package "
                       "(= shapebench new descriptor)")
    add_new_arguments(p)
    p.set_defaults(func=guarded(_new))

    p = sub.add_parser("compute", parents=[common], help="compute a descriptor for one mesh")
    p.add_argument("name", help="registry name or module:Class")
    p.add_argument("mesh", help="mesh file (.off, .obj, .ply, ...)")
    p.add_argument("--out", required=True, help="output .npy, (n_vertices, d) float32")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="constructor parameter (repeatable)")
    p.add_argument("--weights", help="learned descriptors: file written by save()")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.set_defaults(func=guarded(_compute))

    parser.set_defaults(func=lambda args: (parser.print_help(), 0)[1])
