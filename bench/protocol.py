"""The evaluation protocol of one pair of shapes, and the aggregation of a cell's pairs.

For a pair ``(A, B)`` with ground truth (template points present in both):

- *descriptor* cells: CMC (exact protocol: the ground-truth vertex among the k nearest
  target vertices, over all ground-truth points) and ROC (positives: ground-truth pairs,
  or targets within ``roc_positive_radius``; negatives: targets beyond
  ``roc_negative_radius``, both in units of the target's geodesic diameter), on the
  descriptor distances; the first pair's similarity maps are kept for the report, with
  up to two more shapes of the reference's class met in later pairs (``target2_*``...).
- *match* cells: the matcher (any registered one, see :mod:`shapebench.matching.registry`)
  maps A to B and is scored at up to ``max_queries`` farthest-point-sampled ground-truth
  points; a sparse matcher scores only the points it matched (``spectral``: 100 of them,
  the paper's protocol), and the pair row ``coverage`` says what fraction that was.
  The matches of the cell's best, median and worst pair by mean geodesic error are kept
  for the report's Fig. 9 (:func:`ranked_matches`).
  Geodesic errors to the ground truth on B, normalised by
  ``sqrt(area(B))`` and by B's geodesic diameter, give the correspondence curves
  ``t in [0, 0.3]``; where the dataset has a symmetric map, the symmetry-aware variant
  (the better of the map against the ground truth and against its left-right flip, chosen
  per pair) is reported separately. The geodesic solver is recorded with every row,
  per pair included (a mesh fast marching cannot handle is solved by the heat method,
  and its rows say so). The solver is the dataset's ``geodesic_method``, else the
  configuration's.

A metric that fails on a pair (a geodesic solver error, say) becomes a row of the
``errors`` table naming the pair and the metric; the pair's other metrics, and the other
pairs, are still computed.
- *method* cells: the same, with an end-to-end baseline (``rf``, ``cn``) as the matcher.
"""

from __future__ import annotations

import contextlib
import logging
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.config import BenchmarkConfig, ComponentSpec, DatasetSpec

logger = logging.getLogger(__name__)

CMC_KS = (1, 10, 50)
ERROR_THRESHOLDS = (0.05, 0.1, 0.15, 0.25, 0.3)
NORMALIZATIONS = ("sqrt_area", "geodesic_diameter")
MATCH_DRAW_THRESHOLD = 0.15  # the paper's Fig. 9
MAX_SIMILARITY_TARGETS = 3  # other poses kept for the similarity maps (Fig. 5)


@dataclass
class CellContext:
    """Everything a cell needs while it loops over pairs, and what it accumulates."""

    config: BenchmarkConfig
    dataset: Any
    dataset_spec: DatasetSpec
    cell: dict
    run_dir: Path
    timings: Any
    rows: dict[str, list[dict]]
    labels: dict[str, str]
    descriptor: Any = None
    descriptor_params: str = ""
    matcher: ComponentSpec | None = None
    method: Any = None
    cuda: bool = False
    artifacts: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    match_pairs: list[dict] = field(default_factory=list)  # see ranked_matches
    ranks: list[np.ndarray] = field(default_factory=list)
    roc_distances: list[np.ndarray] = field(default_factory=list)
    roc_labels: list[np.ndarray] = field(default_factory=list)
    errors: dict[str, list[np.ndarray]] = field(default_factory=dict)
    sym_errors: dict[str, list[np.ndarray]] = field(default_factory=dict)
    solvers: set[str] = field(default_factory=set)
    metric_failures: int = 0

    @property
    def geodesic_method(self) -> str:
        """The dataset's ``geodesic_method`` when it sets one, else the configuration's."""
        return getattr(self.dataset_spec, "geodesic_method", None) or self.config.geodesic_method

    @property
    def params(self) -> dict[str, Any]:
        return self.config.metric_params

    def param(self, key: str, default: Any) -> Any:
        return self.config.metric_params.get(key, default)


# -- helpers ---------------------------------------------------------------------------
def aligned_ground_truth(a, b) -> tuple[np.ndarray, np.ndarray | None]:
    """Ground-truth pairs ``(n, 2)`` and, row-aligned, B's symmetric targets ``(n,)`` or None.

    Uses the template points present in A, B (and B's symmetric map, when it has one).
    """
    from shapebench.datasets.base import ground_truth_pairs

    if b.symmetric_to_vertex is None or a.template_to_vertex.shape != b.symmetric_to_vertex.shape:
        return ground_truth_pairs(a, b), None
    ground_truth_pairs(a, b)  # raises the dataset's error for pairs without shared ground truth
    ta, tb, ts = a.template_to_vertex, b.template_to_vertex, b.symmetric_to_vertex
    ok = (ta >= 0) & (tb >= 0) & (ts >= 0)
    return np.stack([ta[ok], tb[ok]], axis=1), ts[ok]


def _descriptors(ctx: CellContext, a, b) -> tuple[np.ndarray, np.ndarray]:
    from shapebench.geometry.spectrum import compute_spectrum

    if ctx.descriptor.info.kind in ("spectral", "learned"):
        with ctx.timings.stage("spectrum"):
            compute_spectrum(a.shape)
            compute_spectrum(b.shape)
    with ctx.timings.stage("descriptor_compute", cuda=ctx.cuda):
        da = ctx.descriptor.compute_cached(a.shape)
        db = ctx.descriptor.compute_cached(b.shape)
    return da, db


def _pair_row(ctx: CellContext, a, b, metric: str, value: float, solver: str = "") -> None:
    ctx.rows["pairs"].append({"source": a.name, "target": b.name, "metric": metric,
                              "value": float(value), "geodesic_solver": solver})


@contextlib.contextmanager
def _isolated(ctx: CellContext, a, b, metric: str) -> Iterator[None]:
    """Run one metric of a pair; a failure becomes an ``errors`` row, not a lost cell."""
    try:
        yield
    except Exception as exc:  # noqa: BLE001 - recorded, the other metrics go on
        ctx.metric_failures += 1
        ctx.rows["errors"].append({"stage": f"pair {a.name}->{b.name}: {metric}",
                                   "error_type": type(exc).__name__, "message": str(exc),
                                   "traceback": traceback.format_exc()})
        logger.warning("%s on %s->%s failed (%s: %s); the other metrics are kept", metric,
                       a.name, b.name, type(exc).__name__, exc)


# -- one pair -----------------------------------------------------------------------
def evaluate_pair(ctx: CellContext, a, b) -> None:
    """Evaluate one ordered pair of dataset records and accumulate into ``ctx``."""
    gt, gt_sym = aligned_ground_truth(a, b)
    if len(gt) == 0:
        raise ValueError(f"{a.name} and {b.name} share no ground-truth points")
    if ctx.cell["kind"] == "descriptor":
        _descriptor_metrics(ctx, a, b, gt)
    else:
        _match_metrics(ctx, a, b, gt, gt_sym)


def _descriptor_metrics(ctx: CellContext, a, b, gt: np.ndarray) -> None:
    from shapebench.evaluate import query_points
    from shapebench.matching.cmc import cmc_exact

    da, db = _descriptors(ctx, a, b)
    metrics = ctx.config.metrics
    seed = ctx.config.seed
    q = query_points(gt[:, 0], a.shape, ctx.config.max_queries, seed)
    if "cmc" in metrics:
        with _isolated(ctx, a, b, "cmc"), ctx.timings.stage("metrics"):
            result = cmc_exact(da, db, gt, max_rank=int(ctx.param("cmc_max_rank", 100)))
            ctx.ranks.append(result.ranks)
            for k in CMC_KS:
                _pair_row(ctx, a, b, f"cmc@{k}", result.at(k))
    if "roc" in metrics:
        with _isolated(ctx, a, b, "roc"):
            _roc_metrics(ctx, a, b, gt, q, da, db)
    if "similarity" not in ctx.artifacts:
        ref, target_ref = int(gt[q[0], 0]), int(gt[q[0], 1])
        template_index = np.flatnonzero(a.template_to_vertex == ref)
        ctx.artifacts["similarity"] = {
            "reference": np.int64(ref), "target_reference": np.int64(target_ref),
            "reference_descriptor": np.asarray(da[ref]),
            "reference_template": np.int64(template_index[0] if len(template_index) else -1),
            "reference_group": np.array(str(a.group)),
            "source_distances": np.linalg.norm(da - da[ref], axis=1),
            "target_distances": np.linalg.norm(db - da[ref], axis=1),
            "source_vertices": a.shape.vertices, "source_faces": a.shape.faces,
            "target_vertices": b.shape.vertices, "target_faces": b.shape.faces,
            "source_name": np.array(a.name), "target_name": np.array(b.name)}
    else:
        _more_similarity_targets(ctx.artifacts["similarity"], ((a, da), (b, db)))


def _roc_metrics(ctx: CellContext, a, b, gt: np.ndarray, q: np.ndarray, da: np.ndarray,
                 db: np.ndarray) -> None:
    """One pair's ROC samples (accumulated) and its own AUC (a ``pairs`` row)."""
    from shapebench.evaluate import geodesic_rows, normalisers
    from shapebench.matching.nn import paired_distances
    from shapebench.matching.roc import roc, roc_pairs

    with ctx.timings.stage("geodesics"):
        rows, solver = geodesic_rows(b.shape, gt[q, 1], ctx.geodesic_method)
        diameter = normalisers(b.shape, ctx.geodesic_method)["geodesic_diameter"]
    with ctx.timings.stage("metrics"):
        r = ctx.param("roc_positive_radius", None)
        R = ctx.param("roc_negative_radius", 0.1)
        pairs, labels = roc_pairs(gt[q], b.shape.n_vertices, rows,
                                  positive_radius=None if r is None else r * diameter,
                                  negative_radius=None if R is None else R * diameter,
                                  negatives_per_query=int(ctx.param("roc_negatives", 10)),
                                  seed=ctx.config.seed + len(ctx.roc_labels))
        distances = paired_distances(da, db, pairs)
    ctx.solvers.add(solver)
    ctx.roc_distances.append(distances)
    ctx.roc_labels.append(labels)
    if labels.any() and not labels.all():
        _pair_row(ctx, a, b, "roc_auc", roc(distances, labels).auc, solver)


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
        art[f"target{i}_distances"] = np.linalg.norm(desc - art["reference_descriptor"], axis=1)
        art[f"target{i}_vertices"] = record.shape.vertices
        art[f"target{i}_faces"] = record.shape.faces
        art[f"target{i}_name"] = np.array(record.name)
        seen.add(record.name)
        i += 1


def _predict(ctx: CellContext, a, b, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Query rows of ``gt`` and predicted target vertices for them."""
    from shapebench.evaluate import geodesic_rows, query_points

    seed = ctx.config.seed
    method = ctx.geodesic_method
    if ctx.cell["kind"] == "method":
        q = query_points(gt[:, 0], a.shape, ctx.config.max_queries, seed)
        if a.template not in ctx.method:
            raise ValueError(f"{ctx.cell['matcher']}: no training shapes of template "
                             f"{a.template!r}")
        with ctx.timings.stage("matching"):
            return q, ctx.method[a.template].match(a.shape, b.shape, gt[q, 0])
    from shapebench.matching.base import MatchInput
    from shapebench.matching.registry import make_matcher

    matcher = make_matcher(ctx.matcher.name, **ctx.matcher.params)
    needs = matcher.info.needs
    da, db = _descriptors(ctx, a, b) if "descriptors" in needs else (None, None)
    if "spectra" in needs:
        from shapebench.geometry.spectrum import compute_spectrum

        with ctx.timings.stage("spectrum"):
            sa, sb = compute_spectrum(a.shape), compute_spectrum(b.shape)
    else:
        sa = sb = None

    def side(record, desc, spec) -> MatchInput:
        return MatchInput(record.shape, desc, None if spec is None else (lambda: spec),
                          lambda s: geodesic_rows(record.shape, s, method)[0])

    q = query_points(gt[:, 0], a.shape, ctx.config.max_queries, seed)
    with ctx.timings.stage("matching"):
        corr = matcher.match(side(a, da, sa), side(b, db, sb), queries=gt[q, 0], seed=seed)
    predicted = corr.as_point_map(a.shape.n_vertices)[gt[q, 0]]
    keep = predicted >= 0  # sparse matchers (spectral, mutual nn) leave points unmatched
    _pair_row(ctx, a, b, "coverage", float(keep.mean()))
    return q[keep], predicted[keep]


def _match_metrics(ctx: CellContext, a, b, gt: np.ndarray, gt_sym: np.ndarray | None) -> None:
    q, predicted = _predict(ctx, a, b, gt)
    with _isolated(ctx, a, b, "geodesic_error"):
        _geodesic_errors(ctx, a, b, gt, gt_sym, q, predicted)


def _geodesic_errors(ctx: CellContext, a, b, gt: np.ndarray, gt_sym: np.ndarray | None,
                     q: np.ndarray, predicted: np.ndarray) -> None:
    """Geodesic errors of one pair's predicted matches (accumulated, and ``pairs`` rows)."""
    from shapebench.evaluate import geodesic_rows, normalisers
    from shapebench.matching.geodesic_error import geodesic_error, symmetric_aware_geodesic_error

    method = ctx.geodesic_method
    gt_targets = gt[q, 1]
    with ctx.timings.stage("geodesics"):
        rows, solver = geodesic_rows(b.shape, gt_targets, method)
        rows_sym = geodesic_rows(b.shape, gt_sym[q], method)[0] if gt_sym is not None else None
        norms = normalisers(b.shape, method)
    ctx.solvers.add(solver)
    means = {}
    with ctx.timings.stage("metrics"):
        for normalization in NORMALIZATIONS:
            res = geodesic_error(predicted, gt_targets, rows, norms[normalization],
                                 normalization=normalization, geodesic_solver=solver)
            ctx.errors.setdefault(normalization, []).append(res.errors)
            means[normalization] = res.mean_error
            _pair_row(ctx, a, b, f"mean_error/{normalization}", res.mean_error, solver)
            _pair_row(ctx, a, b, f"correct@0.25/{normalization}",
                      float(np.mean(res.errors <= 0.25)), solver)
            if gt_sym is not None:
                sym = symmetric_aware_geodesic_error(predicted, gt_targets, gt_sym[q], rows, rows_sym,
                                                     norms[normalization], normalization=normalization,
                                                     geodesic_solver=solver)
                ctx.sym_errors.setdefault(normalization, []).append(sym.errors)
    pair = {"source": a.shape, "target": b.shape, "source_name": a.name, "target_name": b.name,
            "source_idx": gt[q, 0], "target_idx": predicted,
            "errors": ctx.errors["geodesic_diameter"][-1],
            "mean_error": float(means["geodesic_diameter"])}
    ctx.match_pairs.append(pair)
    ctx.artifacts["matches"] = ranked_matches(ctx.match_pairs)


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


# -- aggregation ----------------------------------------------------------------------
def _score(ctx: CellContext, metric: str, value: float, n: int, normalization: str = "",
           solver: str = "") -> None:
    ctx.rows["scores"].append({"descriptor_params": ctx.descriptor_params, "metric": metric,
                               "value": float(value), "n": int(n), "normalization": normalization,
                               "geodesic_solver": solver})


def _curve(ctx: CellContext, curve: str, x: np.ndarray, y: np.ndarray, normalization: str = "",
           solver: str = "") -> None:
    for xi, yi in zip(np.asarray(x, dtype=float), np.asarray(y, dtype=float), strict=True):
        ctx.rows["curves"].append({"curve": curve, "x": xi, "y": yi, "normalization": normalization,
                                   "geodesic_solver": solver})


def _thin(x: np.ndarray, y: np.ndarray, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    if len(x) <= n:
        return x, y
    keep = np.unique(np.linspace(0, len(x) - 1, n).round().astype(int))
    return x[keep], y[keep]


def aggregate(ctx: CellContext) -> None:
    """Turn the accumulated per-pair results into the cell's scores and curves."""
    from shapebench.matching.cmc import cmc_from_ranks
    from shapebench.matching.geodesic_error import DEFAULT_THRESHOLDS, correspondence_curve
    from shapebench.matching.roc import roc

    solver = ", ".join(sorted(ctx.solvers))
    if ctx.ranks:
        ranks = np.concatenate(ctx.ranks)
        max_rank = int(ctx.param("cmc_max_rank", 100))
        curve = cmc_from_ranks(ranks, max_rank)
        for k in CMC_KS:
            _score(ctx, f"cmc@{k}", float(np.mean(ranks <= k)), len(ranks))
        _curve(ctx, "cmc", np.arange(1, max_rank + 1), curve)
    if ctx.roc_labels:
        result = roc(np.concatenate(ctx.roc_distances), np.concatenate(ctx.roc_labels))
        _score(ctx, "roc_auc", result.auc, result.n_positive + result.n_negative, solver=solver)
        _score(ctx, "roc_eer", result.eer, result.n_positive + result.n_negative, solver=solver)
        fpr, tpr = _thin(result.fpr, result.tpr)
        _curve(ctx, "roc", fpr, tpr, solver=solver)
    for prefix, store, curve_name in (("", ctx.errors, "geodesic_error"),
                                      ("sym_", ctx.sym_errors, "geodesic_error_sym")):
        for normalization, parts in store.items():
            errors = np.concatenate(parts)
            finite = np.isfinite(errors)
            for t in ERROR_THRESHOLDS:
                _score(ctx, f"{prefix}correct@{t:g}", float(np.mean(errors <= t)), len(errors),
                       normalization, solver)
            mean = float(np.mean(errors[finite])) if finite.any() else float("nan")
            _score(ctx, f"{prefix}mean_error", mean, int(finite.sum()), normalization, solver)
            _curve(ctx, curve_name, DEFAULT_THRESHOLDS, correspondence_curve(errors, DEFAULT_THRESHOLDS),
                   normalization, solver)


def fit_method(ctx: CellContext, spec: ComponentSpec) -> dict[str, Any]:
    """Fit an end-to-end baseline (``rf``, ``cn``) on the training split, one per group.

    The baselines classify vertices into template points, so each template (one per
    TOSCA class) gets its own classifier. Returns ``template -> fitted method``.
    """
    from shapebench.evaluate import load_dataset_spec
    from shapebench.matching.template_classifiers import make_method

    source_spec = ctx.dataset_spec
    if source_spec.fit_on:
        source_spec = next(d for d in ctx.config.datasets if d.label == source_spec.fit_on)
    dataset = load_dataset_spec(source_spec)
    train = dataset.split(source_spec.train_split)
    params = {"seed": ctx.config.seed, **spec.params}
    fitted = {}
    with ctx.timings.stage("descriptor_fit"):
        for template in sorted({r.template for r in train}):
            members = [r for r in train if r.template == template]
            fitted[template] = make_method(spec.name, **params).fit(
                [r.shape for r in members], [r.template_to_vertex for r in members])
    return fitted
