"""Spectral matching: the sparse affinity against a dense loop, and recovery of a known
permutation on a synthetic isometric pair."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from shapebench.geometry.primitives import bend_strip_onto_cylinder, grid_strip
from shapebench.geometry.sampling import farthest_points
from shapebench.geometry.shape import Shape
from shapebench.matching.nn import knn, nearest_neighbor_match
from shapebench.matching.spectral import (
    affinity_matrix,
    greedy_assignment,
    leading_eigenvector,
    spectral_match,
)


def _graph(shape: Shape) -> sp.csr_matrix:
    e, w, n = shape.edges(), shape.edge_lengths(), shape.n_vertices
    return sp.csr_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), (n, n))


def test_affinity_matches_dense_loop(rng):
    m, k, u = 6, 3, 10
    pts = rng.random((m, 2))
    dx = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    tpts = rng.random((u, 2))
    dy = np.linalg.norm(tpts[:, None] - tpts[None], axis=2)
    source_local = np.repeat(np.arange(m), k)
    target_local = rng.integers(0, u, m * k)
    target_vertex = target_local + 100  # any labels, one per distinct target
    sigma = 0.1
    M = affinity_matrix(source_local, target_vertex, target_local, dx, dy, sigma)
    n = m * k
    dense = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            if source_local[a] == source_local[b] or target_vertex[a] == target_vertex[b]:
                continue
            diff = dx[source_local[a], source_local[b]] - dy[target_local[a], target_local[b]]
            if abs(diff) < 3 * sigma:
                dense[a, b] = np.exp(-diff ** 2 / (2 * sigma ** 2))
    assert sp.issparse(M)
    np.testing.assert_allclose(M.toarray(), dense, rtol=1e-12, atol=0)
    assert 0 < M.nnz < n * n  # the cut-off made it sparse, and something is left
    diag = rng.random(n)
    with_diag = affinity_matrix(source_local, target_vertex, target_local, dx, dy, sigma, diag)
    np.testing.assert_allclose(with_diag.diagonal(), diag)


def test_leading_eigenvector_and_greedy(rng):
    a = rng.random((30, 30))
    sym = sp.csr_matrix(a + a.T)
    vec = leading_eigenvector(sym)
    w, v = np.linalg.eigh(sym.toarray())
    ref = v[:, -1] * np.sign(v[:, -1].sum())
    np.testing.assert_allclose(vec, ref, atol=1e-8)
    assert (vec >= 0).all()
    assert not leading_eigenvector(sp.csr_matrix((5, 5))).any()
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.0])
    src = np.array([0, 0, 1, 2, 3])
    tgt = np.array([5, 6, 5, 7, 8])
    # 0.9 takes (0, 5); 0.8 shares source 0, 0.7 shares target 5; 0.6 free; 0.0 never
    assert greedy_assignment(scores, src, tgt).tolist() == [0, 3]


def _isometric_pair(rng, noise: float):
    """A flat strip and its bent, vertex-permuted copy, with noisy smooth descriptors."""
    strip = grid_strip(40, 12)
    n = strip.n_vertices
    perm = rng.permutation(n)
    target = bend_strip_onto_cylinder(strip, 0.8).permuted(perm)
    truth = np.argsort(perm)  # source vertex i <-> target vertex truth[i]
    centres = rng.uniform([0.0, 0.0], [5.0, 1.0], (16, 2))
    xy = strip.vertices[:, :2]
    feat = np.exp(-((xy[:, None, :] - centres[None]) ** 2).sum(-1) / 0.3)
    fx = feat + noise * rng.standard_normal(feat.shape)
    fy = (feat + noise * rng.standard_normal(feat.shape))[perm]
    return strip, target, truth, fx.astype(np.float32), fy.astype(np.float32)


def test_spectral_matching_recovers_a_known_permutation(rng):
    source, target, truth, fx, fy = _isometric_pair(rng, noise=0.05)
    gx, gy = _graph(source), _graph(target)
    points = farthest_points(lambda v: csgraph.dijkstra(gx, indices=v), 50)
    calls = []

    def target_geodesics(s):
        calls.append(len(s))
        return csgraph.dijkstra(gy, indices=s)

    result = spectral_match(fx, fy, points, lambda s: csgraph.dijkstra(gx, indices=s),
                            target_geodesics, k=10, sigma=0.05)
    candidates, _ = knn(fx[points], fy, 10)
    reachable = (candidates == truth[points][:, None]).any(axis=1)
    nn_right = nearest_neighbor_match(fx, fy).target[points] == truth[points]
    right = result.target == truth[result.source]
    # the descriptors alone are poor; geodesic consistency fixes every reachable point
    assert nn_right.mean() < 0.6 and reachable.mean() > 0.9
    assert set(result.source[right]) >= set(points[reachable])
    assert right.mean() >= reachable.mean() - 1e-12
    assert len(set(result.target.tolist())) == result.target.size  # one-to-one
    assert calls == [len(np.unique(candidates))]  # target geodesics only among candidates
    assert result.params["n_assignments"] == 500 and result.matcher == "spectral"
    assert result.confidence.max() == 1.0 and (result.confidence > 0).all()


def test_spectral_matching_exact_with_full_matrices_and_descriptor_diagonal(rng):
    source, target, truth, fx, fy = _isometric_pair(rng, noise=0.02)
    dx = csgraph.dijkstra(_graph(source))
    dy = csgraph.dijkstra(_graph(target))
    points = farthest_points(lambda v: dx[v], 30)
    result = spectral_match(fx, fy, points, dx[np.ix_(points, points)], dy, k=5,
                            diagonal="descriptor")
    assert result.source.size == 30
    np.testing.assert_array_equal(result.target, truth[result.source])
    np.testing.assert_array_equal(result.source, points)  # rows in source_points order


def test_bad_input(rng):
    fx = rng.random((10, 3))
    d = np.zeros((10, 10))
    with pytest.raises(ValueError, match="repeated"):
        spectral_match(fx, fx, np.array([1, 1]), d, d)
    with pytest.raises(ValueError, match="must be"):
        spectral_match(fx, fx, np.array([1, 2]), np.zeros((3, 3)), d)
    with pytest.raises(ValueError, match="non-finite"):
        spectral_match(fx, fx, np.array([1, 2]), np.full((2, 2), np.inf), d)
