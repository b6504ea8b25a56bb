"""Geodesic error curves: values by hand, monotone, reaching 1, symmetric per-map choice."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from shapebench.geometry.primitives import grid_strip
from shapebench.matching.geodesic_error import (
    DEFAULT_THRESHOLDS,
    correspondence_curve,
    correspondence_error,
    geodesic_error,
    geodesic_errors,
    normalizer_value,
    symmetric_aware_geodesic_error,
    symmetry_flips,
)
from shapebench.matching.nn import Correspondence


def _line(n: int) -> np.ndarray:
    pos = np.arange(n, dtype=float)
    return np.abs(pos[:, None] - pos[None, :])


def test_errors_by_hand():
    d = _line(10)
    gt = np.array([0, 3, 5, 9])
    pred = np.array([0, 5, -1, 6])
    raw = geodesic_errors(pred, gt, d[gt])
    np.testing.assert_array_equal(raw, [0.0, 2.0, np.inf, 3.0])
    res = geodesic_error(pred, gt, d[gt], normalizer=10.0, normalization="geodesic_diameter",
                         geodesic_solver="exact-line", thresholds=np.array([0.0, 0.2, 0.3]))
    np.testing.assert_allclose(res.errors, [0.0, 0.2, np.inf, 0.3])
    np.testing.assert_allclose(res.curve, [0.25, 0.5, 0.75])
    assert res.mean_error == pytest.approx(0.5 / 3) and res.n_unmatched == 1
    assert res.normalization == "geodesic_diameter" and res.geodesic_solver == "exact-line"
    assert res.summary()["geodesic_solver"] == "exact-line"
    # the callable form gives the same
    same = geodesic_errors(pred, gt, lambda s: d[s])
    np.testing.assert_array_equal(same, raw)


def test_prediction_on_ground_truth_is_zero_even_with_approximate_distances():
    d = _line(5) + 1e-3  # an approximate solver: not exactly 0 at the source
    raw = geodesic_errors(np.array([2, 3]), np.array([2, 1]), d[[2, 1]])
    assert raw[0] == 0.0 and raw[1] == pytest.approx(2.001)


def test_curve_monotone_and_reaches_one(rng):
    strip = grid_strip(30, 10)
    e, w, n = strip.edges(), strip.edge_lengths(), strip.n_vertices
    graph = sp.csr_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), (n, n))
    gt = rng.choice(n, 100, replace=False)
    dist = csgraph.dijkstra(graph, indices=gt)
    pred = rng.integers(0, n, 100)
    norm = normalizer_value("sqrt_area", area=strip.area)
    res = geodesic_error(pred, gt, dist, norm, "sqrt_area", "dijkstra")
    assert np.all(np.diff(res.curve) >= 0)
    np.testing.assert_array_equal(res.thresholds, DEFAULT_THRESHOLDS)
    wide = np.linspace(0, res.errors.max(), 50)
    assert correspondence_curve(res.errors, wide)[-1] == 1.0
    brute = [np.mean(res.errors <= t) for t in DEFAULT_THRESHOLDS]
    np.testing.assert_allclose(res.curve, brute)
    assert 0 < res.auc < 1
    perfect = geodesic_error(gt, gt, dist, norm, "sqrt_area", "dijkstra")
    assert perfect.mean_error == 0.0 and perfect.auc == 1.0 and perfect.curve.min() == 1.0


def test_normalizer_values():
    assert normalizer_value("sqrt_area", area=4.0) == 2.0
    assert normalizer_value("geodesic_diameter", distances=np.array([[0, 3.0], [np.inf, 1]])) == 3.0
    assert normalizer_value("none") == 1.0
    with pytest.raises(ValueError):
        normalizer_value("sqrt_area")
    with pytest.raises(ValueError, match="unknown"):
        normalizer_value("bbox")


def test_symmetric_aware_is_a_per_map_choice():
    d = _line(20)
    gt = np.array([2, 4, 6, 8])
    gt_sym = 19 - gt  # "left-right flip" of the line
    flipped_map = gt_sym.copy()
    flipped_map[0] = 2  # one point right, the rest flipped
    direct = geodesic_error(flipped_map, gt, d[gt], 1.0, "none")
    aware = symmetric_aware_geodesic_error(flipped_map, gt, gt_sym, d[gt], d[gt_sym], 1.0,
                                           "none", "exact-line")
    assert aware.used_symmetric and aware.symmetric_aware
    assert aware.mean_error < direct.mean_error
    # per map, not per point: the point matched to the direct ground truth keeps its
    # error against the flipped ground truth (a per-point minimum would give 0)
    np.testing.assert_array_equal(aware.errors, np.abs(flipped_map - gt_sym))
    assert aware.errors[0] == 15.0
    # a map that is right directly keeps the direct ground truth
    keep = symmetric_aware_geodesic_error(gt, gt, gt_sym, lambda s: d[s], None, 1.0, "none")
    assert not keep.used_symmetric and keep.mean_error == 0.0


def test_symmetry_flips_against_dijkstra_on_a_mirrored_strip(rng):
    """A grid strip mirrored in x: per query, is the predicted vertex strictly nearer the
    mirrored true point than the true point? Checked against scipy's Dijkstra on the
    edge graph, point by point; the strip's middle column (its own mirror) is left out."""
    strip = grid_strip(9, 5)
    v, f = strip.vertices, strip.faces
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    lengths = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    graph = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(len(v),) * 2).tocsr()
    dist = csgraph.dijkstra(graph, directed=False)
    mirror_xy = np.stack([v[:, 0].max() + v[:, 0].min() - v[:, 0], v[:, 1]], axis=1)
    mirror = np.array([np.argmin(np.linalg.norm(v[:, :2] - p, axis=1)) for p in mirror_xy])
    gt = rng.choice(len(v), 30, replace=False)
    predicted = rng.integers(0, len(v), 30)
    predicted[:8] = mirror[gt[:8]]  # some mapped exactly onto the mirror image
    predicted[8:12] = gt[8:12]
    got = symmetry_flips(predicted, gt, mirror[gt], dist[gt], dist[mirror[gt]])
    for q in range(30):
        if gt[q] == mirror[gt[q]]:
            assert np.isnan(got[q])
        else:
            assert got[q] == float(dist[mirror[gt[q]], predicted[q]] < dist[gt[q], predicted[q]])
    assert np.nansum(got[:8]) == np.sum(gt[:8] != mirror[gt[:8]]) and np.nansum(got[8:12]) == 0
    unmatched = predicted.copy()
    unmatched[0] = -1
    assert np.isnan(symmetry_flips(unmatched, gt, mirror[gt], dist[gt], dist[mirror[gt]])[0])


def test_bad_input():
    d = _line(5)
    with pytest.raises(ValueError, match="one row per query"):
        geodesic_errors(np.array([0, 1]), np.array([0, 1]), d)
    with pytest.raises(ValueError, match="out of range"):
        geodesic_errors(np.array([7]), np.array([0]), d[[0]])
    with pytest.raises(ValueError, match="increasing"):
        geodesic_error(np.array([0]), np.array([0]), d[[0]], 1.0, "none",
                       thresholds=np.array([0.3, 0.1]))


def test_correspondence_error_wrapper():
    d = _line(20)
    gt = np.stack([np.arange(10), np.arange(10) + 5], 1)
    gt_sym = np.stack([np.arange(10), 19 - (np.arange(10) + 5)], 1)
    # a sparse map covering source points 0, 3, 4 (4 declined), plus a point outside the GT
    corr = Correspondence(np.array([0, 3, 4, 15]), np.array([5, 10, -1, 0]),
                          np.ones(4), "test")
    direct, aware = correspondence_error(corr, gt, lambda s: d[s], 2.0, "none", "exact-line",
                                         gt_sym)
    np.testing.assert_array_equal(direct.errors, [0.0, 1.0, np.inf])  # |5-5|, |10-8| / 2
    assert direct.n_unmatched == 1 and direct.geodesic_solver == "exact-line"
    assert aware is not None and not aware.used_symmetric
    with pytest.raises(ValueError, match="row-aligned"):
        correspondence_error(corr, gt, lambda s: d[s], 1.0, "none", gt_pairs_symmetric=gt[:5])
    with pytest.raises(ValueError, match="covers none"):
        correspondence_error(Correspondence(np.array([15]), np.array([1]), np.ones(1), "t"),
                             gt, lambda s: d[s], 1.0, "none")
