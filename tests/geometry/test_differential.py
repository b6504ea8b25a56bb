"""Face gradients, orientation and the gradient-cross pseudo-scalar (analytic cases)."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.geometry.differential import (
    face_gradient_vectors,
    gradient_cross,
    orientation_sign,
)
from shapebench.geometry.primitives import grid_strip, icosphere


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def test_face_gradients_are_exact_for_linear_functions():
    mesh = icosphere(2)
    c, area = face_gradient_vectors(mesh.vertices, mesh.faces)
    a = np.array([0.3, -1.2, 2.0])
    grad = np.einsum("fic,fi->fc", c, (mesh.vertices @ a)[mesh.faces])
    p = mesh.vertices[mesh.faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tangential = a - np.sum(normal * a, axis=1, keepdims=True) * normal  # a projected on each face
    np.testing.assert_allclose(grad, tangential, atol=1e-10)
    assert area.sum() == pytest.approx(4 * np.pi, rel=0.02)


def test_flat_grid_x_cross_y_is_the_area():
    strip = grid_strip(12, 6)
    v, f = strip.vertices, strip.faces
    p = v[f]
    up = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2]
    assert np.all(up > 0) or np.all(up < 0)
    sign = 1.0 if up[0] > 0 else -1.0  # the grid's own winding: normal +z or -z
    _, area = face_gradient_vectors(v, f)
    fields = np.stack([v[:, 0], v[:, 1]], axis=1)
    value = gradient_cross(v, f, fields, [(0, 1), (1, 0)], outward=False)
    np.testing.assert_allclose(value[:, 0], sign * area.sum(), rtol=1e-10)
    np.testing.assert_allclose(value[:, 1], -sign * area.sum(), rtol=1e-10)


def test_orientation_sign_of_a_closed_mesh():
    mesh = icosphere(2)
    assert orientation_sign(mesh.vertices, mesh.faces) == 1.0
    assert orientation_sign(mesh.vertices, mesh.faces[:, ::-1]) == -1.0


@pytest.fixture(scope="module")
def sphere_fields():
    mesh = icosphere(3)
    v = mesh.vertices
    # three smooth functions that are not symmetric under x -> -x
    fields = np.stack([np.sin(2 * v[:, 0] + v[:, 1]), v[:, 1] * v[:, 2] + v[:, 0],
                       np.exp(v[:, 2] - 0.5 * v[:, 0])], axis=1)
    return mesh, fields, [(0, 1), (0, 2), (1, 2)]


def test_gradient_cross_flips_sign_under_a_reflection(sphere_fields):
    mesh, fields, pairs = sphere_fields
    base = gradient_cross(mesh.vertices, mesh.faces, fields, pairs)
    mirrored = mesh.vertices * np.array([-1.0, 1.0, 1.0])  # vertex i -> its mirror image
    flipped = gradient_cross(mirrored, mesh.faces, fields, pairs)
    np.testing.assert_allclose(flipped, -base, atol=1e-9 * np.abs(base).max())
    assert np.abs(base).max() > 0


def test_gradient_cross_ignores_winding_rotation_and_scale(sphere_fields):
    mesh, fields, pairs = sphere_fields
    base = gradient_cross(mesh.vertices, mesh.faces, fields, pairs)
    tol = 1e-9 * np.abs(base).max()
    np.testing.assert_allclose(gradient_cross(mesh.vertices, mesh.faces[:, ::-1], fields, pairs),
                               base, atol=tol)
    moved = 3.0 * mesh.vertices @ _rotation(1).T + np.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(gradient_cross(moved, mesh.faces, fields, pairs), base, atol=tol)
    # without outward orientation the reversed winding flips the sign
    np.testing.assert_allclose(
        gradient_cross(mesh.vertices, mesh.faces[:, ::-1], fields, pairs, outward=False),
        -base, atol=tol)


def test_gradient_cross_refuses_misshaped_functions(sphere_fields):
    mesh, fields, pairs = sphere_fields
    with pytest.raises(ValueError, match="n_vertices"):
        gradient_cross(mesh.vertices, mesh.faces, fields[:-1], pairs)
