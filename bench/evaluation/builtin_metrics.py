"""The built-in metrics: thin :class:`~shapebench.evaluation.metrics.Metric` wrappers of the pure
functions in :mod:`shapebench.matching` (each checked against a reference there).

- ``cmc`` (descriptor cells): the exact CMC protocol, the ground-truth vertex among the
  k nearest target vertices in descriptor space, over all ground-truth points.
- ``roc`` (descriptor cells): ROC of descriptor distances; positives are ground-truth
  pairs (or targets within ``roc_positive_radius``), negatives targets beyond
  ``roc_negative_radius``, both in units of the target's geodesic diameter.
- ``geodesic_error`` (match cells): geodesic errors of the predicted matches, normalised
  by ``sqrt(area)`` and by the geodesic diameter of the target, their correspondence
  curves on ``t in [0, 0.3]``, and the symmetry-aware variant where the dataset has a
  symmetric map. Every row names the geodesic solver that produced it.
- ``symmetry_flips`` (match cells, not a default): the fraction of queries mapped nearer
  the mirror image of their true point than the point itself, where the dataset has a
  symmetric map (FAUST_r's ``.sym.vts``): symmetry confusion point by point.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shapebench.core.schema import Key
from shapebench.evaluation.metrics import Column, Curve, Metric, MetricInfo
from shapebench.matching.cmc import cmc_exact, cmc_from_ranks
from shapebench.matching.geodesic_error import (
    DEFAULT_THRESHOLDS,
    correspondence_curve,
    geodesic_error,
    symmetric_aware_geodesic_error,
    symmetry_flips,
)
from shapebench.matching.nn import paired_distances
from shapebench.matching.roc import roc, roc_pairs

CMC_KS = (1, 10, 50)
ERROR_THRESHOLDS = (0.05, 0.1, 0.15, 0.25, 0.3)
NORMALIZATIONS = ("sqrt_area", "geodesic_diameter")
_GD = "geodesic_diameter"


def curve_rows(curve: str, x: np.ndarray, y: np.ndarray, normalization: str = "",
               solver: str = "") -> list[dict[str, Any]]:
    """``curves`` rows of one curve."""
    return [{"curve": curve, "x": xi, "y": yi, "normalization": normalization, "geodesic_solver": solver}
            for xi, yi in zip(np.asarray(x, dtype=float), np.asarray(y, dtype=float), strict=True)]


def thin(x: np.ndarray, y: np.ndarray, n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """At most ``n`` evenly spaced points of a curve (its ends kept)."""
    if len(x) <= n:
        return x, y
    keep = np.unique(np.linspace(0, len(x) - 1, n).round().astype(int))
    return x[keep], y[keep]


class CMC(Metric):
    """Cumulative match characteristic of descriptor distances (exact protocol).

    Parameters
    ----------
    cmc_max_rank : int
        Longest rank of the stored curve.
    """

    info = MetricInfo("cmc", cells="descriptor", summary="CMC at ranks 1, 10, 50 and its curve",
                      columns=tuple(Column(f"cmc@{k}", f"CMC@{k}", True, None, "%") for k in CMC_KS),
                      curves=(Curve("cmc", "CMC", "k (nearest neighbours in descriptor space)",
                                    "hit rate (%)", caption=(
                                        "CMC curves: % of ground-truth points whose true match is "
                                        "among the k nearest target vertices in descriptor space "
                                        "(the paper's Fig. 6)."), pair_points="cmc@"),),
                      pair_sort=("cmc@10", True))
    param_schema = {"cmc_max_rank": Key("int", low=1)}

    def __init__(self, cmc_max_rank: int = 100) -> None:
        self.cmc_max_rank = cmc_max_rank

    def update(self, pair, correspondence) -> list[dict[str, Any]]:
        da, db = pair.descriptors()
        with pair.timings.stage("metrics"):
            result = cmc_exact(da, db, pair.ground_truth, max_rank=int(self.cmc_max_rank))
        self.__dict__.setdefault("ranks_", []).append(result.ranks)
        return [{"metric": f"cmc@{k}", "value": result.at(k)} for k in CMC_KS]

    def compute(self) -> dict[str, list[dict[str, Any]]]:
        if not getattr(self, "ranks_", None):
            return {}
        ranks = np.concatenate(self.ranks_)
        max_rank = int(self.cmc_max_rank)
        scores = [{"metric": f"cmc@{k}", "value": float(np.mean(ranks <= k)), "n": len(ranks)}
                  for k in CMC_KS]
        curve = curve_rows("cmc", np.arange(1, max_rank + 1), cmc_from_ranks(ranks, max_rank))
        return {"scores": scores, "curves": curve}


class ROC(Metric):
    """ROC of descriptor distances over geodesically defined positives and negatives.

    Parameters
    ----------
    roc_positive_radius : float or None
        Targets within this many geodesic diameters of the ground truth are positives
        (``None``: the ground-truth vertex only).
    roc_negative_radius : float
        Targets beyond this many geodesic diameters are negatives.
    roc_negatives : int
        Negatives sampled per query point.
    seed : int
        Seed of the negative sampling (the configuration's; pair ``i`` uses ``seed + i``).
    """

    info = MetricInfo("roc", cells="descriptor", summary="ROC AUC and equal-error rate, and the curve",
                      columns=(Column("roc_auc", "ROC AUC", True, None, ""),
                               Column("roc_eer", "EER", False, None, "")),
                      curves=(Curve("roc", "ROC", "false positive rate (log scale)",
                                    "true positive rate (%)", caption=(
                                        "ROC curves of descriptor distances, log false positive "
                                        "axis (chance dotted)."), log_x=True, chance=True),))
    param_schema = {"roc_positive_radius": Key("float", above=0, none=True),
                    "roc_negative_radius": Key("float", above=0),
                    "roc_negatives": Key("int", low=1)}

    def __init__(self, roc_positive_radius: float | None = None, roc_negative_radius: float = 0.1,
                 roc_negatives: int = 10, seed: int = 0) -> None:
        self.roc_positive_radius = roc_positive_radius
        self.roc_negative_radius = roc_negative_radius
        self.roc_negatives = roc_negatives
        self.seed = seed

    def update(self, pair, correspondence) -> list[dict[str, Any]]:
        da, db = pair.descriptors()
        gt = pair.ground_truth[pair.queries]
        rows, solver = pair.geodesic_rows(gt[:, 1])
        diameter = pair.normalisers()["geodesic_diameter"]
        distances_ = self.__dict__.setdefault("distances_", [])
        labels_ = self.__dict__.setdefault("labels_", [])
        solvers_ = self.__dict__.setdefault("solvers_", set())
        r, R = self.roc_positive_radius, self.roc_negative_radius
        with pair.timings.stage("metrics"):
            pairs, labels = roc_pairs(gt, pair.target.shape.n_vertices, rows,
                                      positive_radius=None if r is None else r * diameter,
                                      negative_radius=None if R is None else R * diameter,
                                      negatives_per_query=int(self.roc_negatives),
                                      seed=self.seed + len(labels_))
            distances = paired_distances(da, db, pairs)
        solvers_.add(solver)
        distances_.append(distances)
        labels_.append(labels)
        if labels.any() and not labels.all():
            return [{"metric": "roc_auc", "value": roc(distances, labels).auc, "geodesic_solver": solver}]
        return []

    def compute(self) -> dict[str, list[dict[str, Any]]]:
        if not getattr(self, "labels_", None):
            return {}
        solver = ", ".join(sorted(self.solvers_))
        result = roc(np.concatenate(self.distances_), np.concatenate(self.labels_))
        n = result.n_positive + result.n_negative
        scores = [{"metric": "roc_auc", "value": result.auc, "n": n, "geodesic_solver": solver},
                  {"metric": "roc_eer", "value": result.eer, "n": n, "geodesic_solver": solver}]
        fpr, tpr = thin(result.fpr, result.tpr)
        return {"scores": scores, "curves": curve_rows("roc", fpr, tpr, solver=solver)}


class GeodesicError(Metric):
    """Geodesic error of predicted matches, per normalisation, and the correspondence curves.

    Scores ``correct@t`` (fraction of matches within ``t``, for t in
    :data:`ERROR_THRESHOLDS`) and ``mean_error`` per normalisation (``sqrt_area``,
    ``geodesic_diameter``); ``sym_*`` the symmetry-aware variant where the dataset has a
    symmetric map (the better of the map and its left-right flip, per pair).
    """

    info = MetricInfo("geodesic_error", cells="match",
                      summary="geodesic errors (sqrt-area and geodesic-diameter normalised)",
                      # every error column names its normalisation in its header
                      columns=tuple(Column(f"correct@{t:g}", f"≤{t:g} ÷diam", True, _GD, "%")
                                    for t in (0.05, 0.1, 0.25, 0.3))
                      + (Column("mean_error", "mean error ÷diam", False, _GD, ""),
                         Column("mean_error", "mean error ÷√area", False, "sqrt_area", ""),
                         Column("sym_correct@0.25", "sym ≤0.25 ÷diam", True, _GD, "%")),
                      curves=(
                          Curve("geodesic_error", "Correspondence (÷ geodesic diameter)",
                                "geodesic error radius (÷ geodesic diameter)",
                                "% correct correspondences", _GD, caption=(
                                    "Correspondence quality: % of matches within a geodesic "
                                    "radius, errors ÷ the target's geodesic diameter (the paper's "
                                    "Figs. 7-8)."), pair_points="correct@"),
                          Curve("geodesic_error", "Correspondence (÷ √area)",
                                "geodesic error radius (÷ √area)", "% correct correspondences",
                                "sqrt_area", caption=(
                                    "Correspondence quality with errors ÷ √area of the target."),
                                pair_points="correct@"),
                          Curve("geodesic_error_sym", "Correspondence (symmetry-aware, ÷ geodesic "
                                "diameter)", "geodesic error radius (÷ geodesic diameter)",
                                "% correct correspondences", _GD, caption=(
                                    "Symmetry-aware correspondence quality (the better of the map "
                                    "and its left-right flip per pair), ÷ geodesic diameter."))),
                      pair_sort=("mean_error/geodesic_diameter", False))

    def update(self, pair, correspondence) -> list[dict[str, Any]]:
        errors_ = self.__dict__.setdefault("errors_", {})
        sym_errors_ = self.__dict__.setdefault("sym_errors_", {})
        solvers_ = self.__dict__.setdefault("solvers_", set())
        q, predicted = correspondence.rows, correspondence.predicted
        gt_targets = pair.ground_truth[q, 1]
        rows, solver = pair.geodesic_rows(gt_targets)
        sym_targets = None if pair.symmetric_targets is None else pair.symmetric_targets[q]
        rows_sym = pair.geodesic_rows(sym_targets)[0] if sym_targets is not None else None
        norms = pair.normalisers()
        solvers_.add(solver)
        out = []
        with pair.timings.stage("metrics"):
            for normalization in NORMALIZATIONS:
                res = geodesic_error(predicted, gt_targets, rows, norms[normalization],
                                     normalization=normalization, geodesic_solver=solver)
                errors_.setdefault(normalization, []).append(res.errors)
                out += [{"metric": f"mean_error/{normalization}", "value": res.mean_error,
                         "geodesic_solver": solver},
                        {"metric": f"correct@0.25/{normalization}",
                         "value": float(np.mean(res.errors <= 0.25)), "geodesic_solver": solver}]
                if sym_targets is not None:
                    sym = symmetric_aware_geodesic_error(predicted, gt_targets, sym_targets, rows,
                                                         rows_sym, norms[normalization],
                                                         normalization=normalization,
                                                         geodesic_solver=solver)
                    sym_errors_.setdefault(normalization, []).append(sym.errors)
        return out

    def warm(self, pair, correspondence) -> None:
        """The geodesic rows at the pair's true (and mirrored) target points and the
        normalisers, into the cache; rows already there are not read."""
        _warm_rows(pair, correspondence)
        pair.normalisers()

    def last_errors(self, normalization: str = _GD) -> np.ndarray | None:
        """The errors of the latest pair (what the report draws), or ``None``."""
        parts = getattr(self, "errors_", {}).get(normalization)
        return parts[-1] if parts else None

    def compute(self) -> dict[str, list[dict[str, Any]]]:
        solver = ", ".join(sorted(getattr(self, "solvers_", ())))
        scores: list[dict[str, Any]] = []
        curves: list[dict[str, Any]] = []
        for prefix, store, curve_name in (("", getattr(self, "errors_", {}), "geodesic_error"),
                                          ("sym_", getattr(self, "sym_errors_", {}), "geodesic_error_sym")):
            for normalization, parts in store.items():
                errors = np.concatenate(parts)
                finite = np.isfinite(errors)
                for t in ERROR_THRESHOLDS:
                    scores.append({"metric": f"{prefix}correct@{t:g}", "value": float(np.mean(errors <= t)),
                                   "n": len(errors), "normalization": normalization,
                                   "geodesic_solver": solver})
                mean = float(np.mean(errors[finite])) if finite.any() else float("nan")
                scores.append({"metric": f"{prefix}mean_error", "value": mean, "n": int(finite.sum()),
                               "normalization": normalization, "geodesic_solver": solver})
                curves += curve_rows(curve_name, DEFAULT_THRESHOLDS,
                                     correspondence_curve(errors, DEFAULT_THRESHOLDS),
                                     normalization, solver)
        return {"scores": scores, "curves": curves}


class SymmetryFlips(Metric):
    """Symmetry confusion: the fraction of queries whose predicted vertex is nearer the
    left-right mirror image of the true point than the true point
    (:func:`shapebench.matching.geodesic_error.symmetry_flips`), over the cell's pairs;
    ``symmetry_flips`` (all queries pooled) and, per pair, ``symmetry_flips`` of that pair.
    Nothing where the dataset has no symmetric map. Not one of the default metrics.
    """

    info = MetricInfo("symmetry_flips", cells="match",
                      summary="fraction of matches nearer the mirrored ground truth",
                      columns=(Column("symmetry_flips", "flipped to the mirror", False, None,
                                      "%"),))

    def update(self, pair, correspondence) -> list[dict[str, Any]]:
        if pair.symmetric_targets is None:
            return []
        flips_ = self.__dict__.setdefault("flips_", [])
        solvers_ = self.__dict__.setdefault("solvers_", set())
        q, predicted = correspondence.rows, correspondence.predicted
        gt_targets, sym_targets = pair.ground_truth[q, 1], pair.symmetric_targets[q]
        rows, solver = pair.geodesic_rows(gt_targets)
        rows_sym = pair.geodesic_rows(sym_targets)[0]
        solvers_.add(solver)
        with pair.timings.stage("metrics"):
            flips = symmetry_flips(predicted, gt_targets, sym_targets, rows, rows_sym)
        flips_.append(flips)
        return [{"metric": "symmetry_flips", "value": _counted_mean(flips)[0],
                 "geodesic_solver": solver}]

    def warm(self, pair, correspondence) -> None:
        """The geodesic rows at the true and mirrored target points, into the cache."""
        if pair.symmetric_targets is not None:
            _warm_rows(pair, correspondence)

    def compute(self) -> dict[str, list[dict[str, Any]]]:
        if not getattr(self, "flips_", None):
            return {}
        value, n = _counted_mean(np.concatenate(self.flips_))
        return {"scores": [{"metric": "symmetry_flips", "value": value, "n": n,
                            "geodesic_solver": ", ".join(sorted(self.solvers_))}]}


def _warm_rows(pair, correspondence) -> None:
    """The rows :class:`GeodesicError` and :class:`SymmetryFlips` read: at the true target
    point of each matched query and, where the dataset has one, its mirror image."""
    q = correspondence.rows
    pair.ensure_geodesic_rows(pair.ground_truth[q, 1])
    if pair.symmetric_targets is not None:
        pair.ensure_geodesic_rows(pair.symmetric_targets[q])


def _counted_mean(flips: np.ndarray) -> tuple[float, int]:
    """Mean and count of the queries :func:`symmetry_flips` counts (``nan`` marks those
    left out)."""
    counted = flips[np.isfinite(flips)]
    return (float(counted.mean()) if counted.size else float("nan")), int(counted.size)
