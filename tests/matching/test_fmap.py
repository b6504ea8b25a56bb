"""Functional maps from descriptors: the solver against a brute-force least squares, the
operators against loops and an analytic reflection case."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.geometry.primitives import icosphere
from shapebench.geometry.spectrum import compute_spectrum
from shapebench.matching.fmap import (
    face_gradients,
    fmap_energy,
    fmap_from_descriptors,
    laplacian_mask,
    multiplication_operators,
    orientation_operators,
    solve_fmap,
)


def _surface(subdivisions: int = 2):
    s = icosphere(subdivisions)
    v = s.vertices
    v = v * (1 + 0.15 * np.sin(3 * v[:, [0]] + 2 * v[:, [1]] ** 2 + v[:, [2]])
             + 0.1 * np.sin(4 * v[:, [1]] + 1))
    return s.with_vertices(v * np.array([1.0, 0.8, 0.6]))


def _sym(rng, p, k):
    m = rng.standard_normal((p, k, k))
    return m + m.transpose(0, 2, 1)


def test_solve_fmap_is_the_brute_force_weighted_least_squares(rng):
    kx, ky, p = 5, 6, 7
    A, B = rng.standard_normal((kx, p)), rng.standard_normal((ky, p))
    mask = rng.random((kx, ky))
    mult = (_sym(rng, p, kx), _sym(rng, p, ky))
    orient = (rng.standard_normal((p, kx, kx)), rng.standard_normal((p, ky, ky)))
    w, w_lap = (1.0, 0.7, 0.3), 0.2
    C = solve_fmap(A, B, mask, [mult, orient], w, w_lap, skew_operators=[1])
    # row-major vec(C): vec(C M) = kron(I, M^T) vec(C), vec(M C) = kron(M, I) vec(C)
    n = kx * ky
    terms = [np.kron(np.eye(kx), B.T), np.diag(np.sqrt(mask.ravel()))]
    for ops_x, ops_y in (mult, orient):
        terms.append(np.vstack([np.kron(np.eye(kx), gy.T) - np.kron(gx, np.eye(ky))
                                for gx, gy in zip(ops_x, ops_y, strict=True)]))
    weights = [w[0], w_lap, w[1], w[2]]
    # canonical scales (pyFM 1.3), written out with loops
    m = min(kx, ky)
    gram = [F[1:].T @ F[1:] for F in (A, B)]
    p_eff = np.mean([np.trace(g) ** 2 / np.sum(g ** 2) for g in gram])
    taus = [m * sum(B[i, j] ** 2 for i in range(1, ky) for j in range(p)) / ky / p_eff,
            m * mask.sum() / n]
    for (ops_x, ops_y), skew in ((mult, False), (orient, True)):
        total = sum(ky * np.sum(gx ** 2) + kx * np.sum(gy ** 2)
                    - (0 if skew else 2 * np.trace(gx) * np.trace(gy))
                    for gx, gy in zip(ops_x, ops_y, strict=True))
        taus.append(m * total / n / p_eff)
    scale = [np.sqrt(wt / tau) for wt, tau in zip(weights, taus, strict=True)]
    lhs = np.vstack([s * L for s, L in zip(scale, terms, strict=True)])
    rhs = np.concatenate([scale[0] * A.ravel(), np.zeros(lhs.shape[0] - A.size)])
    ref = np.linalg.lstsq(lhs, rhs, rcond=None)[0].reshape(kx, ky)
    np.testing.assert_allclose(C, ref, atol=1e-9)
    # and fmap_energy evaluates the same terms directly
    e = fmap_energy(C, A, B, mask, [mult, orient])
    np.testing.assert_allclose(e["operators1"], np.sum((terms[3] @ C.ravel()) ** 2), rtol=1e-10)


def test_operators_against_loops(rng):
    shape = _surface(1)
    spec = compute_spectrum(shape, k=8, cache=False)
    f = rng.standard_normal((shape.n_vertices, 3))
    ev, m = spec.evecs, spec.mass
    mult = multiplication_operators(ev, m, f, dtype=np.float64)
    for d in range(3):
        np.testing.assert_allclose(mult[d], ev.T @ np.diag(m * f[:, d]) @ ev, atol=1e-12)
    # gradients: the per-face solution of g.(p1-p0) = f1-f0, g.(p2-p0) = f2-f0, g.n = 0
    V, F = shape.vertices, shape.faces
    grads = face_gradients(V, F, f)
    ops = orientation_operators(V, F, ev, m, f, dtype=np.float64)
    ref = np.zeros_like(ops)
    for t, (i, j, k) in enumerate(F):
        e1, e2 = V[j] - V[i], V[k] - V[i]
        normal = np.cross(e1, e2)
        area = 0.5 * np.linalg.norm(normal)
        normal /= 2 * area
        system = np.vstack([e1, e2, normal])
        g_f = np.linalg.solve(system, np.vstack([f[j] - f[i], f[k] - f[i], np.zeros(3)]))
        g_b = np.linalg.solve(system, np.vstack([ev[j] - ev[i], ev[k] - ev[i], np.zeros(ev.shape[1])]))
        np.testing.assert_allclose(grads[t], g_f, atol=1e-9)
        rotated = np.cross(normal, g_f.T)  # (p, 3): n x grad f_d
        per_face = rotated @ g_b  # (p, k): <n x grad f_d, grad phi_j>
        spread = area / 3 * (ev[i] + ev[j] + ev[k])  # mass share of each vertex
        ref += spread[None, :, None] * per_face[:, None, :]
    np.testing.assert_allclose(ops, ref, atol=1e-9)


def test_operators_summed_in_chunks_equal_the_single_product(rng, monkeypatch):
    """Large meshes sum the operator terms over row (face) chunks to keep memory flat;
    the chunked sums equal the one-product result."""
    import shapebench.matching.fmap as fmap_module

    shape = _surface(1)
    spec = compute_spectrum(shape, k=8, cache=False)
    f = rng.standard_normal((shape.n_vertices, 3))
    ev, m, V, F = spec.evecs, spec.mass, shape.vertices, shape.faces
    whole = (multiplication_operators(ev, m, f, dtype=np.float64),
             orientation_operators(V, F, ev, m, f, dtype=np.float64))
    assert len(fmap_module._row_chunks(shape.n_vertices, 8)) == 1
    monkeypatch.setattr(fmap_module, "OPERATOR_CHUNK_ELEMENTS", 64 * 7)  # 7 rows per chunk
    monkeypatch.setattr(fmap_module, "ORIENTATION_CHUNK_ELEMENTS", 8 * 3 * 7)  # 7 faces
    assert len(fmap_module._row_chunks(F.shape[0], 8)) == -(-F.shape[0] // 7)
    chunked = (multiplication_operators(ev, m, f, dtype=np.float64),
               orientation_operators(V, F, ev, m, f, dtype=np.float64))
    for one, many in zip(whole, chunked, strict=True):
        np.testing.assert_allclose(many, one, rtol=1e-12, atol=1e-14)
    n, k = ev.shape  # the symmetric half summed and mirrored = the full (n, k k) x (n, p) product
    products = ((m[:, None] * ev)[:, :, None] * ev[:, None, :]).reshape(n, k * k)
    np.testing.assert_allclose(whole[0], (products.T @ f).T.reshape(3, k, k), rtol=1e-13,
                               atol=1e-15)


def test_orientation_operators_equal_the_per_face_definition(rng):
    """Reference: the definition summed face by face in plain loops, ``G^d_ij = sum_F
    (a/3) (sum_v Phi_i[v]) <n x grad f_d, grad Phi_j>`` with each gradient built from the
    triangle's edges (``grad g = sum_v g_v (n x e_v) / (2a)``)."""
    shape = _surface(3)
    spec = compute_spectrum(shape, k=6, cache=False)
    f = rng.standard_normal((shape.n_vertices, 2))
    ev, m, V, F = spec.evecs, spec.mass, shape.vertices, shape.faces
    expected = np.zeros((2, 6, 6))
    for tri in F:
        p0, p1, p2 = V[tri]
        cross = np.cross(p1 - p0, p2 - p0)
        twice_area = np.linalg.norm(cross)
        normal = cross / twice_area

        def grad(values, tri=tri, p0=p0, p1=p1, p2=p2, normal=normal, twice_area=twice_area):
            edges = (p2 - p1, p0 - p2, p1 - p0)
            return sum(values[tri[i]] * np.cross(normal, edges[i]) / twice_area for i in range(3))

        for d in range(2):
            rotated = np.cross(normal, grad(f[:, d]))
            for j in range(6):
                inner = rotated @ grad(ev[:, j])
                expected[d, :, j] += twice_area / 6.0 * ev[tri].sum(axis=0) * inner
    np.testing.assert_allclose(orientation_operators(V, F, ev, m, f, dtype=np.float64), expected, rtol=1e-10,
                               atol=1e-12)


def test_orientation_operator_changes_sign_under_a_reflection(rng):
    shape = _surface(2)
    mirrored = type(shape)(shape.vertices * np.array([-1.0, 1.0, 1.0]), shape.faces[:, ::-1])
    spec = compute_spectrum(shape, k=10, cache=False)
    f = rng.standard_normal((shape.n_vertices, 2))
    ops = orientation_operators(shape.vertices, shape.faces, spec.evecs, spec.mass, f,
                                dtype=np.float64)
    ops_m = orientation_operators(mirrored.vertices, mirrored.faces, spec.evecs, spec.mass, f,
                                  dtype=np.float64)
    assert np.abs(ops).max() > 1e-3
    np.testing.assert_allclose(ops_m, -ops, atol=1e-10)
    rev = orientation_operators(shape.vertices, shape.faces, spec.evecs, spec.mass, f,
                                reversing=True, dtype=np.float64)
    np.testing.assert_allclose(rev, -ops)


def test_float32_operators_agree_with_float64_and_give_the_same_map(rng):
    """The default float32 products of the operator terms agree with the float64 ones to
    1e-5 relative, and the functional map and point map they give are the same."""
    from shapebench.matching.fmap import fmap_from_descriptors
    from shapebench.matching.zoomout import pointmap_from_fmap

    shape = _surface(4)
    spec = compute_spectrum(shape, k=20, cache=False)
    f = rng.standard_normal((shape.n_vertices, 16))
    ev, m, V, F = spec.evecs, spec.mass, shape.vertices, shape.faces
    for compute in (lambda dt: multiplication_operators(ev, m, f, dtype=dt),
                    lambda dt: orientation_operators(V, F, ev, m, f, dtype=dt)):
        single, double = compute(np.float32), compute(np.float64)
        assert single.dtype == np.float64  # summed and returned in float64
        assert np.abs(single - double).max() <= 1e-5 * np.abs(double).max()
        assert np.abs(single - double).max() > 0  # the products did run in float32
    other = _surface(5)
    spec_o = compute_spectrum(other, k=20, cache=False)
    g = rng.standard_normal((other.n_vertices, 16))
    maps = {}
    for dt in (np.float32, np.float64):
        with pytest.MonkeyPatch.context() as mp:
            import shapebench.matching.fmap as fmap_module

            mp.setattr(fmap_module, "multiplication_operators",
                       lambda *a, dt=dt, **k: multiplication_operators(*a, **k, dtype=dt))
            mp.setattr(fmap_module, "orientation_operators",
                       lambda *a, dt=dt, **k: orientation_operators(*a, **k, dtype=dt))
            fmap_module.clear_operator_cache()
            C = fmap_from_descriptors(spec, spec_o, f, g, 10, shape_source=shape,
                                      shape_target=other)
        maps[np.dtype(dt).name] = (C, pointmap_from_fmap(C, spec.evecs, spec_o.evecs))
    np.testing.assert_allclose(maps["float32"][0], maps["float64"][0], rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(maps["float32"][1], maps["float64"][1])


def test_laplacian_masks():
    lx, ly = np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 4.0])
    sq = laplacian_mask(lx, ly, "squared")
    np.testing.assert_allclose(sq, (ly[None] / 4 - lx[:, None] / 4) ** 2)
    res = laplacian_mask(lx, ly, "resolvent", gamma=0.5)
    assert res.shape == (3, 3) and res[0, 0] == 0 and res[1, 1] == 0
    assert np.all(res[np.triu_indices(3, 1)] > 0) and res.max() <= 2.0  # bounded


def test_identical_shapes_give_the_identity_map():
    """Every term vanishes at C = I and the system is definite: the minimiser is I."""
    shape = _surface(3)
    spec = compute_spectrum(shape, k=40, cache=False)
    from shapebench.descriptors.spectral import WKS

    d = WKS(k=40).compute_from_spectrum(spec)
    C = fmap_from_descriptors(spec, spec, d, d, 20, shape_source=shape, shape_target=shape)
    np.testing.assert_allclose(C, np.eye(20), atol=1e-6)


def test_canonical_scales_are_pyfms(rng):
    """The term scales equal pyFM 1.3's ``canonical_taus`` (pyFM's ``mesh1`` is our
    target: its ``descr1_red`` is ``B``, its operators come first, its mask is ``mask.T``)."""
    import pytest

    weights = pytest.importorskip("pyFM.optimize.weights")
    from shapebench.matching.fmap import canonical_scales

    kx, ky, p = 6, 5, 9
    A, B = rng.standard_normal((kx, p)), rng.standard_normal((ky, p))
    mask = rng.random((kx, ky))
    mult = (_sym(rng, p, kx), _sym(rng, p, ky))
    skew = rng.standard_normal((p, kx, kx)), rng.standard_normal((p, ky, ky))
    orient = (skew[0] - skew[0].transpose(0, 2, 1), skew[1] - skew[1].transpose(0, 2, 1))
    ours = canonical_scales(A, B, mask, [mult, orient], skew_operators=[1])
    theirs = weights.canonical_taus(B, A, (list(mult[1]), list(mult[0])),
                                    (list(orient[1]), list(orient[0])), mask.T)
    np.testing.assert_allclose(ours, theirs, rtol=1e-12)


def test_operators_are_memoised_by_content(rng, monkeypatch):
    """A shape's operator terms are computed once per process for the same arrays (the
    pairs of a cell share shapes), recomputed for other arrays, and read-only."""
    import shapebench.matching.fmap as fmap_module

    fmap_module.clear_operator_cache()
    calls = []

    def counted(*arrays, **options):
        calls.append(options)
        return multiplication_operators(*arrays)

    shape = _surface(1)
    spec = compute_spectrum(shape, k=8, cache=False)
    f = rng.standard_normal((shape.n_vertices, 3))
    first = fmap_module.cached_operators("m", counted, spec.evecs, spec.mass, f)
    again = fmap_module.cached_operators("m", counted, spec.evecs.copy(), spec.mass, f.copy())
    assert len(calls) == 1 and again is first and not first.flags.writeable
    np.testing.assert_array_equal(first, multiplication_operators(spec.evecs, spec.mass, f))
    fmap_module.cached_operators("m", counted, spec.evecs, spec.mass, f + 1e-9)
    fmap_module.cached_operators("m", counted, spec.evecs, spec.mass, f, option=1)
    assert len(calls) == 3
    monkeypatch.setattr(fmap_module, "OPERATOR_CACHE_BYTES", first.nbytes)
    fmap_module.cached_operators("m", counted, spec.evecs, spec.mass, 2 * f)
    assert len(fmap_module._OPERATORS) == 1  # least recently used dropped past the budget
    fmap_module.clear_operator_cache()
    # a remembering digest hashes each array object once and keys as _digest does
    hashed = []
    monkeypatch.setattr(fmap_module, "_digest",
                        lambda a, real=fmap_module._digest: hashed.append(id(a)) or real(a))
    digest = fmap_module.memo_digest()
    keys = [digest(a) for a in (spec.evecs, f, spec.evecs, f, f.copy())]
    assert hashed == [id(spec.evecs), id(f), hashed[-1]] and keys[0] == keys[2]
    assert keys[1] == keys[3] == keys[4] and keys[0] != keys[1]
    fmap_module.cached_operators("m", counted, spec.evecs, spec.mass, f, digest=digest)
    assert len(calls) == 5 and len(fmap_module._OPERATORS) == 1  # cleared above: computed
    fmap_module.clear_operator_cache()
