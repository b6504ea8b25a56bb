"""Distances, k nearest neighbours, the NN matcher and farthest point sampling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from shapebench.geometry.primitives import icosphere
from shapebench.matching.nn import (
    Correspondence,
    knn,
    nearest_neighbor_match,
    paired_distances,
    pairwise_distances,
)


@pytest.mark.parametrize("metric", ["euclidean", "sqeuclidean", "cosine"])
def test_pairwise_distances_match_scipy(rng, metric):
    x = rng.standard_normal((37, 9)).astype(np.float32)
    y = rng.standard_normal((53, 9)).astype(np.float32)
    ours = pairwise_distances(x, y, metric)
    ref = cdist(x.astype(np.float64), y.astype(np.float64), metric)
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10)
    pairs = np.stack([rng.integers(0, 37, 100), rng.integers(0, 53, 100)], axis=1)
    np.testing.assert_allclose(paired_distances(x, y, pairs, metric), ref[pairs[:, 0], pairs[:, 1]],
                               rtol=1e-10, atol=1e-10)


def test_knn_matches_argsort_and_is_chunk_independent(rng):
    x = rng.standard_normal((120, 5))
    y = rng.standard_normal((300, 5))
    ref = cdist(x, y)
    idx, dist = knn(x, y, k=7, chunk_size=17)
    np.testing.assert_array_equal(idx, np.argsort(ref, axis=1)[:, :7])
    np.testing.assert_allclose(dist, np.sort(ref, axis=1)[:, :7], rtol=1e-10)
    idx2, _ = knn(x, y, k=7, chunk_size=1000)
    np.testing.assert_array_equal(idx, idx2)
    full, _ = knn(x, y, k=300)
    np.testing.assert_array_equal(full, np.argsort(ref, axis=1, kind="stable"))


def test_nn_exact_on_identical_shapes(rng):
    """A shape against its own vertex-permuted copy: descriptors equal row for row."""
    shape = icosphere(3)
    perm = rng.permutation(shape.n_vertices)
    copy = shape.permuted(perm)  # copy vertex a is shape vertex perm[a]
    inverse = np.argsort(perm)
    features = np.concatenate([shape.vertices, shape.vertices ** 2, np.sin(3 * shape.vertices)], 1)
    source = features.astype(np.float32)
    target = features[perm].astype(np.float32)
    for metric in ("euclidean", "cosine"):
        match = nearest_neighbor_match(source, target, metric=metric, chunk_size=100)
        np.testing.assert_array_equal(match.target, inverse)
        # euclidean distances are recomputed from differences: exactly 0
        np.testing.assert_allclose(match.confidence, 0.0, atol=0 if metric == "euclidean" else 1e-12)
    mutual = nearest_neighbor_match(source, target, mutual=True)
    np.testing.assert_array_equal(mutual.target, inverse)
    assert copy.n_vertices == shape.n_vertices


def test_mutual_filter_matches_definition(rng):
    x = rng.standard_normal((80, 4))
    y = rng.standard_normal((60, 4))
    d = cdist(x, y)
    fwd, back = d.argmin(1), d.argmin(0)
    expected = np.where(back[fwd] == np.arange(80), fwd, -1)
    match = nearest_neighbor_match(x, y, mutual=True, chunk_size=7)
    np.testing.assert_array_equal(match.target, expected)
    assert 0 < (expected >= 0).sum() < 80  # the filter did something, and not everything
    np.testing.assert_array_equal(match.matched, expected >= 0)
    dense = match.as_point_map(80)
    np.testing.assert_array_equal(dense, expected)


def test_bad_descriptors_are_rejected(rng):
    x = rng.standard_normal((10, 3))
    with pytest.raises(ValueError, match="dimensions differ"):
        nearest_neighbor_match(x, rng.standard_normal((10, 4)))
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        nearest_neighbor_match(bad, x)
    with pytest.raises(ValueError, match="metric"):
        nearest_neighbor_match(x, x, metric="manhattan")


def test_correspondence_is_a_plain_record():
    c = Correspondence(np.array([0, 2]), np.array([5, -1]), np.array([1.0, 0.0]), "x")
    assert c.matched.tolist() == [True, False]
    assert c.as_point_map(3).tolist() == [5, -1, -1]
