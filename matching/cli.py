"""``shapebench matchers`` (list, info, check) and ``shapebench match`` (one pair).

::

    shapebench matchers list                           # every registered matcher
    shapebench matchers info zoomout                   # metadata and parameters
    shapebench matchers check fmap+zoomout             # run the conformance suite
    shapebench matchers check my_pkg.mod:MyMatcher     # ... on a plugin class
    shapebench match A.off B.off --descriptor wks --matcher fmap+zoomout --out map.npy \\
        [--param zoomout.k_end=100] [--gt-a A.vts --gt-b B.vts --index-base 1]

``match`` writes ``(n_vertices_A,) int64``: the 0-based target vertex of every vertex of
A (``-1`` where a sparse matcher left one unmatched). With ground truth (``--gt-a``,
``--gt-b``: row ``k`` of each is the vertex of template point ``k``) it also prints the
mean geodesic error, normalised by ``sqrt(area(B))`` and by B's geodesic diameter, and the
fraction of points within 0.05, with the geodesic solver that measured them.

Every subcommand takes ``--plugin module:Class`` (repeatable) to register a matcher class
for that run. Exit codes: 0 success, 1 a conformance check failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import inspect
import json
import logging
import sys
from pathlib import Path

import numpy as np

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


# -- match ---------------------------------------------------------------------------
def _errors_report(point_map: np.ndarray, shape_a, shape_b, args) -> list[str]:
    from shapebench.datasets.base import template_pairs
    from shapebench.datasets.vts import read_vts
    from shapebench.geometry.geodesics import GeodesicSolver, geodesic_diameter
    from shapebench.matching.geodesic_error import geodesic_error

    ta = read_vts(args.gt_a, args.index_base, n_vertices=shape_a.n_vertices)
    tb = read_vts(args.gt_b, args.index_base, n_vertices=shape_b.n_vertices)
    if ta.size != tb.size:
        raise ValueError(f"{args.gt_a} has {ta.size} rows, {args.gt_b} has {tb.size}: ground "
                         "truth files must list the same template points")
    pairs = template_pairs(ta, tb)
    if not len(pairs):
        raise ValueError(f"{args.gt_a}, {args.gt_b}: no template point present in both")
    src, gt = pairs[:, 0], pairs[:, 1]
    predicted = point_map[src]
    result = GeodesicSolver(shape_b, method=args.geodesic_method).distances(gt)
    lines = [f"ground truth: {len(pairs)} points; geodesics: {result.solver}"]
    norms = {"sqrt_area": float(np.sqrt(shape_b.area)),
             "geodesic_diameter": float(geodesic_diameter(shape_b, method=args.geodesic_method))}
    for name, value in norms.items():
        res = geodesic_error(predicted, gt, result.distances, value, normalization=name,
                             geodesic_solver=result.solver)
        finite = np.isfinite(res.errors)
        lines.append(f"  mean error / {name:<17} {np.mean(res.errors[finite]):.4f}   "
                     f"<= 0.05: {np.mean(res.errors <= 0.05):.1%}"
                     + (f"   ({(~finite).sum()} unmatched)" if (~finite).any() else ""))
    return lines


def _match(args: argparse.Namespace) -> int:
    from shapebench.descriptors.registry import make_descriptor
    from shapebench.geometry.io import read_mesh
    from shapebench.matching.base import MatchInput

    matcher = registry.make_matcher(args.matcher, **_parse_params(args.param))
    shape_a, shape_b = read_mesh(args.a), read_mesh(args.b)
    da = db = None
    if "descriptors" in matcher.info.needs:
        descriptor = make_descriptor(args.descriptor, **_parse_params(args.descriptor_param))
        if args.weights:
            descriptor = descriptor.load(args.weights)
        elif descriptor.info.learned:
            _err(f"error: descriptor {args.descriptor} is learned: pass --weights FILE")
            return 2
        da, db = descriptor.compute_cached(shape_a), descriptor.compute_cached(shape_b)
    corr = matcher.match(MatchInput(shape_a, da), MatchInput(shape_b, db), seed=args.seed)
    point_map = corr.as_point_map(shape_a.n_vertices)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "wb") as handle:  # np.save(path) would append ".npy" to other names
        np.save(handle, point_map)
    _out(f"{matcher.info.name}: {shape_a.name} ({shape_a.n_vertices} vertices) -> {shape_b.name} "
         f"({shape_b.n_vertices}); {int((point_map >= 0).sum())} matched; wrote {out}")
    if args.gt_a or args.gt_b:
        if not (args.gt_a and args.gt_b):
            raise ValueError("give both --gt-a and --gt-b")
        for line in _errors_report(point_map, shape_a, shape_b, args):
            _out(line)
    return 0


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

    p = subparsers.add_parser("match", parents=[common], help="match one pair of meshes",
                              description="Match mesh A to mesh B; write A's point map (.npy).")
    p.add_argument("a", help="source mesh (.off, .obj, .ply, ...)")
    p.add_argument("b", help="target mesh")
    p.add_argument("--descriptor", default="wks", help="registry name or module:Class (default wks)")
    p.add_argument("--descriptor-param", action="append", metavar="NAME=VALUE",
                   help="descriptor parameter (repeatable)")
    p.add_argument("--weights", help="learned descriptors: file written by save()")
    p.add_argument("--matcher", default="fmap+zoomout",
                   help="registry name, chain or module:Class (default fmap+zoomout)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="matcher parameter (repeatable; 'zoomout.k_end=100' for one step of a chain)")
    p.add_argument("--out", required=True, help="output .npy: (n_vertices_A,) int64")
    p.add_argument("--gt-a", help="ground truth of A (.vts: row k = vertex of template point k)")
    p.add_argument("--gt-b", help="ground truth of B")
    p.add_argument("--index-base", type=int, default=1, help="0 or 1: how the .vts files count")
    p.add_argument("--geodesic-method", default="fmm", help="geodesic solver for the errors")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_guarded(_match))
