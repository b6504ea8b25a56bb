"""Multi-scale features of section 4.1: layout, exactness, invariances, discrimination."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.datasets.base import ground_truth_pairs
from shapebench.descriptors.triplet_cnn import features as F
from shapebench.geometry.biharmonic import biharmonic_distances, max_biharmonic_distance
from shapebench.geometry.spectrum import Spectrum, compute_spectrum

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def humans():
    """Train shapes (pose 0) and two other poses of subject 0 of the tiny synthetic set."""
    from shapebench.datasets.synthetic import load_synthetic

    data = load_synthetic(preset="tiny")
    train = [r for r in data.split("train") if r.group == "human"]
    pose1, pose2 = data["human_s0_p1"], data["human_s0_p2"]
    return train, pose1, pose2


@pytest.fixture(scope="module", params=["paper", "improved"])
def fitted(request, humans):
    recipe = F.get_recipe(request.param)
    train, _, _ = humans
    spectra = [compute_spectrum(r.shape, k=recipe.k_eigs) for r in train]
    norm = F.fit_normalisation(spectra, recipe, n_points=100, seed=0)
    return recipe, norm


def _permuted_spectrum(spectrum: Spectrum, perm: np.ndarray) -> Spectrum:
    return Spectrum(spectrum.evals, spectrum.evecs[perm], spectrum.mass[perm], spectrum.laplacian,
                    spectrum.solver, spectrum.shape_hash)


def test_recipes_are_registered_and_paper_is_the_paper():
    paper = F.get_recipe("paper")
    assert paper.signature == (("hks_paper", 32),)
    assert not paper.soft_bins and paper.cov_center == "region" and paper.bin_edges == "uniform"
    assert paper.radii == (0.125, 0.25, 0.375, 0.5) and paper.radius_mode == "max_biharmonic"
    assert paper.his_weight == 0.5 and paper.n_bins == 32 and paper.k_eigs == 200
    assert F.paper_hks_times() == pytest.approx(2.0 ** (1.0 + 0.1 * np.arange(32)))
    assert set(F.RECIPES) >= {"paper", "improved"}
    with pytest.raises(ValueError, match="unknown triplet_cnn recipe"):
        F.get_recipe("nope")
    with pytest.raises(ValueError, match="64 x 64"):
        F.FeatureRecipe(signature=(("wks", 16),))
    assert F.FeatureRecipe.from_dict(F.RECIPES["improved"].to_dict()) == F.RECIPES["improved"]


def test_shape_and_histogram_columns(fitted, humans):
    recipe, norm = fitted
    _, pose1, _ = humans
    spectrum = compute_spectrum(pose1.shape, k=recipe.k_eigs)
    rows = np.arange(0, pose1.shape.n_vertices, 7)
    out = F.features_from_spectrum(spectrum, recipe, norm, rows=rows, parts=True)
    assert out["image"].shape == (rows.size, *recipe.image_shape)
    assert out["image"].dtype == np.float32
    assert np.isfinite(out["image"]).all()
    # M_his[b, q]: column q is the histogram of sample q, a probability distribution
    assert out["his"].shape == (rows.size, 4, 32, 32)
    assert np.allclose(out["his"].sum(axis=2), 1.0, atol=1e-5)
    assert (out["his"] >= 0).all()
    # nested balls, each holding the point itself
    count = out["count"]
    assert (count[:, 0] >= 1).all() and (np.diff(count, axis=1) >= 0).all()
    # the tiles are eq. 2 of regions 1..4 in the order [[1, 2], [3, 4]]
    # (the two-channel layout is tested in test_two_channel_layout_...)
    if recipe.layout != "sum":
        recipe = F.with_overrides(recipe, layout="sum")
        norm = F.fit_normalisation([spectrum], recipe, n_points=50, seed=0)
        out = F.features_from_spectrum(spectrum, recipe, norm, rows=rows, parts=True)
        assert out["image"].shape == (rows.size, 64, 64)
    loc = (recipe.his_weight * out["his"]
           + (1 - recipe.his_weight) * norm.cov_scale * out["cov"])
    raw = out["image"] * norm.pixel_std + norm.pixel_mean
    assert np.allclose(raw[:, :32, :32], loc[:, 0], atol=1e-4)
    assert np.allclose(raw[:, :32, 32:], loc[:, 1], atol=1e-4)
    assert np.allclose(raw[:, 32:, :32], loc[:, 2], atol=1e-4)
    assert np.allclose(raw[:, 32:, 32:], loc[:, 3], atol=1e-4)


def test_region_statistics_match_a_per_point_reference(fitted, humans):
    """Histograms exactly, covariances (eq. 1) to 1e-4 of the largest entry, vs float64."""
    recipe, norm = fitted
    _, pose1, _ = humans
    spectrum = compute_spectrum(pose1.shape, k=recipe.k_eigs)
    sig = F.standardized_signature(spectrum, recipe, norm)
    rows = np.array([0, 5, 111, 400, 801])
    stats = F.region_statistics(sig, spectrum, recipe, norm.bin_edges, rows, block_size=2)
    D = biharmonic_distances(spectrum, rows)
    dmax = max_biharmonic_distance(spectrum)
    area = spectrum.mass.sum()
    for i, row in enumerate(rows):
        for r, radius in enumerate(recipe.radii):
            if recipe.radius_mode == "max_biharmonic":
                inside = D[i] <= radius * dmax
            else:  # the smallest ball holding the area fraction
                order = np.argsort(D[i], kind="stable")
                k = np.searchsorted(np.cumsum(spectrum.mass[order]), radius * area)
                inside = D[i] <= D[i, order[k]]
            X = sig[inside]
            assert inside[row] and stats["count"][i, r] == inside.sum()
            if recipe.cov_center == "region":  # eq. 1
                ref_cov = np.cov(X.T, ddof=1) if X.shape[0] > 1 else np.zeros((32, 32))
            else:  # second moment about the training mean (zero)
                ref_cov = X.T @ X / X.shape[0]
            err = np.abs(stats["cov"][i, r] - ref_cov).max()
            assert err <= 1e-4 * max(np.abs(ref_cov).max(), 1e-12)
            for q in range(32):
                hist = _reference_histogram(X[:, q], norm.bin_edges[q], recipe.soft_bins)
                assert np.abs(stats["his"][i, r, :, q] - hist).max() < 1e-6


def _reference_histogram(values: np.ndarray, edges: np.ndarray, soft: bool) -> np.ndarray:
    """Hard: count per bin (ends absorb the outside). Soft: split between the two nearest
    bin centres in proportion to closeness, weights rounded to 1/64 as the feature does."""
    hist = np.zeros(32)
    centres = 0.5 * (edges[1:] + edges[:-1])
    for v in values:
        if not soft:
            b = min(max(int(np.searchsorted(edges, v, side="right")) - 1, 0), 31)
            hist[b] += 1.0
        elif v <= centres[0]:
            hist[0] += 1.0
        elif v >= centres[-1]:
            hist[-1] += 1.0
        else:
            j = int(np.searchsorted(centres, v, side="right")) - 1  # centres[j] <= v
            w_low = np.rint(64 * (centres[j + 1] - v) / (centres[j + 1] - centres[j])) / 64
            hist[j] += w_low
            hist[j + 1] += 1.0 - w_low
    return hist / values.size


def test_permutation_invariance(fitted, humans):
    recipe, norm = fitted
    _, pose1, _ = humans
    shape = pose1.shape
    spectrum = compute_spectrum(shape, k=recipe.k_eigs)
    perm = np.random.default_rng(0).permutation(shape.n_vertices)
    rows = np.arange(0, shape.n_vertices, 5)
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    base = F.features_from_spectrum(spectrum, recipe, norm, rows=rows)
    # the same eigenpairs, reordered: the feature of a vertex is unchanged
    permuted = F.features_from_spectrum(_permuted_spectrum(spectrum, perm), recipe, norm,
                                        rows=inverse[rows])
    assert np.abs(permuted - base).max() < 1e-4
    # end to end, eigenpairs recomputed on the permuted mesh
    again = F.multiscale_features(shape.permuted(perm), recipe, norm, rows=inverse[rows])
    close = np.abs(again - base).reshape(rows.size, -1).max(axis=1) < 1e-3
    assert close.mean() > 0.98


def test_rigid_motion_invariance(fitted, humans):
    recipe, norm = fitted
    _, pose1, _ = humans
    shape = pose1.shape
    q, _ = np.linalg.qr(np.random.default_rng(1).standard_normal((3, 3)))
    moved = shape.with_vertices(shape.vertices @ q.T + np.array([0.3, -2.0, 5.0]))
    rows = np.arange(0, shape.n_vertices, 5)
    a = F.multiscale_features(shape, recipe, norm, rows=rows)
    b = F.multiscale_features(moved, recipe, norm, rows=rows)
    close = np.abs(a - b).reshape(rows.size, -1).max(axis=1) < 1e-3
    assert close.mean() > 0.98


def test_same_point_on_two_poses_is_far_more_alike_than_random_points(fitted, humans):
    recipe, norm = fitted
    _, pose1, pose2 = humans
    gt = ground_truth_pairs(pose1, pose2)[::4]
    fa = F.multiscale_features(pose1.shape, recipe, norm, rows=gt[:, 0]).reshape(len(gt), -1)
    fb = F.multiscale_features(pose2.shape, recipe, norm).reshape(pose2.shape.n_vertices, -1)
    rng = np.random.default_rng(0)
    d_gt = np.linalg.norm(fa - fb[gt[:, 1]], axis=1)
    d_rand = np.linalg.norm(fa - fb[rng.integers(0, fb.shape[0], len(gt))], axis=1)
    assert (d_gt < d_rand).mean() > 0.9
    # and the true match ranks among the 1% nearest of all vertices 20x more often than chance
    k = int(0.01 * fb.shape[0])
    d2 = (fa ** 2).sum(1)[:, None] + (fb ** 2).sum(1)[None, :] - 2.0 * fa @ fb.T
    rank = (d2 <= (d_gt ** 2)[:, None] * (1 + 1e-5)).sum(axis=1)
    assert (rank <= k).mean() > 20 * k / fb.shape[0]


def test_bin_edges_are_fixed_from_training_and_stored(fitted, humans):
    recipe, norm = fitted
    edges = norm.bin_edges
    assert edges.shape == (32, 33) and (np.diff(edges, axis=1) > 0).all()
    restored = F.FeatureNormalisation.from_arrays(norm.to_arrays())
    assert restored.hash() == norm.hash()
    assert np.array_equal(restored.bin_edges, edges) and restored.cov_scale == norm.cov_scale
    # values beyond the training range fall into the end bins
    values = np.array([[edges[0, 0] - 10.0], [edges[0, -1] + 10.0]])
    assert F.bin_indices(values, edges[:1]).ravel().tolist() == [0, 31]


def test_scale_matching_weighs_the_two_halves_alike(fitted, humans):
    """``c = rms(M_his) / rms(M_cov)`` on the training set: on other points the ratio is ~1."""
    recipe, norm = fitted
    train, _, _ = humans
    spectrum = compute_spectrum(train[0].shape, k=recipe.k_eigs)
    sig = F.standardized_signature(spectrum, recipe, norm)
    rows = np.arange(3, train[0].shape.n_vertices, 11)
    stats = F.region_statistics(sig, spectrum, recipe, norm.bin_edges, rows)
    ratio = np.sqrt(np.mean(np.square(norm.cov_scale * stats["cov"].astype(np.float64)))) / \
        np.sqrt(np.mean(np.square(stats["his"].astype(np.float64))))
    assert 0.5 < ratio < 2.0


def test_stored_features_come_back_from_the_cache(fitted, humans, tmp_path):
    from shapebench.geometry.cache import Cache

    recipe, norm = fitted
    _, pose1, _ = humans
    cache = Cache(tmp_path)
    rows = np.array([3, 1, 2])
    first = F.multiscale_features(pose1.shape, recipe, norm, rows=rows, cache=cache, store=True)
    entries = list((tmp_path / "triplet_cnn" / "features").glob("*.npz"))
    second = F.multiscale_features(pose1.shape, recipe, norm, rows=rows, cache=cache, store=True)
    assert len(entries) == 1 and np.array_equal(first, second)
    direct = F.multiscale_features(pose1.shape, recipe, norm, rows=rows, cache=cache)
    assert np.abs(direct - first).max() < 1e-2 * max(np.abs(direct).max(), 1)  # float16 store


def test_two_channel_layout_keeps_histograms_and_covariances_apart(humans):
    recipe = F.get_recipe("improved")
    assert recipe.layout == "channels"
    assert recipe.n_channels == 2 and recipe.image_shape == (2, 64, 64)
    train, pose1, _ = humans
    spectra = [compute_spectrum(r.shape, k=recipe.k_eigs) for r in train]
    norm = F.fit_normalisation(spectra, recipe, n_points=60, seed=0)
    spectrum = compute_spectrum(pose1.shape, k=recipe.k_eigs)
    rows = np.arange(0, pose1.shape.n_vertices, 11)
    out = F.features_from_spectrum(spectrum, recipe, norm, rows=rows, parts=True)
    assert out["image"].shape == (rows.size, 2, 64, 64)
    raw = out["image"] * norm.pixel_std + norm.pixel_mean
    for r, (i, j) in enumerate([(0, 0), (0, 32), (32, 0), (32, 32)]):
        assert np.allclose(raw[:, 0, i:i + 32, j:j + 32], out["his"][:, r], atol=1e-4)
        assert np.allclose(raw[:, 1, i:i + 32, j:j + 32], norm.cov_scale * out["cov"][:, r],
                           atol=1e-4)
    with pytest.raises(ValueError, match="layout"):
        F.FeatureRecipe(layout="stacked")


def test_area_balls_from_a_partial_sort_are_those_of_a_full_sort():
    """``_ball_masks`` sorts only the nearest vertices that can decide a radius; the balls
    must be those of sorting whole rows, ties and very uneven vertex areas included."""
    rng = np.random.default_rng(3)
    recipe = F.get_recipe("improved")
    n = 900
    mass = rng.lognormal(sigma=1.5, size=n)  # areas spread over orders of magnitude
    D = np.round(rng.random((40, n)), 2)  # many ties
    D[np.arange(40), rng.choice(n, 40)] = 0.0
    got = F._ball_masks(D, recipe, 0.0, mass)
    order = np.argsort(D, axis=1, kind="stable")
    cum = np.cumsum(mass[order], axis=1)
    for r, fraction in enumerate(recipe.radii):
        k = np.argmax(cum >= fraction * mass.sum(), axis=1)
        radius = D[np.arange(40), order[np.arange(40), k]]
        np.testing.assert_array_equal(got[r], D <= radius[:, None])
    assert 0 < got[-1].mean() < 0.5  # the outer ball is a real subset


def test_area_shells_hold_the_vertices_of_the_ball_masks():
    """The shells built straight from the partial sort (no dense masks) are exactly the
    differences of consecutive ball masks, ties and uneven areas included; where a tie
    at the partition's cut could put more vertices in the outer ball, there are none
    (the masks are used instead)."""
    rng = np.random.default_rng(4)
    recipe = F.get_recipe("improved")
    n = 900
    mass = rng.lognormal(sigma=1.5, size=n)
    D = np.round(rng.random((40, n)), 3)  # ties
    D[np.arange(40), rng.choice(n, 40)] = 0.0
    masks = F._ball_masks(D, recipe, 0.0, mass)
    shells = F._area_shells(D, recipe, mass)
    assert shells is not None
    previous = np.zeros_like(masks[0])
    for mask, shell in zip(masks, shells, strict=True):
        np.testing.assert_array_equal(shell.toarray() > 0, mask & ~previous)
        assert shell.has_sorted_indices
        previous = mask
    tied = np.ones((3, n))  # every distance equal: the outer ball is every vertex
    tied[:, 0] = 0.0
    assert F._area_shells(tied, recipe, np.ones(n)) is None
    assert F._ball_masks(tied, recipe, 0.0, np.ones(n))[-1].all()
