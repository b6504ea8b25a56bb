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
    from shapebench.config import parse_params

    return parse_params(items)


# -- matchers ------------------------------------------------------------------------
def _list(args: argparse.Namespace) -> int:
    from shapebench.components_cli import print_components

    code = print_components("matcher", args.json)
    if not args.json:
        _out("chain a matcher with refiners as 'a+zoomout'; plugins: 'module:Class'")
    return code


def _info(args: argparse.Namespace) -> int:
    from shapebench.components_cli import print_component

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
    from shapebench.components_cli import check

    return check("matcher", args)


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


def register(subparsers: argparse._SubParsersAction) -> None:
    from shapebench.components_cli import add_check_arguments, guarded, plugin_parent

    common = plugin_parent()

    parser = subparsers.add_parser("matchers", help="list, inspect and check matchers",
                                   description="List, inspect and check matchers.")
    sub = parser.add_subparsers(dest="matchers_command", metavar="SUBCOMMAND", required=True)
    p = sub.add_parser("list", parents=[common], help="registered matchers "
                       "(= shapebench list matcher)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=guarded(_list))
    p = sub.add_parser("info", parents=[common], help="metadata and parameters of one (or a chain)")
    p.add_argument("name", help="registry name, chain (a+zoomout) or module:Class")
    p.set_defaults(func=guarded(_info))
    p = sub.add_parser("check", parents=[common], help="run the conformance suite "
                       "(= shapebench check matcher)")
    add_check_arguments(p, descriptor=False)
    p.set_defaults(func=guarded(_check))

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
    p.set_defaults(func=guarded(_match))
