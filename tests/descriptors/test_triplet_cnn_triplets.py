"""Training-set construction (sections 4.4, 5.1): radius rules, counts, seeds."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.descriptors.triplet_cnn.triplets import (
    ACROSS,
    WITHIN,
    TripletConfig,
    across_shape_triplets,
    batch_geometry,
    cached_triplets,
    sample_triplets,
    vertex_to_template,
    within_shape_triplets,
)
from shapebench.geometry.geodesics import GeodesicSolver, geodesic_diameter
from shapebench.geometry.primitives import icosphere


@pytest.fixture(scope="module")
def sphere_pair():
    """Two copies of an icosphere with a shuffled vertex order and exact ground truth."""
    a = icosphere(3)
    perm = np.random.default_rng(3).permutation(a.n_vertices)
    b = a.permuted(perm)
    t2v_a = np.arange(a.n_vertices)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    t2v_b = inverse  # template point k (= vertex k of a) is vertex inverse[k] of b
    return [a, b], [t2v_a, t2v_b]


def test_vertex_to_template_inverts_the_map():
    t2v = np.array([3, -1, 0, 3, 1])
    inv = vertex_to_template(t2v, 5)
    assert inv.tolist() == [2, 4, -1, 0, -1]  # vertex 3: first template point (0) wins


def test_across_shape_positives_are_ground_truth(sphere_pair):
    shapes, corr = sphere_pair
    fps = [np.arange(0, s.n_vertices, 3) for s in shapes]
    out = across_shape_triplets(fps, corr, [s.n_vertices for s in shapes], 500,
                                np.random.default_rng(0))
    assert len(out) == 500
    assert (out.strategy == ACROSS).all()
    for (sa, sp, sn), (va, vp, vn) in zip(out.shape, out.vertex, strict=True):
        assert sa != sp and sp == sn
        k = vertex_to_template(corr[sa], shapes[sa].n_vertices)[va]
        assert corr[sp][k] == vp  # the ground-truth point on the other shape
        assert vn != vp  # the negative is another vertex of that shape
        assert np.allclose(shapes[sa].vertices[va], shapes[sp].vertices[vp])


def test_within_shape_radius_rules_and_counts():
    shape = icosphere(3)
    config = TripletConfig(r_pos=0.05, r_neg=0.08)
    anchors = np.array([0, 17, 200, 500])
    dist = GeodesicSolver(shape, "fmm").distances(anchors).distances
    D = geodesic_diameter(shape)
    out = within_shape_triplets(0, anchors, dist, D, config, np.random.default_rng(1))
    assert len(out) == 50 * anchors.size
    assert (out.strategy == WITHIN).all() and (out.shape == 0).all()
    r, R = config.r_pos * D, config.r_neg * D
    for i, a in enumerate(anchors):
        rows = out.vertex[50 * i:50 * (i + 1)]
        assert (rows[:, 0] == a).all()
        d_pos = dist[i, rows[:, 1]]
        d_neg = dist[i, rows[:, 2]]
        assert (d_pos <= r).all() and (rows[:, 1] != a).all()
        assert ((d_neg[:25] > R) & (d_neg[:25] <= 4 * R)).all()  # half from the ring
        assert (d_neg[25:] > 4 * R).all()  # half beyond 4R


def test_sampling_counts_and_seeds(sphere_pair):
    shapes, corr = sphere_pair
    config = TripletConfig(n_triplets=1200, across_fraction=0.5, n_feature_points=100)
    a = sample_triplets(shapes, corr, config, seed=5, progress=False)
    b = sample_triplets(shapes, corr, config, seed=5, progress=False)
    c = sample_triplets(shapes, corr, config, seed=6, progress=False)
    assert len(a) == 1200
    assert a.info["across_triplets"] == 600 and a.info["within_triplets"] == 600
    assert a.info["n_triplets"] == 1200
    assert np.array_equal(a.vertex, b.vertex) and np.array_equal(a.shape, b.shape)
    assert not np.array_equal(a.vertex, c.vertex)
    # anchors of both strategies are feature points (FPS samples)
    from shapebench.descriptors.triplet_cnn.triplets import feature_points_of

    fps = feature_points_of(shapes, 100, seed=5)
    for s in range(2):
        anchors = a.vertex[a.shape[:, 0] == s, 0]
        assert np.isin(anchors, fps[s]).all()


def test_without_ground_truth_only_within_shape(sphere_pair):
    shapes, _ = sphere_pair
    config = TripletConfig(n_triplets=300, n_feature_points=50)
    out = sample_triplets(shapes, None, config, seed=0, progress=False)
    assert len(out) == 300 and (out.strategy == WITHIN).all()


def test_ring_negatives_of_the_across_strategy_obey_the_radius_rule(sphere_pair):
    shapes, corr = sphere_pair
    fps = [np.arange(0, s.n_vertices, 5) for s in shapes]
    D = geodesic_diameter(shapes[1])
    out = across_shape_triplets(fps, corr, [s.n_vertices for s in shapes], 300,
                                np.random.default_rng(2), negatives="ring", shapes=shapes,
                                max_distance=lambda i: D, r_neg=0.04)
    assert len(out) == 300
    R = 0.04 * D
    checked = 0
    for b in np.unique(out.shape[:, 1]):  # every triplet, whichever shape it targets
        rows = out.vertex[out.shape[:, 1] == b]
        checked += len(rows)
        V = shapes[b].vertices
        d3 = np.linalg.norm(V[rows[:, 2]] - V[rows[:, 1]], axis=1)
        assert ((d3 > R) & (d3 <= 4 * R)).all()
        geo = GeodesicSolver(shapes[b], "fmm").distances(rows[:20, 1]).distances
        assert (geo[np.arange(20), rows[:20, 2]] > R).all()  # geodesic >= straight line
    assert checked == 300
    with pytest.raises(ValueError, match="needs the shapes"):
        across_shape_triplets(fps, corr, [s.n_vertices for s in shapes], 10,
                              np.random.default_rng(0), negatives="ring")


def test_batch_geometry_groups_by_the_positives_shape_in_units_of_r(sphere_pair):
    shapes, corr = sphere_pair
    config = TripletConfig(n_triplets=300, n_feature_points=60, across_negatives="ring")
    triplets = sample_triplets(shapes, corr, config, seed=0, progress=False)
    groups, points = batch_geometry(shapes, triplets, config.r_neg)
    np.testing.assert_array_equal(groups, triplets.shape[:, 1])
    for t in (0, len(triplets) // 2, len(triplets) - 1):
        s = triplets.shape[t, 1]
        R = config.r_neg * geodesic_diameter(shapes[s], config.geodesic_method)
        np.testing.assert_allclose(points[t], shapes[s].vertices[triplets.vertex[t, 1:]] / R,
                                   rtol=1e-5)
    # ring and within-shape negatives lie more than R from their positives
    assert np.all(np.linalg.norm(points[:, 0] - points[:, 1], axis=1) > 1.0 - 1e-5)


def test_cached_triplets_are_sampled_once_and_equal_the_sampled_ones(sphere_pair, tmp_path,
                                                                     monkeypatch):
    import shapebench.descriptors.triplet_cnn.triplets as T

    shapes, corr = sphere_pair
    config = TripletConfig(n_triplets=300, n_feature_points=60, across_negatives="ring")
    calls = []
    real = T.sample_triplets
    monkeypatch.setattr(T, "sample_triplets", lambda *a, **k: calls.append(1) or real(*a, **k))
    first = cached_triplets(shapes, corr, config, seed=4, cache=tmp_path, progress=False)
    again = cached_triplets(shapes, corr, config, seed=4, cache=tmp_path, progress=False)
    assert len(calls) == 1
    direct = real(shapes, corr, config, seed=4, progress=False)
    for t in (first, again):
        np.testing.assert_array_equal(t.shape, direct.shape)
        np.testing.assert_array_equal(t.vertex, direct.vertex)
        np.testing.assert_array_equal(t.strategy, direct.strategy)
        assert t.info == direct.info
    cached_triplets(shapes, corr, config, seed=5, cache=tmp_path, progress=False)
    cached_triplets(shapes, corr[::-1], config, seed=4, cache=tmp_path, progress=False)
    assert len(calls) == 3  # another seed or other ground truth: sampled anew
