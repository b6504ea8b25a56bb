"""Functional maps and ZoomOut on isometric pairs with known ground truth."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from shapebench.geometry.primitives import bend_strip_onto_cylinder, grid_strip, icosphere
from shapebench.geometry.spectrum import compute_spectrum
from shapebench.matching.base import MatchInput
from shapebench.matching.nn import nearest_neighbor_match
from shapebench.matching.registry import make_matcher
from shapebench.matching.zoomout import (
    fmap_from_pointmap,
    pointmap_from_fmap,
    pointmap_from_fmap_and_descriptors,
    zoomout,
    zoomout_match,
)


def _bumpy_sphere():
    s = icosphere(3)
    v = s.vertices
    v = v * (1 + 0.15 * np.sin(3 * v[:, [0]] + 2 * v[:, [1]] ** 2 + v[:, [2]]))
    return s.with_vertices(v * np.array([1.0, 0.8, 0.6]))


def _permuted_sphere_pair(rng):
    """A bumpy sphere and a vertex permutation of it: ``(truth, spectrum_x, spectrum_y,
    noisy descriptors x, noisy descriptors y)``, ``truth[i]`` the copy of vertex ``i``."""
    shape = _bumpy_sphere()
    n = shape.n_vertices
    perm = rng.permutation(n)
    sx = compute_spectrum(shape, k=50, cache=False)
    sy = compute_spectrum(shape.permuted(perm), k=50, cache=False)
    fx = shape.vertices + 0.1 * rng.standard_normal((n, 3))
    fy = (shape.vertices + 0.1 * rng.standard_normal((n, 3)))[perm]
    return np.argsort(perm), sx, sy, fx, fy


def test_identity_map_gives_identity_fmap():
    shape = _bumpy_sphere()
    spec = compute_spectrum(shape, k=30, cache=False)
    C = fmap_from_pointmap(np.arange(shape.n_vertices), spec.evecs, spec.evecs, 30,
                           mass_source=spec.mass)
    np.testing.assert_allclose(C, np.eye(30), atol=1e-8)
    pm = pointmap_from_fmap(np.eye(30), spec.evecs, spec.evecs)
    assert np.mean(pm == np.arange(shape.n_vertices)) > 0.99
    rect = fmap_from_pointmap(np.arange(shape.n_vertices), spec.evecs, spec.evecs, 10, 20,
                              mass_source=spec.mass)
    np.testing.assert_allclose(rect, np.eye(10, 20), atol=1e-8)


def test_zoomout_recovers_a_vertex_permutation_from_noisy_nn(rng):
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy)
    result = zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, mass_source=sx.mass,
                     progress=False)
    assert np.mean(nn.target == truth) < 0.2
    assert np.mean(result.point_map == truth) > 0.99
    assert result.sizes == (5, 10, 15, 20, 25, 30, 35, 40, 45, 50)
    assert result.fmap.shape == (50, 50)
    sub = zoomout(sx.evecs, sy.evecs, 5, 48, 10, point_map=nn.target, mass_source=sx.mass,
                  n_samples=300, progress=False)
    assert sub.sizes == (5, 15, 25, 35, 45, 48)
    assert np.mean(sub.point_map == truth) > 0.95


def _strip_pair(rng, noise: float):
    strip = grid_strip(60, 16)
    n = strip.n_vertices
    perm = rng.permutation(n)
    target = bend_strip_onto_cylinder(strip, 0.8).permuted(perm)
    centres = rng.uniform([0.0, 0.0], [5.0, 1.0], (24, 2))
    xy = strip.vertices[:, :2]
    feat = np.exp(-((xy[:, None, :] - centres[None]) ** 2).sum(-1) / 0.3)
    fx = feat + noise * rng.standard_normal(feat.shape)
    fy = (feat + noise * rng.standard_normal(feat.shape))[perm]
    return strip, target, perm, fx.astype(np.float32), fy.astype(np.float32)


def test_zoomout_on_a_bent_strip_improves_over_nn(rng):
    strip, target, perm, fx, fy = _strip_pair(rng, noise=0.1)
    truth = np.argsort(perm)
    sx = compute_spectrum(strip, k=60, cache=False)
    sy = compute_spectrum(target, k=60, cache=False)
    xy = strip.vertices[:, :2]

    def mean_error(pm):  # intrinsic (flat) distance between predicted and true vertex
        return float(np.linalg.norm(xy[perm[pm]] - xy, axis=1).mean())

    nn = nearest_neighbor_match(fx, fy)
    refined = zoomout_match(sx, sy, fx, fy, k_start=10, k_end=60, step=5, shape_source=strip,
                            shape_target=target)
    src, tgt = MatchInput(strip, fx, lambda: sx), MatchInput(target, fy, lambda: sy)
    chained = make_matcher("fmap+zoomout", k=10, k_start=10, k_end=60).match(src, tgt)
    from_nn = make_matcher("nn+zoomout", k_start=10, k_end=60).match(src, tgt)
    assert np.mean(nn.target == truth) < 0.2
    assert np.mean(refined.target == truth) > 0.99
    np.testing.assert_array_equal(chained.target, refined.target)  # one implementation
    assert mean_error(from_nn.target) < 0.5 * mean_error(nn.target)
    assert refined.matcher == "zoomout" and refined.params["k_start"] == 10
    assert chained.matcher == "fmap+zoomout" and chained.params["zoomout.k_end"] == 60
    assert refined.source.size == strip.n_vertices


def test_pointmap_step_is_the_standard_one_not_the_adjoint(rng):
    """pyFM's FM_to_p2p default: compare Phi_X[i] with Phi_Y[y] C^T (pulled-back deltas)."""
    ex = rng.standard_normal((40, 6))
    ey = rng.standard_normal((50, 6))
    C = rng.standard_normal((6, 6))
    d_std = ((ex[:, None, :] - (ey @ C.T)[None]) ** 2).sum(-1)
    d_adj = (((ex @ C)[:, None, :] - ey[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(pointmap_from_fmap(C, ex, ey), d_std.argmin(1))
    np.testing.assert_array_equal(pointmap_from_fmap(C, ex, ey, adjoint=True), d_adj.argmin(1))
    assert np.any(d_std.argmin(1) != d_adj.argmin(1))  # the two really differ here


def test_bad_input():
    e = np.eye(10, 5)
    with pytest.raises(ValueError, match="exactly one"):
        zoomout(e, e, 2, 5)
    with pytest.raises(ValueError, match="asked for"):
        zoomout(e, e, 2, 8, point_map=np.zeros(10, int))
    with pytest.raises(ValueError, match="fmap must be"):
        zoomout(e, e, 2, 5, fmap=np.eye(3))


def test_bijective_zoomout_recovers_a_permutation_and_needs_all_vertices(rng):
    """The bidirectional step (``bijective=True``) keeps ZoomOut's fixed point: from noisy
    descriptor nearest neighbours it recovers a vertex permutation, and its final map is
    the inverse of the map it finds in the other direction."""
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    forward = zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nearest_neighbor_match(fx, fy).target,
                      mass_source=sx.mass, mass_target=sy.mass, bijective=True, progress=False)
    backward = zoomout(sy.evecs, sx.evecs, 5, 50, 5, point_map=nearest_neighbor_match(fy, fx).target,
                       mass_source=sy.mass, mass_target=sx.mass, bijective=True, progress=False)
    assert np.mean(forward.point_map == truth) > 0.99
    assert np.mean(backward.point_map[forward.point_map] == np.arange(len(truth))) > 0.99
    with pytest.raises(ValueError, match="n_samples"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, fmap=np.eye(5), bijective=True, n_samples=100)
    matcher = make_matcher("fmap+zoomout", bijective=True)
    assert matcher.get_params()["zoomout.bijective"] is True


def test_descriptor_step_is_the_argmin_of_its_cost(rng):
    """Brute force over every (source, target) pair of the documented cost: spectral and
    descriptor residuals, each divided by its root-mean-square under the current map."""
    ex, ey = rng.standard_normal((40, 6)), rng.standard_normal((50, 8))
    dx, dy = rng.standard_normal((40, 5)), rng.standard_normal((50, 5))
    C = rng.standard_normal((6, 8))
    current = rng.integers(0, 50, 40)
    pulled = ey @ C.T
    s_phi2 = np.mean([np.sum((ex[i] - pulled[current[i]]) ** 2) for i in range(40)])
    s_d2 = np.mean([np.sum((dx[i] - dy[current[i]]) ** 2) for i in range(40)])
    for weight in (0.5, 2.0):
        cost = np.empty((40, 50))
        for i in range(40):
            for y in range(50):
                cost[i, y] = (np.sum((ex[i] - pulled[y]) ** 2) / s_phi2
                              + weight ** 2 * np.sum((dx[i] - dy[y]) ** 2) / s_d2)
        got = pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, weight, current)
        np.testing.assert_array_equal(got, cost.argmin(1))
        rows = np.array([3, 7, 11, 30])
        sub = pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, weight, current[rows], rows)
        assert sub.shape == (4,)
        # the scales come from the rows' own current map: recompute the cost for the rows
        s_phi2_r = np.mean([np.sum((ex[i] - pulled[current[i]]) ** 2) for i in rows])
        s_d2_r = np.mean([np.sum((dx[i] - dy[current[i]]) ** 2) for i in rows])
        sub_cost = np.array([[np.sum((ex[i] - pulled[y]) ** 2) / s_phi2_r
                              + weight ** 2 * np.sum((dx[i] - dy[y]) ** 2) / s_d2_r
                              for y in range(50)] for i in rows])
        np.testing.assert_array_equal(sub, sub_cost.argmin(1))
    # weight 0 is the standard step; the descriptors' scale does not matter
    np.testing.assert_array_equal(
        pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, 0.0, current),
        pointmap_from_fmap(C, ex, ey))
    np.testing.assert_array_equal(
        pointmap_from_fmap_and_descriptors(C, ex, ey, 1e3 * dx, 1e3 * dy, 1.0, current),
        pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, 1.0, current))
    with pytest.raises(ValueError, match=">= 0"):
        pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, -1.0, current)
    with pytest.raises(ValueError, match="rows"):
        pointmap_from_fmap_and_descriptors(C, ex, ey, dx[:30], dy, 1.0, current)
    with pytest.raises(ValueError, match="current map"):
        pointmap_from_fmap_and_descriptors(C, ex, ey, dx, dy, 1.0, current[:10])


def test_descriptor_term_keeps_detail_a_small_basis_loses(rng):
    """A strip and its bent copy (permuted), exact descriptors (the flat coordinates) and a
    basis too small to tell neighbouring vertices apart: standard ZoomOut stays coarse, the
    descriptor term recovers the permutation. Weight 0 is standard ZoomOut, bit for bit."""
    strip, target, perm, _, _ = _strip_pair(rng, noise=0.0)
    truth = np.argsort(perm)
    sx = compute_spectrum(strip, k=8, cache=False)
    sy = compute_spectrum(target, k=8, cache=False)
    fx = strip.vertices[:, :2]
    fy = fx[perm]
    noisy = nearest_neighbor_match(fx + 0.1 * rng.standard_normal(fx.shape), fy).target
    kwargs = dict(point_map=noisy, mass_source=sx.mass, progress=False)
    plain = zoomout(sx.evecs, sy.evecs, 4, 8, 2, **kwargs)
    zero = zoomout(sx.evecs, sy.evecs, 4, 8, 2, descriptors_source=fx, descriptors_target=fy,
                   descriptor_weight=0.0, **kwargs)
    np.testing.assert_array_equal(zero.point_map, plain.point_map)
    np.testing.assert_array_equal(zero.fmap, plain.fmap)
    guided = zoomout(sx.evecs, sy.evecs, 4, 8, 2, descriptors_source=fx, descriptors_target=fy,
                     descriptor_weight=1.0, **kwargs)
    assert np.mean(plain.point_map == truth) < 0.6  # about 0.49 for seeds 0-2
    assert np.mean(guided.point_map == truth) > 0.99
    both = zoomout(sx.evecs, sy.evecs, 4, 8, 2, descriptors_source=fx, descriptors_target=fy,
                   descriptor_weight=1.0, bijective=True, mass_target=sy.mass, **kwargs)
    assert np.mean(both.point_map == truth) > 0.99
    with pytest.raises(ValueError, match="needs descriptors"):
        zoomout(sx.evecs, sy.evecs, 4, 8, 2, descriptor_weight=1.0, **kwargs)


def test_the_descriptor_term_kept_for_the_run_gives_the_same_maps(rng, monkeypatch):
    """The descriptors' scores computed once per run (``FixedTerm``) against the
    concatenated embedding multiplied at every step: the same point maps and functional
    map, forward and bijective."""
    from shapebench.matching import nn_kernels
    zoomout_module = sys.modules["shapebench.matching.zoomout"]

    built = []

    class Counted(nn_kernels.FixedTerm):
        def __init__(self, *args):
            built.append(args[0].shape)
            super().__init__(*args)

    monkeypatch.setattr(zoomout_module, "FixedTerm", Counted)
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    noisy = nearest_neighbor_match(fx + 0.3 * rng.standard_normal(fx.shape), fy).target
    kwargs = dict(point_map=noisy, mass_source=sx.mass, progress=False, descriptors_source=fx,
                  descriptors_target=fy, descriptor_weight=0.7)
    runs = {}
    for limit in (nn_kernels.FIXED_TERM_MAX_ELEMENTS, 0):
        monkeypatch.setattr(nn_kernels, "FIXED_TERM_MAX_ELEMENTS", limit)
        runs[limit] = (zoomout(sx.evecs, sy.evecs, 4, 20, 4, **kwargs),
                       zoomout(sx.evecs, sy.evecs, 4, 20, 4, bijective=True,
                               mass_target=sy.mass, **kwargs))
        if limit:  # once per run (forward, and the bijective run's two directions)
            assert len(built) == 3
    assert len(built) == 3
    (kept, kept_bi), (each, each_bi) = runs.values()
    for a, b in ((kept, each), (kept_bi, each_bi)):
        np.testing.assert_array_equal(a.point_map, b.point_map)
        np.testing.assert_allclose(a.fmap, b.fmap, atol=1e-6)
    assert np.mean(kept.point_map == truth) > 0.9


def test_descriptor_step_when_the_current_map_fits_the_descriptors_exactly():
    """A zero residual (the current map already preserves the descriptors) falls back to
    the descriptors' own RMS as scale: finite, and the exact map stays."""
    ex = np.eye(5)
    d = np.arange(10.0).reshape(5, 2)
    got = pointmap_from_fmap_and_descriptors(np.eye(5), ex, ex, d, d, 1.0, np.arange(5))
    np.testing.assert_array_equal(got, np.arange(5))


def test_zoomout_matcher_descriptor_weight(rng):
    strip, target, perm, fx, fy = _strip_pair(rng, noise=0.1)
    sx = compute_spectrum(strip, k=60, cache=False)
    sy = compute_spectrum(target, k=60, cache=False)
    src, tgt = MatchInput(strip, fx, lambda: sx), MatchInput(target, fy, lambda: sy)
    params = dict(k=10, k_start=10, k_end=60)
    plain = make_matcher("fmap+zoomout", **params).match(src, tgt)
    zero = make_matcher("fmap+zoomout", **params, **{"zoomout.descriptor_weight": 0.0}).match(src, tgt)
    np.testing.assert_array_equal(zero.target, plain.target)
    guided = make_matcher("fmap+zoomout", **params, **{"zoomout.descriptor_weight": 0.5})
    assert guided.get_params()["zoomout.descriptor_weight"] == 0.5
    assert guided.match(src, tgt).target.shape == (strip.n_vertices,)
    no_desc = MatchInput(strip, None, lambda: sx), MatchInput(target, None, lambda: sy)
    with pytest.raises(ValueError, match="needs descriptors"):
        make_matcher("zoomout", k_end=60, descriptor_weight=0.5).refine(
            *no_desc, nearest_neighbor_match(fx, fy))
    with pytest.raises(ValueError, match=">= 0"):
        make_matcher("fmap+zoomout", **params, **{"zoomout.descriptor_weight": -1.0}).match(src, tgt)
    # the runner hands descriptors to a matcher only when its info says it needs them:
    # zoomout alone starts from a descriptor fmap, and its descriptor term reads them too
    assert make_matcher("zoomout").info.needs == ("descriptors", "spectra")
    alone = make_matcher("zoomout", k_start=10, k_end=60, fmap_params={"k": 10},
                         descriptor_weight=0.5).match(src, tgt)
    assert alone.target.shape == (strip.n_vertices,)


def test_sampled_zoomout_maps_samples_to_samples_then_all_vertices(rng):
    """Farthest-point samples on both shapes (Melzi et al.'s fast variant): the iterations
    see only the samples, the final step every vertex, and the map is still recovered."""
    from shapebench.geometry.sampling import farthest_points

    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy)
    shape_y = sy  # the samples are vertex indices of each shape
    samples_x = np.sort(farthest_points(sx.evecs[:, 1:4], 300))
    samples_y = np.sort(farthest_points(shape_y.evecs[:, 1:4], 300))
    result = zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, mass_source=sx.mass,
                     samples_source=samples_x, samples_target=samples_y, progress=False)
    assert result.point_map.shape == (truth.size,)
    assert np.mean(result.point_map == truth) > 0.95
    onto_all = zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, mass_source=sx.mass,
                       samples_source=samples_x, progress=False)
    assert np.mean(onto_all.point_map == truth) > 0.95
    with pytest.raises(ValueError, match="samples_target needs samples_source"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, samples_target=samples_y)
    with pytest.raises(ValueError, match="samples_target must be vertex indices"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, samples_source=samples_x,
                samples_target=np.array([0, 10 ** 6]))
    with pytest.raises(ValueError, match="repeated vertices"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, samples_source=samples_x,
                samples_target=np.array([1, 1, 2]))
    with pytest.raises(ValueError, match="bijective ZoomOut runs on all vertices"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn.target, samples_source=samples_x,
                samples_target=samples_y, bijective=True)


def test_sampled_zoomout_with_regions_is_the_projection_of_the_extended_map(rng):
    """With every vertex its own sample and region, the regions' projection is the full
    projection: the same maps and functional map as ZoomOut on all vertices. With
    farthest-point samples and their nearest-sample regions the map is recovered."""
    from shapebench.geometry.sampling import farthest_points

    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy).target
    n, m = len(sx.mass), len(sy.mass)
    every = zoomout(sx.evecs, sy.evecs, 5, 40, 5, point_map=nn, mass_source=sx.mass,
                    samples_source=np.arange(n), samples_target=np.arange(m),
                    sample_regions=np.arange(n), progress=False, nn_kernel="fused")
    full = zoomout(sx.evecs, sy.evecs, 5, 40, 5, point_map=nn, mass_source=sx.mass,
                   progress=False, nn_kernel="fused")
    np.testing.assert_array_equal(every.point_map, full.point_map)
    np.testing.assert_allclose(every.fmap, full.fmap, atol=1e-5)  # float32 sums, both
    samples_x = np.sort(farthest_points(sx.evecs[:, 1:4], 300))
    samples_y = np.sort(farthest_points(sy.evecs[:, 1:4], 300))
    points = _bumpy_sphere().vertices  # the source shape: each vertex's nearest sample
    regions = nearest_neighbor_match(points, points[samples_x]).target
    result = zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn, mass_source=sx.mass,
                     samples_source=samples_x, samples_target=samples_y,
                     sample_regions=regions, progress=False)
    # 0.92 of the vertices exactly (the start: far fewer); on this 642-vertex sphere the
    # samples' own least squares does better (the test above), on FAUST_r's 2,000 of
    # 5,000 the regions do (docs/matching_core.md)
    assert np.mean(nn == truth) < 0.5 < 0.9 < np.mean(result.point_map == truth)
    with pytest.raises(ValueError, match="sample_regions needs samples_source and mass_source"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn, sample_regions=regions)
    with pytest.raises(ValueError, match="indices into the 300 source samples"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn, mass_source=sx.mass,
                samples_source=samples_x, sample_regions=regions + 300)


def test_sampled_zoomout_with_smooth_weights_is_the_projection_of_the_smooth_extension(rng):
    """``sample_weights``: one iteration's functional map is ``sum_v M_v Phi_X[v]^T sum_j
    w_vj Phi_Y[T(s_vj)]`` (computed here by a dense sum over vertices, not the sparse
    members), the final map that functional map's full point map; one sample a vertex
    with weight 1 is the regions' run; the smooth extension recovers the map."""
    from shapebench.geometry.sampling import farthest_points, sample_partition_of_unity

    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy).target
    n = len(sx.mass)
    points = _bumpy_sphere().vertices
    samples_x = np.sort(farthest_points(points, 300))
    samples_y = np.sort(farthest_points(points[np.argsort(truth)], 300, first=7))
    near, weights = sample_partition_of_unity(points, samples_x)
    C0 = fmap_from_pointmap(nn, sx.evecs, sy.evecs, 10, mass_source=sx.mass)
    one = zoomout(sx.evecs, sy.evecs, 10, 15, 5, fmap=C0, mass_source=sx.mass,
                  samples_source=samples_x, samples_target=samples_y, sample_regions=near,
                  sample_weights=weights, progress=False, nn_kernel="fused")
    # the reference: the samples' map by the plain float64 nearest neighbour, then the sum
    emb = sx.evecs[samples_x, :10]
    pulled = sy.evecs[samples_y, :10] @ C0.T
    local = np.argmin(((emb[:, None, :] - pulled[None]) ** 2).sum(-1), axis=1)
    phi_y_of_sample = sy.evecs[samples_y[local], :15]  # (s, 15): Phi_Y[T(s)]
    extended = np.einsum("vj,vjk->vk", weights, phi_y_of_sample[near])  # (n, 15)
    C_ref = (sx.evecs[:, :15] * sx.mass[:, None]).T @ extended
    np.testing.assert_allclose(one.fmap, C_ref, atol=1e-5)  # float32 sums
    np.testing.assert_array_equal(one.point_map, pointmap_from_fmap(one.fmap, sx.evecs, sy.evecs))
    regions = nearest_neighbor_match(points, points[samples_x]).target
    kwargs = dict(point_map=nn, mass_source=sx.mass, samples_source=samples_x,
                  samples_target=samples_y, progress=False)
    as_regions = zoomout(sx.evecs, sy.evecs, 5, 40, 5, sample_regions=regions, **kwargs)
    as_weights = zoomout(sx.evecs, sy.evecs, 5, 40, 5, sample_regions=regions[:, None],
                         sample_weights=np.ones((n, 1)), **kwargs)
    np.testing.assert_array_equal(as_weights.point_map, as_regions.point_map)
    np.testing.assert_array_equal(as_weights.fmap, as_regions.fmap)
    smooth = zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=near, sample_weights=weights,
                     **kwargs)
    assert np.mean(nn == truth) < 0.5 < 0.9 < np.mean(smooth.point_map == truth)
    with pytest.raises(ValueError, match="2-D sample_regions need sample_weights"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=near, **kwargs)
    with pytest.raises(ValueError, match="sample_weights needs 2-D sample_regions"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=regions, sample_weights=weights,
                **kwargs)
    with pytest.raises(ValueError, match="must have the shape of sample_regions"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=near,
                sample_weights=weights[:, :3], **kwargs)
    with pytest.raises(ValueError, match="rows summing to 1"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=near, sample_weights=2 * weights,
                **kwargs)
    with pytest.raises(ValueError, match="sample_weights needs samples_source"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, point_map=nn, sample_weights=weights)
    with pytest.raises(ValueError, match=r"indices into the 300 source samples"):
        zoomout(sx.evecs, sy.evecs, 5, 50, 5, sample_regions=near + 300, sample_weights=weights,
                **kwargs)


def test_the_matchers_smooth_sampling_uses_the_partition_of_unity(rng, monkeypatch):
    """``sampling = "fps_smooth"``: each level's regions and weights are the memoised
    partition of unity of its source samples (computed once per shape and samples), and
    the matcher recovers the map."""
    from shapebench.geometry.sampling import sample_partition_of_unity
    from shapebench.matching import matchers
    from shapebench.matching.fmap import clear_operator_cache

    calls = []
    monkeypatch.setattr(matchers, "sample_partition_of_unity",
                        lambda *a, **k: calls.append(1) or sample_partition_of_unity(*a, **k))
    clear_operator_cache()
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    shape = _bumpy_sphere()
    src = MatchInput(shape, fx, lambda: sx)
    tgt = MatchInput(shape.permuted(np.argsort(truth)), fy, lambda: sy)
    z = make_matcher("zoomout", sampling="fps_smooth", n_samples=300, k_start=10, k_end=50)
    (level,) = z._sample_levels(src, tgt, 10, 300, seed=0)
    near, weights = sample_partition_of_unity(shape.vertices, level.samples_source)
    np.testing.assert_array_equal(level.regions, near)
    np.testing.assert_array_equal(level.weights, weights)
    assert not level.regions.flags.writeable and not level.weights.flags.writeable  # the memo's
    assert level.samples_target.size == 300
    assert np.mean(z.match(src, tgt).target == truth) > 0.9
    assert len(calls) == 1  # the match reused the levels' partition


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_the_two_kernels_give_one_zoomout(rng, weight):
    """``nn_kernel="blocks"`` (the general distance blocks) and ``"fused"`` rank the same
    float32 embeddings; on a well separated problem they give the same maps."""
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy)
    kwargs = dict(point_map=nn.target, mass_source=sx.mass, progress=False,
                  descriptors_source=fx, descriptors_target=fy, descriptor_weight=weight)
    fused = zoomout(sx.evecs, sy.evecs, 5, 40, 5, nn_kernel="fused", **kwargs)
    blocks = zoomout(sx.evecs, sy.evecs, 5, 40, 5, nn_kernel="blocks", **kwargs)
    assert np.mean(fused.point_map == blocks.point_map) > 0.999
    assert np.mean(fused.point_map == truth) > 0.99


def test_matchers_take_the_kernel_and_the_sampling_as_parameters(rng):
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    shape = _bumpy_sphere()
    perm = np.argsort(truth)
    src = MatchInput(shape, fx, lambda: sx)
    tgt = MatchInput(shape.permuted(perm), fy, lambda: sy)
    for params in ({"nn_kernel": "blocks"}, {"sampling": "fps", "n_samples": 300},
                   {"sampling": "fps_source", "n_samples": 300},
                   {"sampling": "fps", "n_samples": 300, "descriptor_weight": 1.0}):
        corr = make_matcher("fmap+zoomout", **{"zoomout.k_end": 40, **{f"zoomout.{k}": v
                                                                       for k, v in params.items()}}
                            ).match(src, tgt)
        assert np.mean(corr.target == truth) > 0.9, params
    with pytest.raises(ValueError, match="sampling must be one of"):
        make_matcher("zoomout", sampling="random", n_samples=10, k_end=40).match(src, tgt)


def test_non_finite_descriptors_are_refused_naming_the_shape(rng):
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    shape = _bumpy_sphere()
    bad = fy.copy()
    bad[[3, 9]] = np.nan
    src = MatchInput(shape.with_vertices(shape.vertices, name="cat0"), fx, lambda: sx)
    tgt = MatchInput(shape.with_vertices(shape.vertices, name="dog7"), bad, lambda: sy)
    for matcher in ("nn", "fmap+zoomout"):
        with pytest.raises(ValueError, match="dog7: descriptors have 2 of .* NaN or inf"):
            make_matcher(matcher).match(src, tgt)


@pytest.mark.parametrize("weight", [0.0, 0.7])
def test_the_cells_kernel_gives_the_fused_kernels_zoomout(rng, monkeypatch, weight):
    """The pruned exact kernel (cells from each shape's largest basis, made once per run)
    and the fused one: the same point maps and functional map, forward and bijective."""
    from shapebench.matching import nn_kernels
    zoomout_module = sys.modules["shapebench.matching.zoomout"]
    monkeypatch.setattr(zoomout_module, "CELLS_FROM", 0)  # cells for this small pair too

    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    noisy = nearest_neighbor_match(fx + 0.3 * rng.standard_normal(fx.shape), fy).target
    kwargs = dict(point_map=noisy, mass_source=sx.mass, progress=False, descriptors_source=fx,
                  descriptors_target=fy, descriptor_weight=weight)
    built = []

    class Counted(nn_kernels.CellPartition):
        def __init__(self, *args, **kw):
            built.append(args[0].shape)
            super().__init__(*args, **kw)

    kept = []  # the descriptors' scores in the cells' order, made for a run's cells
    real_kept = nn_kernels._fixed_cells
    monkeypatch.setattr(nn_kernels, "_fixed_cells",
                        lambda fixed, cells: kept.append(cells) or real_kept(fixed, cells))
    runs = {}
    for kernel in ("fused", "cells"):
        zoomout_module.CellPartition, saved = Counted, zoomout_module.CellPartition
        try:
            runs[kernel] = (zoomout(sx.evecs, sy.evecs, 4, 20, 4, nn_kernel=kernel, **kwargs),
                            zoomout(sx.evecs, sy.evecs, 4, 20, 4, bijective=True, nn_kernel=kernel,
                                    mass_target=sy.mass, **kwargs))
        finally:
            zoomout_module.CellPartition = saved
    # the cells run only: forward, and the bijective run's two directions; with the
    # descriptor term too (this pair has too few targets for ranking against candidates
    # to pay, so from its second step each step is the cells kernel with the
    # descriptors' scores kept, made once per partition)
    assert len(built) == 3
    assert len({id(cells) for cells in kept}) == (3 if weight else 0)
    for a, b in zip(runs["fused"], runs["cells"], strict=True):
        np.testing.assert_array_equal(a.point_map, b.point_map)
        np.testing.assert_allclose(a.fmap, b.fmap, atol=1e-12)
    assert np.mean(runs["cells"][0].point_map == truth) > 0.9


def test_descriptor_steps_ranked_against_candidates_give_the_concatenations_maps(rng, monkeypatch):
    """A discriminative descriptor: ZoomOut's descriptor-term steps rank most rows against
    their nearest targets by descriptor (the steps where that pays), with the same point
    maps and functional map as the concatenated embedding ranked at every step."""
    from shapebench.matching import nn_kernels

    truth, sx, sy, _, _ = _permuted_sphere_pair(rng)
    shape = _bumpy_sphere()
    fx = shape.vertices + 0.01 * rng.standard_normal((shape.n_vertices, 3))
    fy = fx[np.argsort(truth)] + 0.01 * rng.standard_normal(fx.shape)
    noisy = nearest_neighbor_match(fx + 0.2 * rng.standard_normal(fx.shape), fy).target
    kwargs = dict(point_map=noisy, mass_source=sx.mass, progress=False, descriptors_source=fx,
                  descriptors_target=fy, descriptor_weight=1.0)
    pruned = []
    real = nn_kernels._nearest_among_candidates

    def counted(*args):
        rest = real(*args)
        pruned.append(len(args[0]) - rest.size)
        return rest

    monkeypatch.setattr(nn_kernels, "_nearest_among_candidates", counted)
    default = zoomout(sx.evecs, sy.evecs, 4, 40, 4, **kwargs)
    assert pruned and max(pruned) > 0.8 * shape.n_vertices  # most rows settled
    monkeypatch.setattr(nn_kernels, "FIXED_TERM_MAX_ELEMENTS", 0)  # the concatenation only
    calls = len(pruned)
    concatenated = zoomout(sx.evecs, sy.evecs, 4, 40, 4, **kwargs)
    assert len(pruned) == calls
    np.testing.assert_array_equal(default.point_map, concatenated.point_map)
    np.testing.assert_allclose(default.fmap, concatenated.fmap, atol=1e-12)
    assert np.mean(default.point_map == truth) > 0.9


def test_the_samples_are_memoised_per_shape_and_forgotten_with_the_operators(monkeypatch):
    """A shape in many pairs of a cell gets its farthest points and regions once per
    process; the memo is keyed by the vertices (a moved shape gets new samples) and
    cleared with the operators (a benchmark of a cold pair stays cold)."""
    from shapebench.geometry import sampling
    from shapebench.matching import matchers
    from shapebench.matching.fmap import clear_operator_cache

    shape = _bumpy_sphere()
    side = MatchInput(shape)
    points = np.asarray(shape.vertices, dtype=np.float64)
    calls = []
    real = sampling.farthest_points
    monkeypatch.setattr(matchers, "farthest_points",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    clear_operator_cache()
    first = matchers._fps_samples(side, 100, seed=3)
    # the memo holds what the uncached computation gives
    start = int(np.random.default_rng(3).integers(shape.n_vertices))
    np.testing.assert_array_equal(first, np.sort(matchers._farthest_order(points, 100, start)))
    assert len(calls) == 2
    assert matchers._fps_order(side, 100, seed=3) is matchers._fps_order(side, 100, seed=3)
    np.testing.assert_array_equal(matchers._fps_samples(side, 100, seed=3), first)
    assert len(calls) == 2
    assert matchers._fps_samples(side, 120, seed=3).shape == (120,) and len(calls) == 3
    moved = MatchInput(shape.with_vertices(shape.vertices * 1.5))
    matchers._fps_samples(moved, 100, seed=3)
    assert len(calls) == 4
    regions = matchers._nearest_samples(side, first)
    np.testing.assert_array_equal(regions, nearest_neighbor_match(points, points[first]).target)
    assert matchers._nearest_samples(side, first) is regions
    clear_operator_cache()
    matchers._fps_samples(side, 100, seed=3)
    assert len(calls) == 5
    assert matchers._nearest_samples(side, first) is not regions


def test_sample_levels_are_one_level_runs_chained(rng):
    """Samples that grow with the basis (``sample_levels``) give what chaining one-level
    sampled runs gives: the first level's functional map at its last size starts the next
    level; one full point-map step at the end. With every vertex its own sample at every
    level, the full ZoomOut."""
    from shapebench.geometry.sampling import farthest_points
    from shapebench.matching.zoomout import SampleLevel

    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    nn = nearest_neighbor_match(fx, fy).target
    n, m = len(sx.mass), len(sy.mass)
    points = _bumpy_sphere().vertices
    order_x = farthest_points(points, 400)
    order_y = farthest_points(points[np.argsort(truth)], 400, first=5)
    levels = []
    for k_last, count in ((25, 250), (40, 320), (50, 400)):  # >= 8 samples a function
        samples_x = np.sort(order_x[:count])
        levels.append(SampleLevel(k_last, samples_x, np.sort(order_y[:count]),
                                  nearest_neighbor_match(points, points[samples_x]).target))
    grown = zoomout(sx.evecs, sy.evecs, 10, 50, 5, point_map=nn, mass_source=sx.mass,
                    sample_levels=levels, progress=False)
    assert grown.sizes == (10, 15, 20, 25, 30, 35, 40, 45, 50)
    C = None
    for start, lv in zip((10, 25, 40), levels, strict=True):
        begin = {"point_map": nn} if C is None else {"fmap": C}
        C = zoomout(sx.evecs, sy.evecs, start, lv.k_last, 5, mass_source=sx.mass,
                    samples_source=lv.samples_source, samples_target=lv.samples_target,
                    sample_regions=lv.regions, progress=False, **begin).fmap
    np.testing.assert_allclose(grown.fmap, C, atol=1e-10)
    np.testing.assert_array_equal(grown.point_map, pointmap_from_fmap(C, sx.evecs, sy.evecs))
    assert np.mean(grown.point_map == truth) > 0.9
    every = [SampleLevel(k, np.arange(n), np.arange(m), np.arange(n)) for k in (20, 40)]
    full = zoomout(sx.evecs, sy.evecs, 5, 40, 5, point_map=nn, mass_source=sx.mass,
                   progress=False, nn_kernel="fused")
    np.testing.assert_array_equal(
        zoomout(sx.evecs, sy.evecs, 5, 40, 5, point_map=nn, mass_source=sx.mass,
                sample_levels=every, progress=False, nn_kernel="fused").point_map,
        full.point_map)
    with pytest.raises(ValueError, match="give sample_levels or samples_source"):
        zoomout(sx.evecs, sy.evecs, 10, 50, 5, point_map=nn, sample_levels=levels,
                samples_source=levels[0].samples_source)
    with pytest.raises(ValueError, match=r"sample_levels\[1\]: k_last must grow"):
        zoomout(sx.evecs, sy.evecs, 10, 50, 5, point_map=nn, mass_source=sx.mass,
                sample_levels=[levels[1], levels[0]])
    with pytest.raises(ValueError, match="the last sample level ends at k = 40, before k_end = 50"):
        zoomout(sx.evecs, sy.evecs, 10, 50, 5, point_map=nn, mass_source=sx.mass,
                sample_levels=levels[:2])
    with pytest.raises(ValueError, match=r"sample_levels\[0\]: sample_regions must be"):
        zoomout(sx.evecs, sy.evecs, 10, 50, 5, point_map=nn, mass_source=sx.mass,
                sample_levels=[SampleLevel(25, levels[0].samples_source, None,
                                           levels[2].regions), levels[2]])


def test_the_matchers_samples_grow_with_the_basis_as_nested_prefixes(rng):
    """``samples_per_k``: each size's count is ``samples_per_k * k`` rounded up to an
    eighth of ``n_samples``; the levels are prefixes of one farthest-point order per shape,
    so a larger level holds every sample of a smaller one."""
    from shapebench.matching import matchers

    assert matchers._sample_counts([35, 40, 100, 140], 2000, None) == [2000] * 4
    assert matchers._sample_counts([35, 40, 100, 140], 2000, 14.0) == [500, 750, 1500, 2000]
    assert matchers._sample_counts([5], 2000, 1.0) == [250]
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    shape = _bumpy_sphere()
    src = MatchInput(shape, fx, lambda: sx)
    tgt = MatchInput(shape.permuted(np.argsort(truth)), fy, lambda: sy)
    z = make_matcher("zoomout", sampling="fps_regions", n_samples=400, samples_per_k=8.0,
                     k_start=10, k_end=50)
    levels = z._sample_levels(src, tgt, 10, 400, seed=0)
    # sizes 15..50 by 5: 8 k rounded up to 50s, 120 -> 150, 160 and 200 -> 200, ...
    assert [(lv.k_last, lv.samples_source.size, lv.samples_target.size) for lv in levels] == [
        (15, 150, 150), (25, 200, 200), (30, 250, 250), (35, 300, 300), (40, 350, 350),
        (50, 400, 400)]
    for small, large in zip(levels, levels[1:], strict=False):
        assert np.isin(small.samples_source, large.samples_source).all()
        assert np.isin(small.samples_target, large.samples_target).all()
    for lv in levels:
        np.testing.assert_array_equal(
            lv.regions, nearest_neighbor_match(shape.vertices,
                                               shape.vertices[lv.samples_source]).target)
    assert np.mean(z.match(src, tgt).target == truth) > 0.9
    with pytest.raises(ValueError, match="samples_per_k needs n_samples and a farthest-point"):
        make_matcher("zoomout", samples_per_k=8.0, n_samples=100, k_end=40).match(src, tgt)


def test_the_cells_of_a_shape_are_memoised_and_forgotten_with_the_operators(rng, monkeypatch):
    """The cells kernel's k-means cells of a shape's basis are made once per process and
    role (a shape is in many pairs of a cell), hold what the uncached k-means gives, and
    are cleared with the operators (a benchmark of a cold pair stays cold); the maps are
    those of a run that makes its cells afresh."""
    from shapebench.matching import nn_kernels
    from shapebench.matching.fmap import clear_operator_cache
    zoomout_module = sys.modules["shapebench.matching.zoomout"]
    monkeypatch.setattr(zoomout_module, "CELLS_FROM", 0)  # cells for this small pair too

    truth, sx, sy, _, _ = _permuted_sphere_pair(rng)
    calls = []
    monkeypatch.setattr(zoomout_module, "kmeans_labels",
                        lambda rows, **kw: calls.append(kw) or nn_kernels.kmeans_labels(rows, **kw))
    partitions = []
    real = zoomout_module.CellPartition
    monkeypatch.setattr(zoomout_module, "CellPartition",
                        lambda *a, **kw: partitions.append(real(*a, **kw)) or partitions[-1])

    def run():
        return zoomout(sx.evecs, sy.evecs, 4, 20, 4, point_map=truth, mass_source=sx.mass,
                       progress=False).point_map

    clear_operator_cache()
    first = run()
    assert len(calls) == 2  # the source's and the target's cells
    np.testing.assert_array_equal(run(), first)
    assert len(calls) == 2  # the second pair of the same shapes: no k-means
    fresh = real(np.ascontiguousarray(sx.evecs[:, :20]), np.ascontiguousarray(sy.evecs[:, :20]))
    for made in partitions:
        np.testing.assert_array_equal(made.target_order, fresh.target_order)
        np.testing.assert_array_equal(made.target_bounds, fresh.target_bounds)
        for a, b in zip(made.source_groups, fresh.source_groups, strict=True):
            np.testing.assert_array_equal(a, b)
    # the shapes' roles swapped: each basis gets the other side's number of cells
    zoomout(sy.evecs, sx.evecs, 4, 20, 4, point_map=np.argsort(truth), mass_source=sy.mass,
            progress=False)
    assert len(calls) == 4
    clear_operator_cache()
    np.testing.assert_array_equal(run(), first)
    assert len(calls) == 6


def test_the_cells_are_made_on_the_first_of_several_steps_and_never_for_one(rng, monkeypatch):
    """A run of several point-map steps on the same rows ranks every step by the cells
    kernel (the partition made on the first: its k-means serves all of them); a single
    step (one descriptor step) never makes one, but the sampled run's final full step
    does (its shapes' cells are memoised for the other pairs they are in), with the
    fused kernel's map."""
    from shapebench.matching.zoomout import pointmap_from_fmap_and_descriptors
    zoomout_module = sys.modules["shapebench.matching.zoomout"]
    monkeypatch.setattr(zoomout_module, "CELLS_FROM", 0)
    truth, sx, sy, fx, fy = _permuted_sphere_pair(rng)
    calls = []
    for name in ("nearest_indices_columns", "nearest_indices"):
        real = getattr(zoomout_module, name)
        monkeypatch.setattr(zoomout_module, name, lambda *a, real=real, **kw:
                            calls.append(kw.get("partition") is not None) or real(*a, **kw))
    result = zoomout(sx.evecs, sy.evecs, 4, 20, 4, point_map=truth, mass_source=sx.mass,
                     progress=False)
    assert calls == [True] * 5  # 4 sizes and the final step, all by cells
    assert np.mean(result.point_map == truth) > 0.9
    calls.clear()
    k = result.fmap.shape[0]
    pointmap_from_fmap_and_descriptors(result.fmap, sx.evecs[:, :k], sy.evecs[:, :k], fx, fy,
                                       1.0, result.point_map, nn_kernel="cells")
    assert calls and not any(calls)
    calls.clear()
    samples = (np.sort(rng.choice(len(truth), 60, replace=False)),
               np.sort(rng.choice(len(truth), 60, replace=False)))

    def sampled(kernel):
        return zoomout(sx.evecs, sy.evecs, 4, 20, 4, point_map=truth, mass_source=sx.mass,
                       samples_source=samples[0], samples_target=samples[1], progress=False,
                       nn_kernel=kernel).point_map

    by_cells = sampled("cells")
    assert calls == [True] * 5  # the 4 sampled sizes, then the final full step by cells
    calls.clear()
    np.testing.assert_array_equal(by_cells, sampled("fused"))
    assert calls and not any(calls)
