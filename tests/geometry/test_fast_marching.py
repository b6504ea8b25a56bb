"""The fast-marching kernel against potpourri3d's (geometry-central's) fast marching."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.geometry.fast_marching import FastMarchingTables
from shapebench.geometry.geodesics import GeodesicSolver, edge_graph
from shapebench.geometry.primitives import bend_strip_onto_cylinder, grid_strip, icosphere
from shapebench.geometry.shape import Shape


def _potpourri3d(V, F, sources):
    import potpourri3d as pp3d

    solver = pp3d.MeshFastMarchingDistanceSolver(V, F)
    return np.stack([solver.compute_distance([[(int(s), [])]]) for s in sources])


def _jittered_sphere() -> Shape:
    """An icosphere with its vertices moved at random: many obtuse triangles."""
    s = icosphere(3)
    rng = np.random.default_rng(0)
    V = s.vertices + 0.35 * s.mean_edge_length() * rng.standard_normal(s.vertices.shape)
    return Shape(V, s.faces, name="jittered")


def _bent_strip() -> Shape:
    return bend_strip_onto_cylinder(grid_strip(40, 12), radius=0.7)


def _obtuse(triangles: np.ndarray, V: np.ndarray) -> int:
    P = V[triangles]
    e = [P[:, 1] - P[:, 0], P[:, 2] - P[:, 1], P[:, 0] - P[:, 2]]
    return int(sum((np.einsum("ij,ij->i", -e[i], e[(i + 1) % 3]) < 0).sum() for i in range(3)))


@pytest.mark.parametrize("make", [lambda: icosphere(3), _jittered_sphere, _bent_strip],
                         ids=["sphere", "jittered-sphere", "bent-strip-with-boundary"])
def test_equals_potpourri3d(make):
    shape = make()
    V, F = shape.vertices, shape.faces
    sources = np.arange(0, shape.n_vertices, 7)
    ours = FastMarchingTables.from_mesh(V, F).distances(sources)
    reference = _potpourri3d(V, F, sources)
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-14)
    if shape.name == "jittered":
        assert _obtuse(F, V) > 100  # both branches of the update are exercised


@pytest.mark.realdata
def test_equals_potpourri3d_on_a_faust_r_mesh(data_root):
    from shapebench.geometry.io import read_mesh

    path = data_root / "SGA18/FAUST/vtx_5k/tr_reg_000.off"
    if not path.exists():
        pytest.skip(f"{path} not found")
    shape = read_mesh(path)
    sources = np.arange(0, shape.n_vertices, 97)
    ours = FastMarchingTables.from_mesh(shape.vertices, shape.faces).distances(sources)
    np.testing.assert_allclose(ours, _potpourri3d(shape.vertices, shape.faces, sources),
                               rtol=1e-12, atol=1e-14)
    # and through the solver, in float32 blocks
    solver = GeodesicSolver(shape, "fmm")
    np.testing.assert_array_equal(solver.distances(sources).distances, ours.astype(np.float32))


def test_float32_output_is_the_float64_result_rounded():
    shape = _jittered_sphere()
    tables = FastMarchingTables.from_mesh(shape.vertices, shape.faces)
    sources = np.array([0, 5, 17])
    out = tables.distances(sources, out=np.empty((3, shape.n_vertices), dtype=np.float32))
    np.testing.assert_array_equal(out, tables.distances(sources).astype(np.float32))


def test_never_longer_than_the_edge_paths_and_zero_at_the_source():
    shape = _jittered_sphere()
    sources = np.arange(0, shape.n_vertices, 11)
    ours = FastMarchingTables.from_mesh(shape.vertices, shape.faces).distances(sources)
    import scipy.sparse.csgraph as csgraph

    edge_paths = csgraph.dijkstra(edge_graph(shape), directed=False, indices=sources)
    assert (ours <= edge_paths + 1e-12).all()
    assert (ours < edge_paths - 1e-6).mean() > 0.5  # and shorter than them, mostly
    np.testing.assert_array_equal(ours[np.arange(sources.size), sources], 0.0)


def test_face_orientation_does_not_matter():
    shape = icosphere(2)
    flipped = shape.faces.copy()
    flipped[::3] = flipped[::3, ::-1]  # inconsistently oriented: potpourri3d refuses it
    sources = np.arange(0, shape.n_vertices, 5)
    a = FastMarchingTables.from_mesh(shape.vertices, shape.faces).distances(sources)
    b = FastMarchingTables.from_mesh(shape.vertices, flipped).distances(sources)
    np.testing.assert_allclose(a, b, rtol=1e-14)


def test_a_degenerate_triangle_gives_finite_distances():
    # a unit square split into two triangles, plus a zero-area sliver on its bottom edge
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0, 0], [2, 0.5, 0]],
                 dtype=float)
    F = np.array([[0, 4, 2], [4, 1, 2], [0, 2, 3], [0, 1, 4], [1, 5, 2]])
    d = FastMarchingTables.from_mesh(V, F).distances(np.array([0, 5]))
    assert np.isfinite(d).all()
    edge_paths = np.array([[0, 1, np.sqrt(2), 1, 0.5, 1 + np.hypot(1, 0.5)]])
    assert (d[:1] <= edge_paths + 1e-12).all()
    assert d[0, 2] == pytest.approx(np.sqrt(2))  # across the square's diagonal


def test_unreached_vertices_are_infinite():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [6, 5, 5], [5, 6, 5]], dtype=float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    d = FastMarchingTables.from_mesh(V, F).distances(np.array([0]))
    np.testing.assert_allclose(d[0, :3], [0, 1, 1])
    assert np.isinf(d[0, 3:]).all()
