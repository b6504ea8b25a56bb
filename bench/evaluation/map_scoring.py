"""Score given point maps of given pairs under a named protocol: pure functions.

A point map of a pair ``(source, target)`` is a ``(n_source_vertices,) int64`` array whose
entry ``i`` is the target vertex matched to source vertex ``i`` (``-1``: unmatched). The
protocol (:mod:`shapebench.evaluation.protocols`) decides everything else, fact by fact:

``pairs``
    :func:`protocol_pairs`: the maps ``(source, target)`` it scores, from the test split's
    shapes in the dataset's order (``"config"``: the pairs the caller gives).
``queries``
    ``"all"``: every ground-truth point of the pair; ``"fps"``: the harness's
    farthest-point subset (:func:`shapebench.evaluation.pair.query_points`, ``max_queries`` points,
    first point drawn with ``seed``): the points the runner's cells score.
``geodesics``
    distances on the *target* between the predicted and the ground-truth vertex:
    ``"fmm_symmetric"`` / ``"dijkstra_unit_area"`` from the full matrices of
    :func:`shapebench.geometry.geodesics.distance_matrix` (cached on disk);
    ``"config"`` (the caller's ``geodesic_method``), ``"exact"``, ``"fmm"``, ``"heat"``
    from the rows at the ground-truth vertices (:func:`shapebench.evaluation.pair.geodesic_rows`,
    the cache the runner's metrics use).
``normalization``
    divide by ``sqrt`` of the target's / source's area, the target's geodesic diameter
    (the harness's estimate for row solvers, the matrix maximum for full matrices) or 1.
``aggregate``
    the mean over all scored points, or the mean of the pairs' means. Unmatched points
    (``-1``) have infinite error: they count as misses and are left out of the means
    (``n_unmatched`` says how many), as in :mod:`shapebench.matching.geodesic_error`.
``symmetric``
    ``"better_of_flip"``: per pair, the better (lower mean) of the map scored against the
    ground truth and against its left-right flip (``.sym.vts``).

A pair without a map, or whose map is malformed (wrong length, index out of range),
is not scored and is reported in :attr:`ProtocolScore.problems`; the others are.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shapebench.evaluation.pair import aligned_ground_truth, geodesic_rows, normalisers, query_points
from shapebench.evaluation.protocols import Protocol, get_protocol
from shapebench.geometry.geodesics import PROTOCOL_SOLVERS, distance_matrix
from shapebench.matching.geodesic_error import (
    DEFAULT_THRESHOLDS,
    _mean_key,
    correspondence_curve,
)

logger = logging.getLogger(__name__)

#: Thresholds of the ``correct@t`` score rows (units of the protocol's normalisation).
CORRECT_THRESHOLDS = (0.05, 0.1, 0.15, 0.25, 0.3)

PairName = tuple[str, str]


@dataclass
class ScoringOptions:
    """What a protocol's ``"config"`` facts and its ``fps`` queries resolve to.

    Attributes
    ----------
    config_pairs : list of (source, target), optional
        The pairs of ``pairs = "config"`` (the dataset entry's pairs in a run).
    geodesic_method : str
        The solver of ``geodesics = "config"`` (a :data:`GEODESIC_METHODS` name).
    max_queries : int
        ``queries = "fps"``: at most this many farthest-point samples per pair.
    seed : int
        ``queries = "fps"``: draws the first sample (the runner uses the configuration's
        ``seed``).
    split : str
        The split whose shapes the pair rules pair.
    """

    config_pairs: Sequence[PairName] | None = None
    geodesic_method: str = "fmm"
    max_queries: int = 1000
    seed: int = 0
    split: str = "test"


@dataclass
class ProtocolScore:
    """The result of :func:`score_maps`.

    Attributes
    ----------
    protocol : Protocol
    pairs : list of (source, target)
        Every map the protocol scores, in its order.
    value : float
        The protocol's aggregate of the scored pairs (NaN when none was scored).
    pair_means : dict
        ``(source, target) -> mean error`` of each scored pair.
    errors : dict
        ``(source, target) -> (n,) float64`` normalised errors (``inf``: unmatched).
    problems : list of dict
        ``{"source", "target", "error_type", "message"}`` of each pair not scored
        (``MissingMap`` when no map was given).
    geodesic_solver : str
        The solver(s) that produced the distances.
    """

    protocol: Protocol
    pairs: list[PairName]
    value: float = float("nan")
    pair_means: dict[PairName, float] = field(default_factory=dict)
    errors: dict[PairName, np.ndarray] = field(default_factory=dict)
    problems: list[dict[str, str]] = field(default_factory=list)
    geodesic_solver: str = ""

    @property
    def n_points(self) -> int:
        return int(sum(np.isfinite(e).sum() for e in self.errors.values()))

    @property
    def n_unmatched(self) -> int:
        return int(sum((~np.isfinite(e)).sum() for e in self.errors.values()))

    @property
    def missing(self) -> list[PairName]:
        """Pairs of the protocol that had no map."""
        return [(p["source"], p["target"]) for p in self.problems if p["error_type"] == "MissingMap"]


# -- pair rules ----------------------------------------------------------------------
def protocol_pairs(protocol: Protocol | str, dataset, options: ScoringOptions | None = None
                   ) -> list[PairName]:
    """The maps ``(source, target)`` a protocol scores on ``dataset``.

    ``ordered_with_self``: ``itertools.product`` of the split's shapes, each ``(x, y)``
    scored as ULRSSM does, the map ``y -> x``; ``ordered``: the same without self-pairs;
    ``unordered``: ``itertools.combinations``, each ``(i, j)`` as the map ``j -> i``
    (AttentiveFMaps' ``pmap10``); ``published``: the dataset's published pairs as
    listed; ``config``: ``options.config_pairs``. The rules pair only shapes that share a
    template (have ground truth between them), as :meth:`Dataset.all_pairs` does.
    """
    protocol = get_protocol(protocol)
    options = options or ScoringOptions()
    rule = protocol.pairs
    if rule == "config":
        if options.config_pairs is None:
            raise ValueError(f"protocol {protocol.name!r} scores the configuration's pairs "
                             "(pairs = 'config'); none were given")
        return [tuple(p) for p in options.config_pairs]
    if rule == "published":
        if not dataset.test_pairs:
            raise ValueError(f"protocol {protocol.name!r} scores the published pairs, and "
                             f"dataset {dataset.name} has none")
        return [tuple(p) for p in dataset.test_pairs]
    members = dataset.split(options.split)
    names = [record.name for record in members]
    same = {(a.name, b.name) for a in members for b in members if a.template == b.template}
    if rule == "ordered_with_self":
        pairs = [(y, x) for x, y in itertools.product(names, repeat=2)]
    elif rule == "ordered":
        pairs = [(y, x) for x, y in itertools.product(names, repeat=2) if x != y]
    elif rule == "unordered":
        pairs = [(names[j], names[i]) for i, j in itertools.combinations(range(len(names)), 2)]
    else:  # pragma: no cover - Protocol checks its facts
        raise ValueError(f"unknown pair rule {rule!r}")
    return [p for p in pairs if p in same]


# -- distances on the target -----------------------------------------------------------
class _Distances:
    """Distances on target shapes for one protocol; keeps the last full matrix loaded."""

    def __init__(self, protocol: Protocol, options: ScoringOptions) -> None:
        self.protocol = protocol
        self.method = (options.geodesic_method if protocol.geodesics == "config"
                       else protocol.geodesics)
        self._matrix: tuple[str, np.ndarray, str] | None = None

    @property
    def full_matrix(self) -> bool:
        return self.method in PROTOCOL_SOLVERS

    def matrix(self, shape) -> tuple[np.ndarray, str]:
        if self._matrix is None or self._matrix[0] != shape.hash:
            D, name = distance_matrix(shape, self.method)
            self._matrix = (shape.hash, D, name)
        return self._matrix[1], self._matrix[2]

    def raw_errors(self, shape, predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, str]:
        """``d_target(truth[q], predicted[q])`` ``(n,) float64``; ``inf`` where unmatched."""
        matched = predicted >= 0
        errors = np.full(predicted.size, np.inf)
        if self.full_matrix:
            D, name = self.matrix(shape)
            errors[matched] = D[truth[matched], predicted[matched]]
        else:
            rows, name = geodesic_rows(shape, truth, self.method)
            errors[matched] = rows[np.flatnonzero(matched), predicted[matched]]
        errors[predicted == truth] = 0.0
        return errors, name

    def diameter(self, shape) -> float:
        if self.full_matrix:
            D, _ = self.matrix(shape)
            return float(np.max(D, where=np.isfinite(D), initial=0.0))
        return normalisers(shape, self.method)["geodesic_diameter"]


def _normaliser(protocol: Protocol, distances: _Distances, source, target) -> float:
    rule = protocol.normalization
    if rule == "sqrt_area_target":
        return float(np.sqrt(target.area))
    if rule == "sqrt_area_source":
        return float(np.sqrt(source.area))
    if rule == "geodesic_diameter":
        return distances.diameter(target)
    return 1.0


def _mean(errors: np.ndarray) -> float:
    finite = np.isfinite(errors)
    return float(errors[finite].mean()) if finite.any() else float("nan")


def check_point_map(point_map: Any, n_source: int, n_target: int, where: str) -> np.ndarray:
    """``point_map`` as ``(n_source,) int64``, or a ``ValueError`` naming ``where``.

    Entries must be integers in ``[0, n_target)`` or ``-1`` (unmatched).
    """
    array = np.asarray(point_map)
    if array.ndim != 1:
        array = array.reshape(-1) if array.ndim == 2 and 1 in array.shape else array
    if array.ndim != 1:
        raise ValueError(f"{where}: a point map must be one column, got shape {array.shape}")
    if array.size and not (np.issubdtype(array.dtype, np.integer)
                           or np.all(np.mod(array, 1) == 0)):
        raise ValueError(f"{where}: a point map holds vertex indices; found non-integers")
    array = array.astype(np.int64)
    if array.size != n_source:
        raise ValueError(f"{where}: {array.size} rows, the source has {n_source} vertices "
                         "(one target vertex per source vertex)")
    bad = (array < -1) | (array >= n_target)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{where}: row {i} holds {array[i]}, outside [0, {n_target}) for a "
                         f"target of {n_target} vertices ({int(bad.sum())} such rows)")
    return array


def pair_errors(protocol: Protocol, source_record, target_record, point_map: np.ndarray,
                options: ScoringOptions, distances: _Distances,
                link: np.ndarray | None = None) -> tuple[np.ndarray, str]:
    """Normalised errors ``(n,) float64`` of one map under ``protocol``, and the solver
    (``link``: the dataset's template link of a cross-template pair, DT4D-H inter)."""
    gt, sym_targets = aligned_ground_truth(source_record, target_record, link)
    if protocol.queries == "fps":
        q = query_points(gt[:, 0], source_record.shape, options.max_queries, options.seed)
    else:
        q = np.arange(len(gt))
    predicted = point_map[gt[q, 0]]
    errors, solver = distances.raw_errors(target_record.shape, predicted, gt[q, 1])
    if protocol.symmetric == "better_of_flip" and sym_targets is not None:
        flipped, _ = distances.raw_errors(target_record.shape, predicted, sym_targets[q])
        if _mean_key(flipped) < _mean_key(errors):  # the map's choice, as the metric makes it
            errors = flipped
    norm = _normaliser(protocol, distances, source_record.shape, target_record.shape)
    return errors / norm, solver


MapSource = Mapping[PairName, np.ndarray] | Callable[[str, str], np.ndarray | None]


def score_maps(protocol: Protocol | str, dataset, maps: MapSource,
               options: ScoringOptions | None = None,
               pairs: Sequence[PairName] | None = None) -> ProtocolScore:
    """Score point maps under a protocol.

    Parameters
    ----------
    protocol : Protocol or str
    dataset : Dataset
        Its records give the shapes and the ground truth.
    maps : mapping or callable
        ``(source, target) -> (n_source,) int`` point map, or a callable
        ``f(source, target)`` returning it (``None``: no map; an exception: a malformed
        map, reported with its message).
    options : ScoringOptions, optional
    pairs : list of (source, target), optional
        The protocol's pairs, when already known (default :func:`protocol_pairs`).

    Returns
    -------
    ProtocolScore
    """
    protocol = get_protocol(protocol)
    options = options or ScoringOptions()
    pairs = list(pairs) if pairs is not None else protocol_pairs(protocol, dataset, options)
    get = maps if callable(maps) else (lambda s, t: maps.get((s, t)))
    result = ProtocolScore(protocol, pairs)
    distances = _Distances(protocol, options)
    solvers: set[str] = set()
    # grouped by target, so that each full distance matrix is loaded once
    for s, t in sorted(pairs, key=lambda p: (p[1], p[0])):
        try:
            point_map = get(s, t)
            if point_map is None:
                result.problems.append({"source": s, "target": t, "error_type": "MissingMap",
                                        "message": f"no map for the pair {s} -> {t} of protocol "
                                                   f"{protocol.name!r}"})
                continue
            a, b = dataset[s], dataset[t]
            point_map = check_point_map(point_map, a.shape.n_vertices, b.shape.n_vertices,
                                        f"map {s} -> {t}")
            link = dataset.link(s, t) if a.template != b.template else None
            errors, solver = pair_errors(protocol, a, b, point_map, options, distances, link)
        except Exception as exc:  # noqa: BLE001 - reported per pair, the others are scored
            result.problems.append({"source": s, "target": t, "error_type": type(exc).__name__,
                                    "message": str(exc)})
            continue
        solvers.add(solver)
        result.errors[(s, t)] = errors
        result.pair_means[(s, t)] = _mean(errors)
    result.errors = {p: result.errors[p] for p in pairs if p in result.errors}
    result.pair_means = {p: result.pair_means[p] for p in pairs if p in result.pair_means}
    result.geodesic_solver = ", ".join(sorted(solvers))
    if result.errors:
        if protocol.aggregate == "all_points":
            result.value = _mean(np.concatenate(list(result.errors.values())))
        else:
            means = np.array([m for m in result.pair_means.values() if np.isfinite(m)])
            result.value = float(means.mean()) if means.size else float("nan")
    return result


def _compute_matrix(shape, solver: str) -> str:
    """One full distance matrix into the cache (a worker task); returns the solver name."""
    return distance_matrix(shape, solver)[1]


def warm_distances(protocols: Sequence[Protocol | str], dataset, options: ScoringOptions | None = None,
                   jobs: int = 1, pairs: Mapping[str, Sequence[PairName]] | None = None,
                   threads: int | None = None) -> list[str]:
    """Compute the full distance matrices the protocols' pairs need, ``jobs`` at a time.

    Only the ``fmm_symmetric`` / ``dijkstra_unit_area`` protocols use full matrices (one
    per target shape); they land in the disk cache, where :func:`score_maps` finds them.
    ``pairs`` (``protocol name -> pairs``) defaults to :func:`protocol_pairs`; ``threads``
    caps each worker's BLAS threads (:func:`shapebench.core.parallel.run_tasks`). Returns the
    problems (one line per shape whose matrix failed); the scoring reports them per pair.
    """
    from shapebench.core.parallel import run_tasks

    options = options or ScoringOptions()
    tasks: dict[tuple[str, str], tuple] = {}
    for protocol in map(get_protocol, protocols):
        if protocol.geodesics not in PROTOCOL_SOLVERS:
            continue
        chosen = (pairs or {}).get(protocol.name) or protocol_pairs(protocol, dataset, options)
        for _, target in chosen:
            shape = dataset[target].shape
            tasks.setdefault((shape.hash, protocol.geodesics), (shape, protocol.geodesics))
    problems = []
    for task, _, exc in run_tasks(_compute_matrix, list(tasks.values()), jobs=jobs,
                                  threads=threads):
        if exc is not None:
            problems.append(f"{task[0].name}: {task[1]}: {type(exc).__name__}: {exc}")
    return problems


# -- rows of the run tables ---------------------------------------------------------------
def score_rows(result: ProtocolScore) -> dict[str, list[dict[str, Any]]]:
    """The ``scores``, ``curves``, ``pairs`` and ``errors`` rows of a result.

    Every row carries ``protocol`` (the protocol's name); ``normalization`` is the
    protocol's normalisation (``sqrt_area_target``, ``none``, ...). Scores: ``mean_error``
    (the protocol's aggregate, ``n`` = points), ``correct@t`` over all points,
    ``pairs_scored`` and ``pairs_missing``.
    """
    p = result.protocol
    common = {"normalization": p.normalization, "geodesic_solver": result.geodesic_solver,
              "protocol": p.name}
    scores: list[dict[str, Any]] = []
    curves: list[dict[str, Any]] = []
    if result.errors:
        errors = np.concatenate(list(result.errors.values()))
        scores.append({"metric": "mean_error", "value": result.value, "n": result.n_points,
                       **common})
        scores += [{"metric": f"correct@{t:g}", "value": float(np.mean(errors <= t)),
                    "n": int(errors.size), **common} for t in CORRECT_THRESHOLDS]
        curve = correspondence_curve(errors, DEFAULT_THRESHOLDS)
        curves = [{"curve": "geodesic_error", "x": float(x), "y": float(y), **common}
                  for x, y in zip(DEFAULT_THRESHOLDS, curve, strict=True)]
    scores += [{"metric": "pairs_scored", "value": float(len(result.errors)),
                "n": len(result.pairs), **common},
               {"metric": "pairs_missing", "value": float(len(result.problems)),
                "n": len(result.pairs), **common}]
    pairs = [{"source": s, "target": t, "metric": "mean_error", "value": float(v),
              "geodesic_solver": result.geodesic_solver, "protocol": p.name}
             for (s, t), v in result.pair_means.items()]
    errors_rows = [{"stage": f"pair {q['source']}->{q['target']}: protocol {p.name}",
                    "error_type": q["error_type"], "message": q["message"], "traceback": "",
                    "protocol": p.name} for q in result.problems]
    return {"scores": scores, "curves": curves, "pairs": pairs, "errors": errors_rows}
