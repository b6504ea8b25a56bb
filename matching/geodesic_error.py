"""Correspondence quality as geodesic error (Kim et al. 2011, the Princeton protocol).

For a map that sends source query ``q`` to target vertex ``p_q`` whose ground truth is
``g_q``, the error is the geodesic distance on the *target* between ``p_q`` and ``g_q``,
divided by a normaliser: ``sqrt(area)`` of the target (Kim et al.) or its geodesic
diameter (as the paper does). The correspondence curve is the fraction of queries with
error ``<= t`` for thresholds ``t`` in ``[0, 0.3]`` (61 values by default).

Geodesic distances come in as plain arrays (or a callable returning them), so the metric
does not depend on any solver; the solver's name is carried into the result
(``geodesic_solver``) because numbers from different solvers are not comparable.

Conventions
-----------
- A prediction equal to its ground-truth vertex has error exactly 0 (approximate solvers
  such as the heat method do not return exactly 0 at the source).
- An unmatched query (target ``-1``) has infinite error: it counts as a miss at every
  threshold and is left out of ``mean_error``; ``n_unmatched`` says how many there were.
- Symmetry-aware evaluation (:func:`symmetric_aware_geodesic_error`) follows Kim et al.:
  the whole map is scored against the ground truth and against its left-right flipped
  version, and the better of the two *maps* (lower mean error) is kept. This is a per-map
  choice, not a per-point minimum (which would reward maps that mix the two).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DistanceInput = np.ndarray | Callable[[np.ndarray], np.ndarray]
"""Geodesic distances on one shape: a ``(n_rows, n_vertices)`` array whose row ``q`` holds
the distances from the ``q``-th source vertex of the call, or a callable
``f(sources (s,) int64) -> (s, n_vertices)`` array (e.g.
``lambda s: GeodesicSolver(shape, method).distances(s).distances``)."""

DEFAULT_THRESHOLDS = np.linspace(0.0, 0.3, 61)
NORMALIZATIONS = ("sqrt_area", "geodesic_diameter", "none")


def distance_rows(distances: DistanceInput, sources: np.ndarray, n_vertices: int | None = None,
                  name: str = "distances") -> np.ndarray:
    """Rows of geodesic distances from ``sources``, ``(len(sources), n_vertices) float64``.

    With an array, it must already be row-aligned with ``sources`` (row ``q`` = distances
    from ``sources[q]``). With a callable, it is called once on the unique sources.
    """
    sources = np.asarray(sources, dtype=np.int64).ravel()
    if callable(distances):
        uniq, inverse = np.unique(sources, return_inverse=True)
        rows = np.asarray(distances(uniq), dtype=np.float64)
        if rows.ndim != 2 or rows.shape[0] != uniq.size:
            raise ValueError(f"{name}: the callable returned shape {rows.shape} for "
                             f"{uniq.size} sources")
        rows = rows[inverse]
    else:
        rows = np.asarray(distances, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[0] != sources.size:
            raise ValueError(f"{name} must have one row per query ({sources.size}), got shape "
                             f"{rows.shape}")
    if n_vertices is not None and rows.shape[1] != n_vertices:
        raise ValueError(f"{name} has {rows.shape[1]} columns, the shape has {n_vertices} "
                         "vertices")
    if np.isnan(rows).any():
        raise ValueError(f"{name} contains NaN")
    return rows


def normalizer_value(normalization: str, area: float | None = None,
                     distances: np.ndarray | None = None) -> float:
    """The number errors are divided by.

    Parameters
    ----------
    normalization : {"sqrt_area", "geodesic_diameter", "none"}
    area : float
        Surface area of the target, for ``"sqrt_area"``.
    distances : array
        Geodesic distances on the target, for ``"geodesic_diameter"``: the largest finite
        entry is used. All-pairs distances give the diameter; rows from a sample of
        sources (e.g. 100 FPS points) give a lower bound that is tight in practice.
    """
    if normalization == "sqrt_area":
        if area is None or not area > 0:
            raise ValueError("sqrt_area normalisation needs a positive area")
        return float(np.sqrt(area))
    if normalization == "geodesic_diameter":
        if distances is None:
            raise ValueError("geodesic_diameter normalisation needs geodesic distances")
        d = np.asarray(distances, dtype=np.float64)
        d = d[np.isfinite(d)]
        if d.size == 0 or not d.max() > 0:
            raise ValueError("geodesic distances have no positive finite entry")
        return float(d.max())
    if normalization == "none":
        return 1.0
    raise ValueError(f"unknown normalization {normalization!r}; choose from {NORMALIZATIONS}")


def geodesic_errors(predicted: np.ndarray, ground_truth: np.ndarray,
                    distances_from_gt: DistanceInput) -> np.ndarray:
    """Raw (un-normalised) geodesic error of each query, ``(n,) float64``.

    Parameters
    ----------
    predicted : (n,) int
        Predicted target vertex of each query; ``-1`` for unmatched (error ``inf``).
    ground_truth : (n,) int
        Ground-truth target vertex of each query.
    distances_from_gt : DistanceInput
        Target-shape geodesic distances from ``ground_truth`` (row ``q`` from
        ``ground_truth[q]``), or a callable.
    """
    predicted = np.asarray(predicted, dtype=np.int64).ravel()
    ground_truth = np.asarray(ground_truth, dtype=np.int64).ravel()
    if predicted.shape != ground_truth.shape:
        raise ValueError(f"predicted ({predicted.size}) and ground truth ({ground_truth.size}) "
                         "differ in length")
    rows = distance_rows(distances_from_gt, ground_truth, name="distances_from_gt")
    if predicted.size and predicted.max() >= rows.shape[1]:
        raise ValueError(f"predicted vertex {predicted.max()} out of range "
                         f"({rows.shape[1]} target vertices)")
    matched = predicted >= 0
    errors = np.full(predicted.size, np.inf)
    errors[matched] = rows[np.flatnonzero(matched), predicted[matched]]
    errors[predicted == ground_truth] = 0.0
    return errors


def correspondence_curve(errors: np.ndarray, thresholds: np.ndarray = DEFAULT_THRESHOLDS
                         ) -> np.ndarray:
    """Fraction of ``errors`` ``<= t`` for each threshold, ``(n_thresholds,) float64``."""
    errors = np.sort(np.asarray(errors, dtype=np.float64).ravel())
    if errors.size == 0:
        raise ValueError("no errors to build a curve from")
    counts = np.searchsorted(errors, np.asarray(thresholds, dtype=np.float64), side="right")
    return counts / errors.size


@dataclass(frozen=True)
class GeodesicErrorResult:
    """Normalised geodesic errors of one map and their correspondence curve.

    Attributes
    ----------
    errors : (n,) float64
        Normalised error per query (``inf`` for unmatched).
    thresholds : (t,) float64
    curve : (t,) float64
        Fraction of queries with error ``<= thresholds``.
    mean_error : float
        Mean normalised error over matched queries.
    auc : float
        Area under the curve divided by the threshold range (1 = all errors 0).
    normalization : str
        ``"sqrt_area"``, ``"geodesic_diameter"`` or ``"none"``.
    normalizer : float
        The value errors were divided by.
    geodesic_solver : str
        Which solver produced the distances (a column of the results).
    symmetric_aware : bool
        Whether this is the better-of-map-and-flip variant.
    used_symmetric : bool
        For the symmetric-aware variant, whether the flipped ground truth won.
    n_unmatched : int
    """

    errors: np.ndarray
    thresholds: np.ndarray
    curve: np.ndarray
    mean_error: float
    auc: float
    normalization: str
    normalizer: float
    geodesic_solver: str
    symmetric_aware: bool = False
    used_symmetric: bool = False
    n_unmatched: int = 0

    def at(self, t: float) -> float:
        """Fraction of queries with error ``<= t`` (any ``t``, not only a grid value)."""
        return float(np.mean(self.errors <= t))

    def summary(self) -> dict:
        """Scalars for a results table."""
        return {"mean_error": self.mean_error, "auc": self.auc,
                "normalization": self.normalization, "normalizer": self.normalizer,
                "geodesic_solver": self.geodesic_solver,
                "symmetric_aware": self.symmetric_aware, "used_symmetric": self.used_symmetric,
                "n_queries": int(self.errors.size), "n_unmatched": self.n_unmatched}


def _result(raw: np.ndarray, normalizer: float, normalization: str, geodesic_solver: str,
            thresholds: np.ndarray, symmetric_aware: bool = False,
            used_symmetric: bool = False) -> GeodesicErrorResult:
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"unknown normalization {normalization!r}; choose from {NORMALIZATIONS}")
    if not normalizer > 0:
        raise ValueError(f"normalizer must be positive, got {normalizer}")
    thresholds = np.asarray(thresholds, dtype=np.float64)
    if thresholds.ndim != 1 or thresholds.size < 2 or np.any(np.diff(thresholds) <= 0):
        raise ValueError("thresholds must be an increasing 1-D array of at least 2 values")
    errors = raw / float(normalizer)
    curve = correspondence_curve(errors, thresholds)
    finite = np.isfinite(errors)
    mean_error = float(errors[finite].mean()) if finite.any() else float("inf")
    area = np.sum(np.diff(thresholds) * 0.5 * (curve[1:] + curve[:-1]))
    auc = float(area / (thresholds[-1] - thresholds[0]))
    return GeodesicErrorResult(errors, thresholds, curve, mean_error, auc, normalization,
                               float(normalizer), geodesic_solver, symmetric_aware,
                               used_symmetric, int((~finite).sum()))


def geodesic_error(predicted: np.ndarray, ground_truth: np.ndarray,
                   distances_from_gt: DistanceInput, normalizer: float,
                   normalization: str = "sqrt_area", geodesic_solver: str = "unknown",
                   thresholds: np.ndarray = DEFAULT_THRESHOLDS) -> GeodesicErrorResult:
    """Normalised geodesic errors and correspondence curve of a map.

    Parameters
    ----------
    predicted : (n,) int
        Predicted target vertex of each query (``-1``: unmatched).
    ground_truth : (n,) int
        Ground-truth target vertex of each query.
    distances_from_gt : DistanceInput
        Target geodesic distances from ``ground_truth`` (row-aligned array or callable).
    normalizer : float
        See :func:`normalizer_value`.
    normalization : {"sqrt_area", "geodesic_diameter", "none"}
        The name of the normaliser, recorded in the result.
    geodesic_solver : str
        Name of the solver that produced the distances, recorded in the result.
    thresholds : (t,) float array
        Increasing; default ``np.linspace(0, 0.3, 61)``.
    """
    raw = geodesic_errors(predicted, ground_truth, distances_from_gt)
    return _result(raw, normalizer, normalization, geodesic_solver, thresholds)


def symmetric_aware_geodesic_error(predicted: np.ndarray, ground_truth: np.ndarray,
                                   ground_truth_symmetric: np.ndarray,
                                   distances_from_gt: DistanceInput,
                                   distances_from_gt_symmetric: DistanceInput | None,
                                   normalizer: float, normalization: str = "sqrt_area",
                                   geodesic_solver: str = "unknown",
                                   thresholds: np.ndarray = DEFAULT_THRESHOLDS
                                   ) -> GeodesicErrorResult:
    """The better of the map scored against the ground truth and against its flip.

    Parameters
    ----------
    ground_truth_symmetric : (n,) int
        The left-right flipped ground-truth target of each query.
    distances_from_gt_symmetric : DistanceInput or None
        Distances from ``ground_truth_symmetric``; ``None`` when ``distances_from_gt`` is a
        callable (it is then used for both).

    Returns
    -------
    GeodesicErrorResult
        ``symmetric_aware=True``; ``used_symmetric`` tells which ground truth gave the
        lower mean error (ties keep the direct one). Per-map choice, see the module notes.
    """
    if distances_from_gt_symmetric is None:
        if not callable(distances_from_gt):
            raise ValueError("give distances_from_gt_symmetric, or a callable distances_from_gt")
        distances_from_gt_symmetric = distances_from_gt
    direct = geodesic_errors(predicted, ground_truth, distances_from_gt)
    flipped = geodesic_errors(predicted, ground_truth_symmetric, distances_from_gt_symmetric)
    use_flip = _mean_key(flipped) < _mean_key(direct)
    return _result(flipped if use_flip else direct, normalizer, normalization, geodesic_solver,
                   thresholds, symmetric_aware=True, used_symmetric=bool(use_flip))


def symmetry_flips(predicted: np.ndarray, ground_truth: np.ndarray,
                   ground_truth_symmetric: np.ndarray, distances_from_gt: DistanceInput,
                   distances_from_gt_symmetric: DistanceInput) -> np.ndarray:
    """Which queries land nearer the mirror image of their true point than the point itself.

    The point-level measure of symmetry confusion: where the symmetry-aware error
    (:func:`symmetric_aware_geodesic_error`) forgives a map flipped as a whole, this
    counts every query whose predicted vertex is strictly nearer (geodesically) to the
    left-right mirrored ground truth than to the ground truth, so a map with one limb pair
    swapped shows it. Queries whose true point is its own mirror image (on the symmetry
    plane) and unmatched queries are left out.

    Returns
    -------
    (n,) float64
        1.0 for a flipped query, 0.0 for one that is not, ``nan`` for one left out.
    """
    direct = geodesic_errors(predicted, ground_truth, distances_from_gt)
    mirrored = geodesic_errors(predicted, ground_truth_symmetric, distances_from_gt_symmetric)
    out = (mirrored < direct).astype(np.float64)
    out[(np.asarray(ground_truth) == np.asarray(ground_truth_symmetric)) | ~np.isfinite(direct)] = np.nan
    return out


def _mean_key(raw: np.ndarray) -> tuple[int, float]:
    """Sort key: fewer unmatched first, then lower mean error."""
    finite = np.isfinite(raw)
    return int((~finite).sum()), float(raw[finite].mean()) if finite.any() else np.inf


def correspondence_error(correspondence, gt_pairs: np.ndarray,
                         target_distances: Callable[[np.ndarray], np.ndarray],
                         normalizer: float, normalization: str = "sqrt_area",
                         geodesic_solver: str = "unknown",
                         gt_pairs_symmetric: np.ndarray | None = None,
                         thresholds: np.ndarray = DEFAULT_THRESHOLDS
                         ) -> tuple[GeodesicErrorResult, GeodesicErrorResult | None]:
    """Thin wrapper: geodesic error of a matcher's output on the ground-truth pairs.

    Parameters
    ----------
    correspondence : shapebench.matching.nn.Correspondence
        A dense map (every source vertex) or a sparse one (spectral matching); only the
        ground-truth pairs whose source vertex it covers are scored.
    gt_pairs : (n_pairs, 2) int
        Ground truth (source vertex, target vertex).
    target_distances : callable
        ``f(sources) -> (len(sources), n_target)`` geodesic distances on the target.
    normalizer, normalization, geodesic_solver, thresholds
        As in :func:`geodesic_error`.
    gt_pairs_symmetric : (n_pairs, 2) int, optional
        The flipped ground truth, row-aligned with ``gt_pairs`` (same source column);
        when given, the symmetric-aware result is returned too.

    Returns
    -------
    direct : GeodesicErrorResult
    symmetric_aware : GeodesicErrorResult or None
    """
    gt = np.asarray(gt_pairs, dtype=np.int64).reshape(-1, 2)
    source = np.asarray(correspondence.source, dtype=np.int64)
    size = int(max(source.max(initial=-1), gt[:, 0].max(initial=-1))) + 1
    point_map = np.full(size, -2, dtype=np.int64)  # -2: not covered by the map
    point_map[source] = correspondence.target
    rows = np.flatnonzero(point_map[gt[:, 0]] != -2)
    if rows.size == 0:
        raise ValueError("the correspondence covers none of the ground-truth source points")
    predicted = point_map[gt[rows, 0]]
    direct = geodesic_error(predicted, gt[rows, 1], target_distances, normalizer, normalization,
                            geodesic_solver, thresholds)
    if gt_pairs_symmetric is None:
        return direct, None
    sym = np.asarray(gt_pairs_symmetric, dtype=np.int64).reshape(-1, 2)
    if sym.shape != gt.shape or not np.array_equal(sym[:, 0], gt[:, 0]):
        raise ValueError("gt_pairs_symmetric must be row-aligned with gt_pairs "
                         "(same length, same source column)")
    aware = symmetric_aware_geodesic_error(predicted, gt[rows, 1], sym[rows, 1],
                                           target_distances, None, normalizer, normalization,
                                           geodesic_solver, thresholds)
    return direct, aware
