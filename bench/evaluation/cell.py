"""The evaluation protocol of one cell: loop over its pairs, match, update the metrics.

For each ordered pair ``(A, B)`` with ground truth (template points present in both) the
protocol builds a lazy :class:`~shapebench.evaluation.pair.Pair` and

- in *descriptor* cells hands it to every configured metric of ``info.cells ==
  "descriptor"`` (built-ins: ``cmc``, ``roc``), and keeps the first pair's similarity maps
  for the report, with up to two more shapes of the reference's class met in later
  pairs (``target2_*``...);
- in *match* cells lets the matcher (any registered one, see
  :mod:`shapebench.matching.registry`) map A to B at up to ``max_queries``
  farthest-point-sampled ground-truth points, records the pair's ``coverage`` (a sparse
  matcher, e.g. ``spectral``, scores only the points it matched), and hands the
  correspondence to every metric of ``info.cells == "match"`` (built-in:
  ``geodesic_error``); the matches of the cell's best, median and worst pair by mean
  geodesic error are kept for the report's Fig. 9 (:func:`ranked_matches`);
- in *method* cells does the same with an end-to-end method (:mod:`shapebench.evaluation.methods`,
  ``rf``, ``cn``) fitted on the training split, one per template (class).

Metrics come from the registry (:mod:`shapebench.evaluation.metrics`); :func:`aggregate` collects
their :meth:`~shapebench.evaluation.metrics.Metric.compute` rows. A metric that fails on a pair
becomes a row of the ``errors`` table naming the pair and the metric; the pair's other
metrics, and the other pairs, are still computed. The geodesic solver is the dataset's
``geodesic_method``, else the configuration's, and is recorded with every row.
"""

from __future__ import annotations

import contextlib
import logging
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shapebench.evaluation.builtin_metrics import GeodesicError
from shapebench.evaluation.config import BenchmarkConfig, ComponentSpec, DatasetSpec
from shapebench.evaluation.methods import get_method_class, make_method
from shapebench.evaluation.metrics import Metric, make_metric, metrics_of_kind
from shapebench.evaluation.pair import Pair, PairCorrespondence, geodesic_rows, load_dataset_spec
from shapebench.evaluation.seeds import component_params
from shapebench.evaluation.timings import Timings
from shapebench.matching.base import MatchInput
from shapebench.matching.registry import make_matcher
from shapebench.matching.similarity import similarity_maps

logger = logging.getLogger(__name__)

MATCH_DRAW_THRESHOLD = 0.15  # the paper's Fig. 9
MAX_SIMILARITY_TARGETS = 3  # other poses kept for the similarity maps (Fig. 5)


def metrics_for(config: BenchmarkConfig, kind: str, seed: int | None = None) -> dict[str, Metric]:
    """Fresh instances of the configured metrics that run in cells of ``kind``.

    ``kind`` is the cell's kind (``descriptor``, ``match`` or ``method``; method cells
    run the ``match`` metrics, see :func:`~shapebench.evaluation.metrics.metrics_of_kind`). Each gets
    the ``metric_params`` its constructor takes, and the component seed ``seed`` (the
    cell's replicate seed, :mod:`shapebench.evaluation.seeds`; default the configuration's) when it
    takes one.
    """
    cells = "descriptor" if kind == "descriptor" else "match"
    params = {"seed": config.seed if seed is None else seed, **config.metric_params}
    return {name: make_metric(name, params) for name in metrics_of_kind(config.metrics, cells)}


@dataclass
class CellState:
    """What one cell evaluates with, and what it accumulates over its pairs.

    ``descriptor`` (descriptor and match cells), ``matcher`` (match cells) or
    ``method`` (method cells: ``template -> fitted method``) say how a pair is matched;
    ``metrics`` are the registry's metric instances; ``rows`` the cell's tables.
    """

    config: BenchmarkConfig
    dataset_spec: DatasetSpec
    kind: str
    label: str  # the matcher's or method's label ("-" in descriptor cells)
    timings: Timings
    rows: dict[str, list[dict]]
    metrics: dict[str, Metric]
    descriptor: Any = None
    cuda: bool = False
    matcher: ComponentSpec | None = None
    method: dict[str, Any] | None = None
    artifacts: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    match_pairs: list[dict] = field(default_factory=list)  # see ranked_matches
    metric_failures: int = 0
    #: Seed of the query points (the configuration's ``seed``, like the pairs): every
    #: replicate of a seeds axis scores the same points, so the spread over seeds is
    #: that of what the seed drives (fits, methods), not of the sampling of queries.
    query_seed: int | None = None
    #: The component seed of the cell's matcher (its replicate seed, :mod:`shapebench.evaluation.seeds`;
    #: ``None``: the configuration's ``seed``).
    seed: int | None = None
    _matcher: Any = field(default=None, repr=False)

    def matcher_instance(self) -> Any:
        """The cell's matcher, built once for all its pairs."""
        if self._matcher is None:
            self._matcher = make_matcher(self.matcher.name, **self.matcher.params)
        return self._matcher

    @property
    def geodesic_method(self) -> str:
        """The dataset's ``geodesic_method`` when it sets one, else the configuration's."""
        return self.dataset_spec.geodesic_method or self.config.geodesic_method

    def pair(self, a, b) -> Pair:
        seed = self.config.seed if self.query_seed is None else self.query_seed
        link = None
        if a.template != b.template:  # cross-template ground truth (SHREC'19_r, DT4D-H inter)
            link = load_dataset_spec(self.dataset_spec).link(a.name, b.name)
        return Pair(a, b, self.geodesic_method, self.timings, max_queries=self.config.max_queries,
                    seed=seed, descriptor=self.descriptor, cuda=self.cuda, link=link)


def _pair_rows(state: CellState, pair: Pair, rows: list[dict]) -> None:
    a, b = pair.names
    for row in rows:
        state.rows["pairs"].append({"source": a, "target": b, "metric": row["metric"],
                                    "value": float(row["value"]),
                                    "geodesic_solver": row.get("geodesic_solver", "")})


@contextlib.contextmanager
def _isolated(state: CellState, pair: Pair, metric: str) -> Iterator[None]:
    """Run one metric of a pair; a failure becomes an ``errors`` row, not a lost cell."""
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - recorded, the other metrics go on
        a, b = pair.names
        state.metric_failures += 1
        state.rows["errors"].append({"stage": f"pair {a}->{b}: {metric}",
                                     "error_type": type(exc).__name__, "message": str(exc),
                                     "traceback": traceback.format_exc()})
        logger.warning("%s on %s->%s failed (%s: %s); the other metrics are kept", metric, a, b,
                       type(exc).__name__, exc)


# -- one pair -----------------------------------------------------------------------
def evaluate_pair(state: CellState, a, b, point_map: np.ndarray | None = None) -> None:
    """Evaluate one ordered pair of dataset records and accumulate into ``state``.

    ``point_map`` (``(n_source,)``, match and method cells): the pair's map, already
    computed (:mod:`shapebench.evaluation.stages`), read at the pair's queries instead of
    matching again.
    """
    pair = state.pair(a, b)
    correspondence = None
    if state.kind == "descriptor":
        pair.descriptors()  # a descriptor that fails fails the cell, not each metric
    else:
        correspondence = match_pair(state, pair, point_map)
        _pair_rows(state, pair, [{"metric": "coverage", "value": correspondence.coverage}])
    for name, metric in state.metrics.items():
        with _isolated(state, pair, name):
            _pair_rows(state, pair, metric.update(pair, correspondence) or [])
    if state.kind == "descriptor":
        _similarity_artifact(state, pair)
    else:
        _match_artifact(state, pair, correspondence)


def warm_pair(state: CellState, a, b, point_map: np.ndarray) -> None:
    """What :func:`evaluate_pair` would compute and cache for one pair of a match or
    method cell, computed into the disk cache without being accumulated: each metric's
    :meth:`~shapebench.evaluation.metrics.Metric.warm` on ``state``'s (throwaway)
    instances (a map shard's, :func:`shapebench.evaluation.stages.match_shard`)."""
    pair = state.pair(a, b)
    correspondence = match_pair(state, pair, point_map)
    for metric in state.metrics.values():
        metric.warm(pair, correspondence)


def correspondence_at_queries(pair: Pair, point_map: np.ndarray) -> PairCorrespondence:
    """What the score stage reads of a pair's point map: the predicted target of each of
    the pair's query points (``point_map``: ``(n_source,) int64``, ``-1`` unmatched; the
    unmatched queries are left out and counted in ``coverage``)."""
    gt, q = pair.ground_truth, pair.queries
    predicted = np.asarray(point_map)[gt[q, 0]]
    keep = predicted >= 0  # sparse matchers (spectral, mutual nn) leave points unmatched
    return PairCorrespondence(q[keep], predicted[keep], float(keep.mean()) if len(keep) else 0.0)


def match_pair(state: CellState, pair: Pair, point_map: np.ndarray | None = None
               ) -> PairCorrespondence:
    """The cell's matcher or method applied to one pair, at the pair's query points
    (read off ``point_map`` when given)."""
    if point_map is None:
        point_map = pair_point_map(state, pair, pair.ground_truth[pair.queries, 0])
    return correspondence_at_queries(pair, point_map)


def _named(record) -> Any:
    """The record's shape under the record's name (DT4D-H's ``CLASS/SHAPE``, where the
    mesh file's name is ``SHAPE``): what a method that finds files by name (``maps``)
    reads; the same arrays and hash."""
    shape = record.shape
    return shape if shape.name == record.name else shape.with_vertices(shape.vertices,
                                                                       name=record.name)


def pair_point_map(state: CellState, pair: Pair, queries: np.ndarray) -> np.ndarray:
    """The cell's matcher or method on one pair: ``(n_source,) int64``, the target vertex
    of each source vertex (``-1`` where it gave none). ``queries`` are the source vertices
    the caller evaluates (a method is asked for those only; a dense matcher maps all)."""
    a, b = pair.source, pair.target
    out = np.full(a.shape.n_vertices, -1, dtype=np.int64)
    if state.kind == "method":
        if a.template not in state.method:
            raise ValueError(f"{state.label}: no training shapes of template {a.template!r}")
        with state.timings.stage("matching"):
            out[queries] = np.asarray(state.method[a.template].match(
                _named(a), _named(b), queries))
        return out
    matcher = state.matcher_instance()
    needs = matcher.info.needs
    da, db = pair.descriptors() if "descriptors" in needs else (None, None)
    sa, sb = pair.spectra() if "spectra" in needs else (None, None)
    method = state.geodesic_method

    def side(record, desc, spec) -> MatchInput:
        return MatchInput(record.shape, desc, None if spec is None else (lambda: spec),
                          lambda s: geodesic_rows(record.shape, s, method)[0])

    with state.timings.stage("matching"):
        corr = matcher.match(side(a, da, sa), side(b, db, sb), queries=queries,
                             seed=state.config.seed if state.seed is None else state.seed)
    return corr.as_point_map(a.shape.n_vertices)


# -- what the report draws ------------------------------------------------------------
def _similarity_artifact(state: CellState, pair: Pair) -> None:
    """The similarity maps of the cell's first pair, plus more poses from later pairs."""
    da, db = pair.descriptors()
    a, b = pair.source, pair.target
    if "similarity" in state.artifacts:
        _more_similarity_targets(state.artifacts["similarity"], ((a, da), (b, db)))
        return
    gt, q = pair.ground_truth, pair.queries
    ref, target_ref = int(gt[q[0], 0]), int(gt[q[0], 1])
    template_index = np.flatnonzero(a.template_to_vertex == ref)
    source_distances, target_distances = similarity_maps(da[ref], [da, db],
                                                         normalization="none").distances
    state.artifacts["similarity"] = {
        "reference": np.int64(ref), "target_reference": np.int64(target_ref),
        "reference_descriptor": np.asarray(da[ref]),
        "reference_template": np.int64(template_index[0] if len(template_index) else -1),
        "reference_group": np.array(str(a.group)),
        "source_distances": source_distances, "target_distances": target_distances,
        "source_vertices": a.shape.vertices, "source_faces": a.shape.faces,
        "target_vertices": b.shape.vertices, "target_faces": b.shape.faces,
        "source_name": np.array(a.name), "target_name": np.array(b.name)}


def _more_similarity_targets(art: dict[str, np.ndarray], records) -> None:
    """Add other poses of the reference shape's class to the similarity maps of a cell.

    Keys ``target{i}_*`` (``i = 2 .. MAX_SIMILARITY_TARGETS``) hold, for a shape of the
    reference's group seen in a later pair, its mesh, the distances of its descriptors to
    the reference point's descriptor and the vertex matching the reference point.
    """
    k = int(art["reference_template"])
    if k < 0:
        return
    seen = {str(art["source_name"]), str(art["target_name"])}
    i = 2
    while f"target{i}_name" in art:
        seen.add(str(art[f"target{i}_name"]))
        i += 1
    for record, desc in records:
        if i > MAX_SIMILARITY_TARGETS:
            return
        if record.name in seen or str(record.group) != str(art["reference_group"]):
            continue
        if k >= len(record.template_to_vertex) or record.template_to_vertex[k] < 0:
            continue
        art[f"target{i}_reference"] = np.int64(record.template_to_vertex[k])
        art[f"target{i}_distances"] = similarity_maps(art["reference_descriptor"], [desc],
                                                      normalization="none").distances[0]
        art[f"target{i}_vertices"] = record.shape.vertices
        art[f"target{i}_faces"] = record.shape.faces
        art[f"target{i}_name"] = np.array(record.name)
        seen.add(record.name)
        i += 1


def _match_artifact(state: CellState, pair: Pair, correspondence: PairCorrespondence) -> None:
    """Keep this pair's matches and errors (÷ geodesic diameter); the cell's ``matches``
    artifact holds its best, median and worst pair so far (:func:`ranked_matches`)."""
    errors = next((m.last_errors() for m in state.metrics.values() if isinstance(m, GeodesicError)),
                  None)
    if errors is None or len(errors) != len(correspondence.rows):
        return  # drawn from the geodesic errors; without them there is nothing to colour
    a, b = pair.source, pair.target
    finite = np.isfinite(errors)
    state.match_pairs.append({
        "source": a.shape, "target": b.shape, "source_name": a.name, "target_name": b.name,
        "source_idx": pair.ground_truth[correspondence.rows, 0],
        "target_idx": correspondence.predicted, "errors": errors,
        "mean_error": float(np.mean(errors[finite])) if finite.any() else float("nan")})
    state.artifacts["matches"] = ranked_matches(state.match_pairs)


def rank_pairs(mean_errors: list[float]) -> dict[str, int]:
    """``role -> index``: the best, median and worst pair by mean geodesic error.

    A stable ascending sort (ties keep the pairs' order, NaN last): best is the first,
    worst the last, median the ``(n - 1) // 2``-th (the lower median for an even n).
    """
    values = np.asarray(mean_errors, dtype=np.float64)
    order = np.argsort(np.where(np.isnan(values), np.inf, values), kind="stable")
    return {"best": int(order[0]), "median": int(order[(len(order) - 1) // 2]),
            "worst": int(order[-1])}


def ranked_matches(pairs: list[dict]) -> dict[str, np.ndarray]:
    """The ``matches`` artifact of a cell: the predicted matches of its best, median and
    worst pair by mean geodesic error (÷ the target's geodesic diameter, as in the
    ``mean_error/geodesic_diameter`` pair rows), for the report's Fig. 9.

    Each mesh is stored once (``mesh<j>_vertices``/``_faces``, names in ``mesh_names``);
    pair ``i`` (``roles[i]``: "best", "median", "worst", or several joined by ", " when
    they are one pair) has ``pair_source[i]``/``pair_target[i]`` (mesh indices),
    ``pair_mean_error[i]`` and ``pair<i>_source_idx``/``_target_idx``/``_errors``
    (``target_idx`` -1 where a sparse matcher left a point unmatched).
    """
    roles: dict[int, list[str]] = {}
    for role, index in rank_pairs([p["mean_error"] for p in pairs]).items():
        roles.setdefault(index, []).append(role)
    kept = list(roles)  # best, median, worst
    art: dict[str, np.ndarray] = {"threshold": np.float64(MATCH_DRAW_THRESHOLD)}
    meshes: dict[str, int] = {}
    ends = np.zeros((len(kept), 2), dtype=np.int64)
    for i, index in enumerate(kept):
        pair = pairs[index]
        for e, end in enumerate(("source", "target")):
            name = str(pair[f"{end}_name"])
            if name not in meshes:
                j = meshes[name] = len(meshes)
                art[f"mesh{j}_vertices"] = pair[end].vertices
                art[f"mesh{j}_faces"] = pair[end].faces
            ends[i, e] = meshes[name]
        for key in ("source_idx", "target_idx", "errors"):
            art[f"pair{i}_{key}"] = np.asarray(pair[key])
    art["roles"] = np.array([", ".join(roles[index]) for index in kept])
    art["pair_source"], art["pair_target"] = ends[:, 0], ends[:, 1]
    art["pair_mean_error"] = np.array([pairs[index]["mean_error"] for index in kept], dtype=np.float64)
    art["mesh_names"] = np.array(list(meshes))
    return art


# -- the cell -------------------------------------------------------------------------
def aggregate(state: CellState) -> None:
    """Turn the metrics' accumulated pairs into the cell's ``scores`` and ``curves`` rows."""
    for name, metric in state.metrics.items():
        out = metric.compute() or {}
        unknown = set(out) - {"scores", "curves"}
        if unknown:
            raise ValueError(f"metric {name!r}: compute() returned tables {sorted(unknown)}; "
                             "expected 'scores' and 'curves'")
        for row in out.get("scores", []):
            state.rows["scores"].append({
                "metric": row["metric"], "value": float(row["value"]), "n": int(row.get("n", 0)),
                "normalization": row.get("normalization", "") or "",
                "geodesic_solver": row.get("geodesic_solver", "")})
        for row in out.get("curves", []):
            state.rows["curves"].append({
                "curve": row["curve"], "x": float(row["x"]), "y": float(row["y"]),
                "normalization": row.get("normalization", "") or "",
                "geodesic_solver": row.get("geodesic_solver", "")})


def fit_method(spec: ComponentSpec, train, seed: int, timings: Timings) -> dict[str, Any]:
    """Fit an end-to-end method on training records, one per template (class).

    The baselines classify vertices into template points, so each template (one per
    TOSCA class) gets its own estimator. ``seed`` (the component seed,
    :mod:`shapebench.evaluation.seeds`) is passed when the method takes one and the configuration
    gives none. Returns ``template -> fitted method``.
    """
    fitted = {}
    with timings.stage("descriptor_fit"):
        for template in sorted({r.template for r in train}):
            members = [r for r in train if r.template == template]
            method = make_method(spec.name, **component_params(
                get_method_class(spec.name), spec.params, seed))
            fitted[template] = method.fit([r.shape for r in members],
                                          [r.template_to_vertex for r in members])
    return fitted
