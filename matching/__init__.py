"""Matchers and metrics: pure functions on arrays.

Descriptors are ``(n_vertices, d)`` float arrays; ground truth is ``(n_pairs, 2) int64``
(source vertex, target vertex) as from :func:`shapebench.datasets.base.ground_truth_pairs`;
geodesic distances come in as arrays or callables (never a solver object), so every
function here can be tested against a reference on small inputs.

Metrics
    :mod:`~shapebench.matching.cmc` (CMC, exact and OSD protocols),
    :mod:`~shapebench.matching.roc` (ROC, AUC, equal-error rate),
    :mod:`~shapebench.matching.geodesic_error` (correspondence curves, mean error),
    :mod:`~shapebench.matching.similarity` (similarity maps).
Matchers (each returns a :class:`~shapebench.matching.nn.Correspondence`)
    :func:`nearest_neighbor_match`, :func:`spectral_match`, :func:`zoomout_match`;
    :mod:`~shapebench.matching.fmap` (functional maps from descriptors).
    As classes with one contract (:class:`~shapebench.matching.base.Matcher`), by name:
    :func:`~shapebench.matching.registry.make_matcher` (``"nn"``, ``"fmap+zoomout"``, ...).
"""

from shapebench.matching.cmc import CMCResult, cmc_exact, cmc_from_ranks, cmc_osd
from shapebench.matching.fmap import fmap_from_descriptors
from shapebench.matching.geodesic_error import (
    DEFAULT_THRESHOLDS,
    GeodesicErrorResult,
    correspondence_curve,
    correspondence_error,
    distance_rows,
    geodesic_error,
    geodesic_errors,
    normalizer_value,
    symmetric_aware_geodesic_error,
)
from shapebench.matching.nn import (
    Correspondence,
    knn,
    nearest_neighbor_match,
    nearest_target,
    paired_distances,
    pairwise_distances,
)
from shapebench.matching.roc import (
    ROCResult,
    auc_trapezoid,
    descriptor_roc,
    equal_error_rate,
    roc,
    roc_curve,
    roc_pairs,
)
from shapebench.matching.similarity import (
    SimilarityMaps,
    similarity_maps,
    similarity_maps_from_vertex,
)
from shapebench.matching.spectral import spectral_match
from shapebench.matching.zoomout import (
    ZoomOutResult,
    fmap_from_pointmap,
    pointmap_from_fmap,
    zoomout,
    zoomout_match,
)

__all__ = [
    "DEFAULT_THRESHOLDS", "CMCResult", "Correspondence", "GeodesicErrorResult", "ROCResult",
    "SimilarityMaps", "ZoomOutResult", "auc_trapezoid", "cmc_exact", "cmc_from_ranks", "cmc_osd",
    "correspondence_curve", "correspondence_error", "descriptor_roc", "distance_rows", "equal_error_rate",
    "fmap_from_descriptors", "fmap_from_pointmap", "geodesic_error",
    "geodesic_errors", "knn", "nearest_neighbor_match", "nearest_target", "normalizer_value",
    "paired_distances", "pairwise_distances", "pointmap_from_fmap", "roc", "roc_curve",
    "roc_pairs", "similarity_maps", "similarity_maps_from_vertex", "spectral_match",
    "symmetric_aware_geodesic_error", "zoomout", "zoomout_match",
]
