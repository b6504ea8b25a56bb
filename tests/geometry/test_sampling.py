"""Farthest point sampling: determinism and spread."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from scipy.spatial.distance import cdist

from shapebench.geometry.geodesics import all_pairs
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.sampling import farthest_point_sampling, farthest_points
from shapebench.geometry.shape import Shape


@pytest.fixture(scope="module")
def sphere():
    return icosphere(3)  # 642 vertices


def _min_pairwise(D: np.ndarray, idx: np.ndarray) -> float:
    sub = D[np.ix_(idx, idx)]
    return float(sub[~np.eye(idx.size, dtype=bool)].min())


@pytest.mark.parametrize("metric", ["euclidean", "geodesic"])
def test_seeded_determinism(sphere, metric):
    a = farthest_point_sampling(sphere, 20, seed=4, metric=metric)
    b = farthest_point_sampling(sphere, 20, seed=4, metric=metric)
    c = farthest_point_sampling(sphere, 20, seed=5, metric=metric)
    assert a.dtype == np.int64 and a.shape == (20,)
    np.testing.assert_array_equal(a, b)
    assert a[0] == np.random.default_rng(4).integers(sphere.n_vertices)
    assert a[0] != c[0]
    assert len(np.unique(a)) == 20


@pytest.mark.parametrize("metric", ["euclidean", "geodesic"])
def test_spread_beats_random(sphere, metric):
    if metric == "euclidean":
        V = sphere.vertices
        D = np.linalg.norm(V[:, None] - V[None], axis=2)
    else:
        # Row i = distances from source i, exactly what the sampler sees.
        D = all_pairs(sphere, "fmm", cache=False, progress=False, symmetrize=False)
    k = 30
    fps = farthest_point_sampling(sphere, k, seed=0, metric=metric)
    rng = np.random.default_rng(0)
    random_best = max(_min_pairwise(D, rng.choice(sphere.n_vertices, k, replace=False))
                      for _ in range(20))
    assert _min_pairwise(D, fps) > random_best
    # Greedy FPS: each sample is at least as far from the earlier ones as any vertex is
    # from the final sample set (the covering radius) - what makes it a 2-approximation.
    sub = D[np.ix_(fps, fps)]  # sub[j, i]: from sample j to sample i
    spread_at_pick = min(sub[:i, i].min() for i in range(1, k))
    covering = D[fps].min(axis=0).max()
    assert spread_at_pick >= covering - 1e-6


def test_all_vertices_and_bad_k(sphere):
    small = icosphere(1)
    everything = farthest_point_sampling(small, small.n_vertices, seed=0)
    np.testing.assert_array_equal(np.sort(everything), np.arange(small.n_vertices))
    with pytest.raises(ValueError, match="k must be"):
        farthest_point_sampling(sphere, 0)
    with pytest.raises(ValueError, match="k must be"):
        farthest_point_sampling(sphere, sphere.n_vertices + 1)
    with pytest.raises(ValueError, match="metric"):
        farthest_point_sampling(sphere, 3, metric="manhattan")


def _fps_reference(dist: np.ndarray, n: int, first: int) -> list[int]:
    picked = [first]
    for _ in range(n - 1):
        min_d = dist[picked].min(axis=0)
        picked.append(int(np.argmax(min_d)))
    return picked


def test_farthest_points_matches_brute_force_reference(rng):
    shape = icosphere(2)
    e = shape.edges()
    w = shape.edge_lengths()
    n = shape.n_vertices
    graph = sp.csr_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), (n, n))
    all_d = csgraph.dijkstra(graph)
    picked = farthest_points(lambda v: all_d[v], 12, first=5)
    assert picked.tolist() == _fps_reference(all_d, 12, 5)
    euclid = farthest_points(shape.vertices, 10)
    assert euclid.tolist() == _fps_reference(cdist(shape.vertices, shape.vertices), 10, 0)
    pool = rng.choice(n, 40, replace=False)
    sub = farthest_points(lambda v: all_d[v], 8, candidates=pool)
    assert set(sub.tolist()) <= set(pool.tolist()) and len(set(sub.tolist())) == 8
    assert sub[0] == pool[0]


def test_coincident_points_are_never_picked_twice():
    # Points 0 and 1 coincide: the old matching.nn sampler picked [0, 2, 0].
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert farthest_points(points, 3).tolist() == [0, 2, 1]
    # All points equal: every pick has distance 0 to the chosen set; still distinct.
    same = np.zeros((5, 3))
    assert sorted(farthest_points(same, 5, first=3).tolist()) == [0, 1, 2, 3, 4]
    # Within candidates, and through the Shape wrapper (a duplicated vertex).
    assert farthest_points(points, 2, candidates=np.array([0, 1])).tolist() == [0, 1]
    assert farthest_points(points, 2, candidates=np.array([2, 2, 0])).tolist() == [2, 0]
    shape = Shape(np.vstack([points, [[0.0, 1.0, 0.0]]]), np.array([[0, 2, 3], [1, 3, 2]]))
    picked = farthest_point_sampling(shape, 4, seed=0)
    assert sorted(picked.tolist()) == [0, 1, 2, 3]


def test_farthest_points_rejects_bad_requests():
    points = np.eye(3)
    with pytest.raises(ValueError, match="cannot pick 4 samples from 3"):
        farthest_points(points, 4)
    with pytest.raises(ValueError, match="cannot pick 0"):
        farthest_points(points, 0)
    with pytest.raises(ValueError, match="cannot pick 2 samples from 1"):
        farthest_points(points, 2, candidates=np.array([1, 1]))


def test_euclidean_distances_are_numpys_norm_bit_for_bit(rng):
    # The array path's distances are np.linalg.norm's (the same sums in the same order),
    # so its samples are those of the norm through a callable, ties included.
    from shapebench.geometry.sampling import _euclidean_from

    for scale in (1e-3, 1.0, 1e3):
        points = rng.normal(size=(2000, 3)) * scale
        dist = _euclidean_from(points)
        for v in rng.integers(0, len(points), 6):
            assert np.array_equal(dist(int(v)), np.linalg.norm(points - points[v], axis=1))
    points = np.round(rng.normal(size=(3000, 3)), 1)  # a coarse grid: many exact ties
    by_norm = farthest_points(lambda v: np.linalg.norm(points - points[v], axis=1), 400, first=7)
    assert farthest_points(points, 400, first=7).tolist() == by_norm.tolist()
    with pytest.raises(ValueError, match="points must be"):
        _euclidean_from(np.zeros(5))


def test_sample_partition_of_unity_matches_brute_force_reference(rng):
    """Each point's 4 nearest samples by scipy's cdist, weights (1 - (d / rho)^2)^2 with rho
    the 5th nearest, normalised: the same indices and weights; rows sum to 1 and the
    nearest sample weighs most."""
    from shapebench.geometry.sampling import sample_partition_of_unity

    points = rng.standard_normal((400, 3))
    samples = np.sort(rng.choice(400, 60, replace=False))
    nearest, weights = sample_partition_of_unity(points, samples)
    d = cdist(points, points[samples])
    order = np.argsort(d, axis=1)[:, :5]
    ranked = np.take_along_axis(d, order, axis=1)
    expected = (1.0 - (ranked[:, :4] / ranked[:, 4:]) ** 2) ** 2
    expected /= expected.sum(axis=1, keepdims=True)
    np.testing.assert_array_equal(nearest, order[:, :4])  # random points: no distance ties
    np.testing.assert_allclose(weights, expected, rtol=1e-12)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(weights[:, 0] >= weights.max(axis=1))
    # a sample is nearest to itself
    np.testing.assert_array_equal(nearest[samples, 0], np.arange(samples.size))


def test_sample_partition_of_unity_edge_cases():
    from shapebench.geometry.sampling import sample_partition_of_unity

    # five coincident samples: every distance 0, all the weight on the nearest
    points = np.zeros((6, 3))
    points[5] = 1.0
    nearest, weights = sample_partition_of_unity(points, np.arange(5))
    np.testing.assert_array_equal(weights[:5], np.tile([1.0, 0.0, 0.0, 0.0], (5, 1)))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    with pytest.raises(ValueError, match="needs more than 4 samples"):
        sample_partition_of_unity(points, np.arange(4))
    with pytest.raises(ValueError, match="k >= 1"):
        sample_partition_of_unity(points, np.arange(5), k=0)
