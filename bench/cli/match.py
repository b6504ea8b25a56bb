"""``shapebench match``: match one pair of meshes and, with ground truth, score it as the
runner scores a pair.

::

    shapebench match A.off B.off --descriptor wks --matcher fmap+zoomout --out map.npy \\
        [--param zoomout.k_end=100] [--gt-a A.vts --gt-b B.vts --index-base 1]

``match`` writes ``(n_vertices_A,) int64``: the 0-based target vertex of every vertex of
A (``-1`` where a sparse matcher left one unmatched). With ground truth (``--gt-a``,
``--gt-b``: row ``k`` of each is the vertex of template point ``k``) it scores the map
through the runner's own pipeline: a :class:`~shapebench.evaluation.pair.Pair` with its query
points (at most ``--max-queries`` ground-truth points, farthest-point sampled with
``--seed``, as in a run's cell), the geodesic rows of the ground-truth targets cached on
disk by the mesh's content hash (a second call, or a run over the same pair, reuses them),
and the ``geodesic_error`` metric. It prints the mean geodesic error, normalised by
``sqrt(area(B))`` and by B's geodesic diameter, the fraction of points within 0.05, and
the geodesic solver. The ``.vts`` files' index base is checked against the data as the
dataset loaders check it (:func:`~shapebench.datasets.vts.check_index_base_of_files`):
a wrong ``--index-base`` is an error, not a map shifted by one vertex.

Exit codes: 0 success, 2 bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")


def ground_truth_records(args: argparse.Namespace, shape_a, shape_b):
    """The two meshes as dataset records with the ground truth of ``--gt-a``/``--gt-b``."""
    from shapebench.datasets.base import MeshRecord
    from shapebench.datasets.vts import check_index_base_of_files, read_vts

    ta = read_vts(args.gt_a, args.index_base, n_vertices=shape_a.n_vertices)
    tb = read_vts(args.gt_b, args.index_base, n_vertices=shape_b.n_vertices)
    if ta.size != tb.size:
        raise ValueError(f"{args.gt_a} has {ta.size} rows, {args.gt_b} has {tb.size}: ground "
                         "truth files must list the same template points")
    check_index_base_of_files([Path(args.gt_a), Path(args.gt_b)], [ta, tb],
                              [shape_a.n_vertices, shape_b.n_vertices], args.index_base)
    return (MeshRecord(shape_a.name or "A", shape_a, ta, template="match"),
            MeshRecord(shape_b.name or "B", shape_b, tb, template="match"))


def score_point_map(point_map: np.ndarray, record_a, record_b, *, geodesic_method: str,
                    max_queries: int, seed: int) -> tuple[list[dict], Any, Any]:
    """Score ``point_map`` (``(n_vertices_A,) int64``) as a run's match cell scores a pair.

    Returns the ``geodesic_error`` metric's score rows, the pair's
    :class:`~shapebench.evaluation.timings.Timings` and the :class:`~shapebench.evaluation.pair.Pair`.
    """
    from shapebench.evaluation.builtin_metrics import GeodesicError
    from shapebench.evaluation.cell import correspondence_at_queries
    from shapebench.evaluation.pair import Pair
    from shapebench.evaluation.timings import Timings

    timings = Timings()
    pair = Pair(record_a, record_b, geodesic_method, timings, max_queries=max_queries, seed=seed)
    correspondence = correspondence_at_queries(pair, point_map)  # the cell's score stage
    metric = GeodesicError()
    metric.update(pair, correspondence)
    return metric.compute()["scores"], timings, pair


#: Bump when what a cached point map depends on changes outside the hashed sources.
MAP_CACHE_VERSION = 1


def _code_hash(matcher) -> str:
    """A hash of the code a point map depends on: shapebench's geometry and matching
    modules and the source file of every matcher class in the chain (plugins included),
    so an edited matcher never serves a stale map."""
    import hashlib
    import inspect

    from shapebench import geometry, matching

    files = {path for package in (geometry, matching)
             for path in Path(package.__file__).parent.glob("*.py")}
    for step in getattr(matcher, "steps", [matcher]):
        try:
            files.add(Path(inspect.getfile(type(step))))
        except (TypeError, OSError):  # defined interactively: no file, no cache
            return ""
    digest = hashlib.sha256()
    for path in sorted(files):
        digest.update(str(path.name).encode() + path.read_bytes())
    return digest.hexdigest()[:24]


def _array_hash(values: np.ndarray | None) -> str | None:
    import hashlib

    if values is None:
        return None
    values = np.ascontiguousarray(values)
    return hashlib.sha256(str((values.shape, values.dtype.str)).encode() + values.tobytes()
                          ).hexdigest()[:24]


def point_map_cached(matcher, shape_a, shape_b, da, db, seed: int, use_cache: bool = True
                     ) -> np.ndarray:
    """``matcher``'s point map of A -> B, ``(n_vertices_A,) int64``, cached on disk.

    Keyed by both meshes' content hashes, the descriptors' content, the matcher's name,
    parameters and code (:func:`_code_hash`), the seed and shapebench's version, as the
    spectra and descriptors it starts from are; ``use_cache=False`` recomputes it.
    """
    from shapebench._version import __version__
    from shapebench.geometry.cache import Cache
    from shapebench.geometry.jsonable import jsonable
    from shapebench.matching.base import MatchInput

    def compute() -> dict[str, np.ndarray]:
        corr = matcher.match(MatchInput(shape_a, da), MatchInput(shape_b, db), seed=seed)
        return {"point_map": np.asarray(corr.as_point_map(shape_a.n_vertices), dtype=np.int64)}

    code = _code_hash(matcher)
    if not use_cache or not code:
        return compute()["point_map"]
    params = {"target": shape_b.hash, "matcher": matcher.info.name,
              "params": jsonable(matcher.get_params()), "code": code, "seed": int(seed),
              "descriptors": [_array_hash(da), _array_hash(db)], "shapebench": __version__}
    arrays = Cache.default().get_or_compute(
        "point_map", shape_a.hash, params, MAP_CACHE_VERSION, compute,
        required={"point_map": ((shape_a.n_vertices,), np.int64)})
    return np.asarray(arrays["point_map"], dtype=np.int64)


def _match(args: argparse.Namespace) -> int:
    from shapebench.cli.components import save_npy
    from shapebench.descriptors.registry import make_descriptor
    from shapebench.geometry.io import read_mesh
    from shapebench.matching import registry
    from shapebench.matching.cli import _parse_params

    t0 = time.perf_counter()
    matcher = registry.make_matcher(args.matcher, **_parse_params(args.param))
    shape_a, shape_b = read_mesh(args.a), read_mesh(args.b)
    records = None
    if args.gt_a or args.gt_b:  # bad ground truth stops before any work
        if not (args.gt_a and args.gt_b):
            raise ValueError("give both --gt-a and --gt-b")
        records = ground_truth_records(args, shape_a, shape_b)
    da = db = None
    if "descriptors" in matcher.info.needs:
        descriptor = make_descriptor(args.descriptor, **_parse_params(args.descriptor_param))
        if args.weights:
            descriptor = descriptor.load(args.weights)
        elif descriptor.info.learned:
            sys.stderr.write(f"error: descriptor {args.descriptor} is learned: pass --weights FILE\n")
            return 2
        da, db = descriptor.compute_cached(shape_a), descriptor.compute_cached(shape_b)
    point_map = point_map_cached(matcher, shape_a, shape_b, da, db, args.seed,
                                 use_cache=not args.no_map_cache)
    out = save_npy(args.out, point_map)
    _out(f"{matcher.info.name}: {shape_a.name} ({shape_a.n_vertices} vertices) -> {shape_b.name} "
         f"({shape_b.n_vertices}); {int((point_map >= 0).sum())} matched; wrote {out}")
    if records is not None:
        t1 = time.perf_counter()
        scores, _, pair = score_point_map(point_map, *records, geodesic_method=args.geodesic_method,
                                          max_queries=args.max_queries, seed=args.seed)
        by = {(row["metric"], row["normalization"]): row for row in scores}
        solver = scores[0]["geodesic_solver"] if scores else "?"
        _out(f"ground truth: {len(pair.ground_truth)} points, scored at {len(pair.queries)} "
             f"(--max-queries {args.max_queries}, seed {args.seed}); geodesics: {solver}")
        for name in ("sqrt_area", "geodesic_diameter"):
            mean, within = by[("mean_error", name)], by[("correct@0.05", name)]
            n_unmatched = len(pair.queries) - mean["n"]
            _out(f"  mean error / {name:<17} {mean['value']:.4f}   <= 0.05: {within['value']:.1%}"
                 + (f"   ({n_unmatched} unmatched)" if n_unmatched > 0 else ""))
        logger.info("scored in %.2f s", time.perf_counter() - t1)
    logger.info("match took %.2f s", time.perf_counter() - t0)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from shapebench.cli.components import guarded, plugin_parent
    from shapebench.evaluation.config import BenchmarkConfig

    defaults = argparse.Namespace(**{f.name: f.default for f in dataclasses.fields(BenchmarkConfig)
                                     if f.name in ("geodesic_method", "max_queries")})
    p = subparsers.add_parser("match", parents=[plugin_parent()], help="match one pair of meshes",
                              description="Match mesh A to mesh B; write A's point map (.npy). "
                                          "With ground truth, score it as a run's cell would.")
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
    p.add_argument("--index-base", type=int, default=1, choices=(0, 1),
                   help="0 or 1: how the .vts files count (checked against the data)")
    p.add_argument("--geodesic-method", default=defaults.geodesic_method,
                   help=f"geodesic solver for the errors (default {defaults.geodesic_method})")
    p.add_argument("--max-queries", type=int, default=defaults.max_queries,
                   help="score at most this many ground-truth points, farthest-point sampled "
                        f"as in a run (default {defaults.max_queries}, a configuration's default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-map-cache", action="store_true",
                   help="recompute the point map even when the cache holds it (spectra, "
                        "descriptors and geodesics still come from the cache)")
    p.set_defaults(func=guarded(_match))
