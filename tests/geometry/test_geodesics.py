"""Geodesic solvers against analytic distances (sphere, flat and bent strip) and each other."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.geometry.geodesics import (
    FMM_SOLVER_NAME,
    GEODESIC_METHODS,
    GeodesicSolver,
    all_pairs,
    geodesic_diameter,
)
from shapebench.geometry.primitives import bend_strip_onto_cylinder, grid_strip, icosphere
from shapebench.geometry.shape import Shape


@pytest.fixture(scope="module")
def sphere() -> Shape:
    s = icosphere(4)  # 2,562 vertices on the unit sphere
    assert s.n_vertices >= 2500
    return s


@pytest.fixture(scope="module")
def sphere_truth(sphere):
    """Sources, great-circle distances from them, and a mask away from the sources."""
    sources = np.arange(0, sphere.n_vertices, 128)  # 21 sources spread over the sphere
    V = sphere.vertices
    truth = np.arccos(np.clip(V[sources] @ V.T, -1.0, 1.0))
    # Relative error is meaningless right at a source: skip the first two rings.
    far = truth > 2.0 * sphere.mean_edge_length()
    return sources, truth, far


def _needs_exact(method: str = "exact") -> None:
    if method == "exact":
        pytest.importorskip("pygeodesic", reason="method='exact' needs pygeodesic (extra 'exact')")


def _mean_relative_error(d, truth, mask):
    return float(np.mean(np.abs(d[mask] - truth[mask]) / truth[mask]))


def test_result_contract(sphere):
    solver = GeodesicSolver(sphere, "fmm")
    result = solver.distances([3, 17, 3])
    assert result.distances.shape == (3, sphere.n_vertices)
    assert result.distances.dtype == np.float32
    assert result.sources.dtype == np.int64
    np.testing.assert_array_equal(result.sources, [3, 17, 3])
    assert result.solver == FMM_SOLVER_NAME
    np.testing.assert_array_equal(result.distances[[0, 1], [3, 17]], 0.0)
    np.testing.assert_array_equal(result.distances[0], result.distances[2])
    single = solver.distances(17)
    np.testing.assert_array_equal(single.distances[0], result.distances[1])


@pytest.mark.parametrize("method", GEODESIC_METHODS)
def test_solver_names(method):
    _needs_exact(method)
    solver = GeodesicSolver(icosphere(1), method)
    assert solver.solver_name.split(":")[0] == method
    assert solver.distances([0]).solver == solver.solver_name


def test_bad_arguments(sphere):
    with pytest.raises(ValueError, match="unknown geodesic method"):
        GeodesicSolver(sphere, "magic")
    solver = GeodesicSolver(sphere, "dijkstra")
    with pytest.raises(ValueError, match="source indices"):
        solver.distances([sphere.n_vertices])
    with pytest.raises(ValueError, match="source indices"):
        solver.distances([-1])
    with pytest.raises(ValueError, match="1-D array of vertex indices"):
        solver.distances([0.5])


def test_fmm_on_unit_sphere(sphere, sphere_truth):
    sources, truth, far = sphere_truth
    d = GeodesicSolver(sphere, "fmm").distances(sources).distances
    assert _mean_relative_error(d, truth, far) < 0.02


def test_heat_on_unit_sphere(sphere, sphere_truth):
    sources, truth, far = sphere_truth
    d = GeodesicSolver(sphere, "heat").distances(sources).distances
    assert _mean_relative_error(d, truth, far) < 0.05


def test_dijkstra_overestimates_on_unit_sphere(sphere, sphere_truth, record_property):
    sources, truth, far = sphere_truth
    d = GeodesicSolver(sphere, "dijkstra").distances(sources).distances
    ratio = float(np.mean(d[far] / truth[far]))
    error = _mean_relative_error(d, truth, far)
    record_property("dijkstra_mean_ratio", ratio)
    record_property("dijkstra_mean_relative_error", error)
    assert ratio > 1.0
    # Edge paths can never be shorter than the polyhedral geodesic, which is at most
    # the great-circle distance (the mesh is inscribed): each ratio is above ~1.
    assert (d[far] / truth[far]).min() > 0.99


def test_exact_agrees_with_fmm(sphere, sphere_truth):
    _needs_exact()
    sources, truth, far = sphere_truth
    sources, truth, far = sources[:4], truth[:4], far[:4]
    exact = GeodesicSolver(sphere, "exact").distances(sources).distances
    fmm = GeodesicSolver(sphere, "fmm").distances(sources).distances
    assert _mean_relative_error(fmm, exact, far) < 0.02
    # The exact polyhedral distance is close to the great circle (mesh is inscribed).
    assert _mean_relative_error(exact, truth, far) < 0.005


def test_exact_is_euclidean_on_a_flat_strip():
    _needs_exact()
    strip = grid_strip(nx=30, ny=10, jitter=0.2)
    sources = [0, 77, 299]
    exact = GeodesicSolver(strip, "exact").distances(sources).distances
    V = strip.vertices
    euclid = np.linalg.norm(V[sources][:, None] - V[None], axis=2)
    np.testing.assert_allclose(exact, euclid, atol=1e-5)


def test_bent_strip_keeps_geodesics():
    flat = grid_strip()
    bent = bend_strip_onto_cylinder(flat, radius=1.0)
    # Bending really moved the points: 3-D distances shrink a lot.
    assert np.linalg.norm(bent.vertices[0] - bent.vertices[-1]) < 0.6 * np.linalg.norm(
        flat.vertices[0] - flat.vertices[-1])
    sources = np.arange(0, flat.n_vertices, 97)
    V = flat.vertices
    euclid = np.linalg.norm(V[sources][:, None] - V[None], axis=2)  # the strip is convex
    mask = euclid > 2.0 * flat.mean_edge_length()
    for method, tol in (("fmm", 0.02), ("heat", 0.05)):
        d_flat = GeodesicSolver(flat, method).distances(sources).distances
        d_bent = GeodesicSolver(bent, method).distances(sources).distances
        assert _mean_relative_error(d_bent, d_flat, mask) < 0.02, method
        assert _mean_relative_error(d_flat, euclid, mask) < tol, method


def test_unreachable_vertices_are_infinite():
    a, b = icosphere(1), icosphere(1)
    V = np.concatenate([a.vertices, b.vertices + 5.0, [[9.0, 9.0, 9.0]]])
    F = np.concatenate([a.faces, b.faces + a.n_vertices])
    two = Shape(V, F, name="two-spheres")
    n = a.n_vertices
    # "exact" is left out: pygeodesic itself fails now and then on a disconnected mesh
    # (an int32 overflow inside its MMP code), so the exact solver is for connected meshes.
    for method in [m for m in GEODESIC_METHODS if m != "exact"]:
        d = GeodesicSolver(two, method).distances([0, n]).distances
        assert np.isfinite(d[0, :n]).all() and np.isinf(d[0, n:]).all(), method
        assert np.isfinite(d[1, n:2 * n]).all() and np.isinf(d[1, :n]).all(), method
        assert np.isinf(d[:, -1]).all(), method


def test_fmm_rejects_non_manifold_mesh_clearly():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # edge 0-1 in three faces
    mesh = Shape(V, F, name="fin")
    with pytest.raises(ValueError, match="'fin'.*manifold.*heat"):
        GeodesicSolver(mesh, "fmm", fallback=None)
    d = GeodesicSolver(mesh, "dijkstra").distances([0]).distances
    np.testing.assert_allclose(d[0], [0, 1, 1, 1, 1])


def test_duplicate_vertices_keep_the_edge_graph_connected():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [1, 1, 0.0]])
    F = np.array([[0, 1, 2], [0, 3, 2], [1, 4, 2]])  # vertex 3 duplicates vertex 0
    mesh = Shape(V, F, name="dup")
    d = GeodesicSolver(mesh, "dijkstra").distances([0]).distances[0]
    assert np.isfinite(d).all()
    assert d[3] < 1e-6 and d[4] == pytest.approx(2.0)


def test_all_pairs_blocks_and_symmetry():
    mesh = icosphere(2)
    solver = GeodesicSolver(mesh, "fmm")
    rows = solver.distances(np.arange(mesh.n_vertices)).distances
    raw = all_pairs(mesh, "fmm", block_size=50, cache=False, symmetrize=False, progress=False)
    np.testing.assert_array_equal(raw, rows)
    D = all_pairs(mesh, "fmm", block_size=37, cache=False, progress=False)
    assert D.dtype == np.float32 and D.shape == (mesh.n_vertices,) * 2
    np.testing.assert_array_equal(D, D.T)
    np.testing.assert_array_equal(np.diag(D), 0.0)
    np.testing.assert_allclose(D, 0.5 * (rows + rows.T), rtol=1e-6)
    D1 = all_pairs(mesh, "fmm", block_size=1000, cache=False, progress=False)
    np.testing.assert_allclose(D, D1, rtol=1e-6)


def test_all_pairs_memmap_output(tmp_path):
    mesh = icosphere(2)
    path = tmp_path / "geodesics.npy"
    D = all_pairs(mesh, "dijkstra", block_size=40, out=path, progress=False)
    assert isinstance(D, np.memmap)
    loaded = np.load(path, mmap_mode="r")
    assert loaded.shape == (mesh.n_vertices, mesh.n_vertices) and loaded.dtype == np.float32
    ref = all_pairs(mesh, "dijkstra", cache=False, progress=False)
    np.testing.assert_array_equal(loaded, ref)


def test_geodesic_diameter_estimate_vs_exact():
    sphere = icosphere(3)
    strip = bend_strip_onto_cylinder(grid_strip(nx=40, ny=10), radius=1.0)
    for mesh, truth in ((sphere, np.pi), (strip, np.hypot(2 * np.pi * 0.8, 1.0))):
        estimate = geodesic_diameter(mesh, "fmm")
        exact = geodesic_diameter(mesh, "fmm", exact=True, cache=False)
        assert estimate <= exact + 1e-6
        assert estimate >= 0.99 * exact
        assert exact == pytest.approx(truth, rel=0.02)


def _fin_mesh() -> Shape:
    """Two triangle strips plus a fin: edge 1-2 is shared by three faces."""
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0],
                  [1, 0.5, 1.0]])
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2], [1, 2, 6]])
    return Shape(V, F, name="finned")


def test_fmm_falls_back_to_heat_on_a_non_manifold_mesh(caplog):
    mesh = _fin_mesh()
    with caplog.at_level("WARNING", logger="shapebench.geometry.geodesics"):
        solver = GeodesicSolver(mesh, "fmm")
    assert solver.requested_method == "fmm" and solver.method == "heat"
    assert "more than two faces" in solver.fallback_reason
    assert solver.solver_name.startswith("heat:") and "fallback from fmm" in solver.solver_name
    assert any("finned" in r.getMessage() and "heat" in r.getMessage() for r in caplog.records)
    result = solver.distances([0])
    assert result.solver == solver.solver_name
    heat = GeodesicSolver(mesh, "heat").distances([0]).distances
    np.testing.assert_allclose(result.distances, heat)
    # the geodesic along the plane from vertex 0 to vertex 4 is 2 (heat: within a few %)
    assert result.distances[0, 4] == pytest.approx(2.0, rel=0.1)


def test_fmm_fallback_to_dijkstra_and_manifold_meshes_keep_fmm():
    solver = GeodesicSolver(_fin_mesh(), "fmm", fallback="dijkstra")
    assert solver.method == "dijkstra"
    np.testing.assert_allclose(solver.distances([0]).distances[0, [1, 4]], [1.0, 2.0])
    sphere = GeodesicSolver(icosphere(1), "fmm")
    assert sphere.method == "fmm" and sphere.fallback_reason is None
    with pytest.raises(ValueError, match="fallback"):
        GeodesicSolver(icosphere(1), "fmm", fallback="exact")
