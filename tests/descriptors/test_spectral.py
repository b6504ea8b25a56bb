"""HKS, WKS, GPS and the baselines against closed forms and independent references."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from shapebench.descriptors.baselines import XYZ, RandomDescriptor
from shapebench.descriptors.spectral import (
    GPS,
    HKS,
    HKS_RECIPES,
    WKS,
    WKS_RECIPES,
    scale_factor,
)
from shapebench.geometry.laplacian import laplacian
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.spectrum import compute_spectrum
from shapebench.kinds.testing import bumpy_ellipsoid

# On the unit sphere the eigenvalue l(l+1) has 2l+1 eigenfunctions; l <= 13 gives 196
# eigenpairs, whole eigenspaces only (the 197th eigenvalue, 210, is far from 182).
SPHERE_K = 196


@pytest.fixture(scope="module")
def sphere():
    return icosphere(4)  # 2,562 vertices


@pytest.fixture(scope="module")
def bumpy():
    return bumpy_ellipsoid(3)  # 642 vertices, no symmetry


def dense_eigenpairs(shape, k):
    """Reference eigenpairs from a dense generalised eigensolver (not ARPACK)."""
    L, M = laplacian(shape.vertices, shape.faces, "cotan")
    evals, evecs = scipy.linalg.eigh(L.toarray(), M.toarray(), subset_by_index=[0, k - 1])
    return np.clip(evals, 0.0, None), evecs, M.diagonal()


# -- closed forms ----------------------------------------------------------------------
def test_scaled_hks_and_wks_are_constant_on_the_sphere(sphere, bumpy):
    # Addition theorem: sum_m Y_lm(x)^2 = (2l+1) / (4 pi) at every x. With unit-area
    # scaling and per-sample normalisation (heat trace for HKS, C(e) for WKS) both
    # descriptors are exactly 1 everywhere on a round sphere.
    hks = HKS(k=SPHERE_K).compute(sphere)
    wks = WKS(k=SPHERE_K).compute(sphere)
    assert np.abs(hks - 1.0).max() < 0.02
    assert np.abs(wks - 1.0).max() < 0.1  # high energies see the mesh's multiplet splitting
    # ... which is a property of the sphere: a bumpy shape is far from constant.
    assert np.abs(HKS(k=SPHERE_K).compute(bumpy) - 1.0).max() > 0.2
    assert np.abs(WKS(k=SPHERE_K).compute(bumpy) - 1.0).max() > 0.5


def test_raw_hks_on_the_sphere_matches_the_analytic_series(sphere):
    d = HKS(recipe="chen2018", k=SPHERE_K, scale="none")
    times = np.array([0.05, 0.1, 0.3])
    spectrum = d.spectrum(sphere)
    from shapebench.descriptors.spectral import heat_kernel_signature

    h = heat_kernel_signature(spectrum.evals, np.square(spectrum.evecs), times)
    ell = np.arange(14)
    analytic = ((2 * ell + 1)[:, None] / (4 * np.pi)
                * np.exp(-np.outer(ell * (ell + 1), times))).sum(axis=0)
    np.testing.assert_allclose(h, np.broadcast_to(analytic, h.shape), rtol=0.02)


def test_hks_mass_integral_is_the_heat_trace(bumpy):
    # sum_x M_x HKS(x, t) = sum_k exp(-t lambda_k), by M-orthonormality.
    d = HKS(recipe="chen2018", scale="none")  # raw HKS on the mesh as given
    spectrum = d.spectrum(bumpy)
    hks = d.compute(bumpy).astype(np.float64)
    times = d.samples(spectrum)
    trace = np.exp(-np.outer(spectrum.evals, times)).sum(axis=0)
    np.testing.assert_allclose(spectrum.mass @ hks, trace, rtol=1e-5)
    # With unit-area scaling and heat-trace scaling, the integral is the area.
    scaled = HKS().compute(bumpy).astype(np.float64)
    np.testing.assert_allclose(spectrum.mass @ scaled, np.full(scaled.shape[1], bumpy.area),
                               rtol=1e-5)


def test_wks_mass_integral_is_the_area(bumpy):
    wks = WKS().compute(bumpy).astype(np.float64)
    mass = compute_spectrum(bumpy, k=200).mass
    # sum_x M_x A phi_k(x)^2 = A for every non-zero mode, so each column integrates to A.
    np.testing.assert_allclose(mass @ wks, np.full(wks.shape[1], bumpy.area), rtol=1e-5)


# -- independent references ------------------------------------------------------------
def reference_hks(evals, evecs, mass, times, unit_area, heat_trace):
    area = mass.sum() if unit_area else 1.0
    lam = evals * area
    out = np.zeros((evecs.shape[0], len(times)))
    for j, t in enumerate(times):
        for k in range(len(lam)):
            out[:, j] += np.exp(-t * lam[k]) * area * evecs[:, k] ** 2
        if heat_trace:
            out[:, j] /= sum(np.exp(-t * lam[k]) for k in range(len(lam)))
    return out


def reference_wks(evals, evecs, mass, recipe, n=100):
    area = mass.sum()
    lam = evals * area
    modes = [k for k in range(len(lam)) if lam[k] > 1e-8 * lam.max()]
    log_lam = np.log(lam[modes])
    if recipe == "aubry2011":
        energies = np.linspace(log_lam[0], log_lam.max() / 1.02, n)
        sigma = 6.0 * (energies[1] - energies[0])
    else:  # pyfm
        sigma = 7.0 * (log_lam.max() - log_lam[0]) / n
        energies = np.linspace(log_lam[0] + 2 * sigma, log_lam.max() - 2 * sigma, n)
    out = np.zeros((evecs.shape[0], n))
    for j, e in enumerate(energies):
        weights = np.exp(-((e - log_lam) ** 2) / (2 * sigma ** 2))
        for w, k in zip(weights, modes, strict=True):
            out[:, j] += w * area * evecs[:, k] ** 2
        out[:, j] /= weights.sum()
    return out, energies


def test_hks_recipes_match_a_reference_written_from_the_definition(bumpy):
    evals, evecs, mass = dense_eigenpairs(bumpy, 200)
    lam1, lam_max = evals[1] * mass.sum(), evals[-1] * mass.sum()
    sun_times = np.exp(np.linspace(np.log(4 * np.log(10) / lam_max),
                                   np.log(4 * np.log(10) / lam1), 100))
    d = HKS()
    np.testing.assert_allclose(d.samples(bumpy), sun_times, rtol=1e-5)
    ref = reference_hks(evals, evecs, mass, sun_times, unit_area=True, heat_trace=True)
    np.testing.assert_allclose(d.compute(bumpy), ref, rtol=1e-4, atol=1e-6 * ref.max())

    paper_times = [2.0 ** (1 + 0.1 * j) for j in range(32)]
    d = HKS(recipe="chen2018")
    np.testing.assert_allclose(d.samples(bumpy), paper_times, rtol=1e-12)
    ref = reference_hks(evals, evecs, mass, paper_times, unit_area=False, heat_trace=False)
    np.testing.assert_allclose(d.compute(bumpy), ref, rtol=1e-4, atol=1e-6 * ref.max())


@pytest.mark.parametrize("recipe", sorted(WKS_RECIPES))
def test_wks_recipes_match_a_reference_written_from_the_definition(bumpy, recipe):
    evals, evecs, mass = dense_eigenpairs(bumpy, WKS_RECIPES[recipe].k)
    ref, energies = reference_wks(evals, evecs, mass, recipe)
    d = WKS(recipe=recipe)
    np.testing.assert_allclose(d.samples(bumpy), energies, rtol=1e-6)
    np.testing.assert_allclose(d.compute(bumpy), ref, rtol=1e-4, atol=1e-6 * ref.max())


def test_osd_benchmark_hks_recipe(bumpy):
    d = HKS(recipe="osd_benchmark")
    spectrum = d.spectrum(bumpy)
    assert spectrum.k == 300
    np.testing.assert_allclose(spectrum.evals[299] * scale_factor(spectrum, "lambda300"), 0.12)
    np.testing.assert_allclose(d.samples(spectrum), 2.0 ** np.linspace(8, 14, 16))
    x = d.compute(bumpy)
    assert x.shape == (bumpy.n_vertices, 16)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, rtol=1e-5)
    # Reference: heat-trace-scaled HKS at those times on the lambda_300 = 0.12 scale.
    f = 0.12 / spectrum.evals[299]
    coefs = np.exp(-np.outer(spectrum.evals * f, 2.0 ** np.linspace(8, 14, 16)))
    ref = (np.square(spectrum.evecs) * f) @ coefs / coefs.sum(axis=0)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(x, ref, rtol=1e-4, atol=1e-6)


# -- scale -----------------------------------------------------------------------------
@pytest.mark.parametrize("descriptor", [HKS(), HKS(recipe="osd_benchmark"), WKS(),
                                        WKS(recipe="pyfm"), GPS()], ids=repr)
def test_normalising_recipes_are_scale_invariant(bumpy, descriptor):
    a = descriptor.compute(bumpy)
    b = descriptor.compute(bumpy.scaled(3.0))
    assert np.abs(a - b).max() <= 1e-3 * np.abs(a).max()


def test_paper_recipe_uses_absolute_times_and_is_not_scale_invariant(bumpy):
    d = HKS(recipe="chen2018")
    a, b = d.compute(bumpy), d.compute(bumpy.scaled(3.0))
    assert np.abs(a - b).max() > 0.1 * np.abs(a).max()


def test_scale_invariant_hks_tolerates_rescaling(bumpy):
    # Put the shape at the recipe's scale, then rescale it with scale="none" (no
    # normalisation): SI-HKS barely changes, a plain HKS at fixed times does.
    spectrum = compute_spectrum(bumpy, k=300)
    base = bumpy.scaled(1.0 / np.sqrt(scale_factor(spectrum, "lambda300")))
    si = HKS(recipe="bronstein2010_si", scale="none")
    plain = HKS(recipe="osd_benchmark", scale="none")

    def change(d):
        a, b = d.compute(base), d.compute(base.scaled(1.5))
        return np.abs(a - b).max() / np.abs(a).max()

    assert si.compute(base).shape == (bumpy.n_vertices, 20)
    assert change(si) < 0.03
    assert change(plain) > 0.1


def test_unknown_recipe_and_scale_are_clear_errors(bumpy):
    with pytest.raises(ValueError, match="unknown HKS recipe"):
        HKS(recipe="nope").compute(bumpy)
    with pytest.raises(ValueError, match="unknown scale"):
        WKS(scale="nope").compute(bumpy)
    with pytest.raises(ValueError, match="300 eigenpairs"):
        HKS(recipe="osd_benchmark", k=200).compute(bumpy)
    assert set(HKS_RECIPES) == {"chen2018", "sun2009_range", "osd_benchmark",
                                "bronstein2010_si"}


# -- GPS and baselines -----------------------------------------------------------------
def test_gps_matches_dense_reference_up_to_sign(bumpy):
    evals, evecs, _ = dense_eigenpairs(bumpy, 21)
    ref = evecs[:, 1:21] / np.sqrt(evals[1:21])
    x = GPS(n_components=20).compute(bumpy)
    np.testing.assert_allclose(np.abs(x), np.abs(ref), rtol=1e-3, atol=1e-5 * np.abs(ref).max())


def test_xyz_is_centred_and_area_normalised(bumpy):
    x = XYZ().compute(bumpy).astype(np.float64)
    moved = bumpy.with_vertices(bumpy.vertices * 2.0 + np.array([1.0, -3.0, 5.0]))
    np.testing.assert_allclose(XYZ().compute(moved), x, atol=1e-6)
    v, f, w = bumpy.vertices, bumpy.faces, bumpy.face_areas()
    centroid = (w[:, None] * v[f].mean(axis=1)).sum(axis=0) / w.sum()
    np.testing.assert_allclose(x, (v - centroid) / np.sqrt(w.sum()), rtol=1e-6, atol=1e-7)


def test_random_descriptor_is_seeded_by_content_and_seed(bumpy):
    a = RandomDescriptor(dim=8).compute(bumpy)
    assert a.shape == (bumpy.n_vertices, 8)
    np.testing.assert_array_equal(a, RandomDescriptor(dim=8).compute(bumpy.with_vertices(
        bumpy.vertices, name="renamed")))
    assert not np.allclose(a, RandomDescriptor(dim=8, seed=1).compute(bumpy))
    assert not np.allclose(a, RandomDescriptor(dim=8).compute(bumpy.scaled(2.0)))


def test_wks_pyfm_recipe_is_pyfms_standard_pipeline_descriptor(bumpy):
    """``WKS(recipe="pyfm")`` equals the descriptors of pyFM's ``preprocess(n_descr=100,
    descr_type="WKS")`` (k_descr = 128) on the same eigenpairs, up to pyFM's per-column
    L2(M) normalisation."""
    pytest.importorskip("pyFM")
    import scipy.sparse as sp
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    spectrum = compute_spectrum(bumpy, k=200)

    def mesh():
        m = TriMesh(np.asarray(bumpy.vertices, dtype=np.float64), np.asarray(bumpy.faces))
        m.mass = sp.diags(np.asarray(spectrum.mass)).tocsc()
        m.eigenvalues = np.array(spectrum.evals, dtype=np.float64)
        m.eigenvectors = np.array(spectrum.evecs, dtype=np.float64)
        return m

    model = FunctionalMapping(mesh(), mesh())
    model.preprocess(k_process=200, n_descr=100, descr_type="WKS", verbose=False)
    theirs = np.asarray(model.descr1)
    ours = WKS(recipe="pyfm").compute_from_spectrum(spectrum).astype(np.float64)
    ours /= np.sqrt(spectrum.mass @ ours ** 2)
    np.testing.assert_allclose(ours, theirs, rtol=1e-4, atol=1e-6 * np.abs(theirs).max())
