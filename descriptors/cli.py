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
import inspect
import json
import logging
import sys
from pathlib import Path

from shapebench.config import parse_params  # the one --param grammar (TOML values)
from shapebench.descriptors import registry

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def _err(text: str) -> None:
    sys.stderr.write(text + "\n")


def _register_plugins(args: argparse.Namespace) -> None:
    for target in getattr(args, "plugin", None) or []:
        name = registry.register_plugin(target)
        logger.info("registered %s as %r", target, name)


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(f"{str(c):<{w}}" for c, w in zip(cells, widths, strict=True)).rstrip()

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *map(line, rows)])


# -- subcommands -----------------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    entries = registry.list_descriptors(load=True)
    if args.json:
        payload = [{"name": e.name, "target": e.target, "origin": e.origin,
                    "available": e.available, "missing": list(e.missing), "problem": e.problem,
                    "kind": e.info.kind if e.info else None,
                    "learned": e.info.learned if e.info else None,
                    "version": e.info.version if e.info else None} for e in entries]
        _out(json.dumps(payload, indent=2))
        return 0
    rows = []
    for e in entries:
        info = e.info
        rows.append([e.name, info.kind if info else "?", ("yes" if info.learned else "no")
                     if info else "?", info.version if info else "?", e.origin,
                     "ok" if e.available else e.problem])
    _out(_table(rows, ["name", "kind", "learned", "version", "origin", "status"]))
    return 0


def _parameters(cls: type) -> list[str]:
    sig = inspect.signature(cls.__init__)
    out = []
    for p in sig.parameters.values():
        if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        default = "(required)" if p.default is p.empty else repr(p.default)
        out.append(f"{p.name}={default}")
    return out


def _info(args: argparse.Namespace) -> int:
    name, target, origin = registry.resolve(args.name)
    entry = registry.describe(name, target, origin, load=True)
    _out(f"{entry.name}: {entry.target} ({entry.origin})")
    _out(f"  status      {'ok' if entry.available else entry.problem}")
    if entry.info is None:
        return 0 if entry.available else 2
    cls = registry.get_descriptor_class(target, check_requirements=False)
    info = entry.info
    _out(f"  kind        {info.kind}")
    _out(f"  version     {info.version}")
    _out(f"  learned     {'yes' if info.learned else 'no'}")
    _out(f"  invariances {', '.join(info.invariances) or '(none)'}")
    _out(f"  requires    {', '.join(info.requires) or '(nothing extra)'}")
    _out(f"  parameters  {', '.join(_parameters(cls)) or '(none)'}")
    if info.summary:
        _out(f"  summary     {info.summary}")
    if info.citation:
        _out(f"  citation    {info.citation}")
    doc = inspect.getdoc(cls)
    if doc:
        _out("")
        _out(doc)
    return 0


def _check(args: argparse.Namespace) -> int:
    from shapebench.testing import check_descriptor

    report = check_descriptor(args.target, params=parse_params(args.param), quick=args.quick,
                              seed=args.seed, use_conformance_params=not args.defaults)
    if args.json:
        _out(json.dumps({"target": report.target, "passed": report.passed, "results": [
            {"name": r.name, "status": r.status, "message": r.message,
             "seconds": round(r.seconds, 3)} for r in report.results]}, indent=2))
    else:
        _out(report.format_table())
    return 0 if report.passed else 1


def _new(args: argparse.Namespace) -> int:
    from shapebench.descriptors.scaffold import scaffold_plugin

    root = scaffold_plugin(args.name, args.dir, learned=args.learned, force=args.force)
    _out(f"wrote {root}")
    _out("next:")
    _out(f"  pip install -e {root}")
    _out(f"  shapebench descriptors check {args.name}")
    _out(f"  pytest {root / 'tests'}")
    return 0


def _compute(args: argparse.Namespace) -> int:
    import numpy as np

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
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as handle:  # np.save(path) would append ".npy" to other names
        np.save(handle, X)
    _out(f"{args.name}: {shape.name} ({shape.n_vertices} vertices) -> {out} "
         f"{X.shape} {X.dtype}")
    return 0


def _guarded(func):
    """Turn the registry's and readers' errors into a message and exit code 2."""

    def run(args: argparse.Namespace) -> int:
        try:
            _register_plugins(args)
            return func(args)
        except (registry.UnknownDescriptorError, registry.DescriptorLoadError, ValueError,
                TypeError, OSError) as exc:
            logger.debug("descriptors %s failed", args.descriptors_command, exc_info=True)
            _err(f"error: {exc}")
            return 2

    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "descriptors", help="list, inspect, check, scaffold and compute descriptors",
        description="Descriptors registered as built-ins, as installed plugins (entry point "
                    "group 'shapebench.descriptors') or ad hoc with --plugin module:Class.")
    sub = parser.add_subparsers(dest="descriptors_command", metavar="ACTION")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--plugin", action="append", metavar="MODULE:CLASS",
                        help="register a descriptor class for this run (repeatable); "
                             "MODULE may also be a path/to/file.py")

    p = sub.add_parser("list", parents=[common], help="registered descriptors")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_guarded(_list))

    p = sub.add_parser("info", parents=[common], help="metadata and parameters of one")
    p.add_argument("name", help="registry name or module:Class")
    p.set_defaults(func=_guarded(_info))

    p = sub.add_parser("check", parents=[common], help="run the conformance suite")
    p.add_argument("target", help="registry name or module:Class")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="constructor parameter (repeatable)")
    p.add_argument("--quick", action="store_true", help="smaller test mesh")
    p.add_argument("--defaults", action="store_true",
                   help="start from the constructor defaults, not the class's "
                        "conformance_params() (small training budgets)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_guarded(_check))

    p = sub.add_parser("new", parents=[common], help="write a descriptor plugin package")
    p.add_argument("name", help="descriptor name (lower case, digits, underscores)")
    p.add_argument("--learned", action="store_true", help="a learned descriptor (fit/save/load)")
    p.add_argument("--dir", default=".", help="parent folder (default: the current one)")
    p.add_argument("--force", action="store_true", help="overwrite an existing folder")
    p.set_defaults(func=_guarded(_new))

    p = sub.add_parser("compute", parents=[common], help="compute a descriptor for one mesh")
    p.add_argument("name", help="registry name or module:Class")
    p.add_argument("mesh", help="mesh file (.off, .obj, .ply, ...)")
    p.add_argument("--out", required=True, help="output .npy, (n_vertices, d) float32")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="constructor parameter (repeatable)")
    p.add_argument("--weights", help="learned descriptors: file written by save()")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.set_defaults(func=_guarded(_compute))

    parser.set_defaults(func=lambda args: (parser.print_help(), 0)[1])
