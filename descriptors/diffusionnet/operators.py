"""Per-shape operators of DiffusionNet, on the project's geometry code (numpy/scipy, no torch).

* :func:`vertex_normals`: area-weighted face normals, normalised.
* :func:`tangent_frames`: an orthonormal ``(x, y, n)`` frame per vertex. The x axis is the
  projection of a fixed world axis (``e_x``, or ``e_y`` where the normal is within 25
  degrees of ``e_x``), so the frame does not depend on the vertex order. DiffusionNet's
  gradient features are invariant to a rotation of each frame about its normal, so any
  smooth-or-not choice gives the same output up to rounding.
* :func:`gradient_operator`: ``G (2 n, n)`` sparse, ``G @ f`` stacks the x and y
  components (in the vertex frames) of the gradient of a per-vertex function ``f``. It is
  the piecewise-linear (FEM) gradient of each face, ``grad f = sum_i f_i (N x e_i) /
  (2 A)`` with ``e_i`` the edge opposite corner ``i``, averaged over the faces around a
  vertex with area weights and projected on the vertex's tangent plane. It is exact for
  linear functions on a flat mesh (tested) and converges on curved ones. (Sharp et al.
  fit a least-squares gradient over the one-ring instead; both are first-order.)
* :func:`shape_operators`: all of the above plus the eigenpairs of
  :func:`shapebench.geometry.spectrum.compute_spectrum`, rescaled to unit surface area.

Unit area: DiffusionNet learns diffusion *times*, which only transfer between shapes of the
same scale. Instead of recomputing the eigenpairs of a rescaled copy, the cached spectrum of
the shape itself is rescaled: for ``V' = V / sqrt(A)``, ``lambda' = A lambda``,
``phi' = sqrt(A) phi``, ``M' = M / A`` and ``G' = sqrt(A) G``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from shapebench.geometry.cache import Cache
from shapebench.geometry.differential import face_gradient_vectors
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import compute_spectrum


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, ``(n, 3) float64`` of unit length.

    A vertex touched by no face (or only by degenerate ones) gets ``e_z``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # 2 A N
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, f[:, corner], face_n)
    length = np.linalg.norm(normals, axis=1)
    bad = length < 1e-30
    normals[bad] = (0.0, 0.0, 1.0)
    length[bad] = 1.0
    return normals / length[:, None]


def tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Orthonormal frames ``(n, 3, 3)``: ``frames[i] = (x_i, y_i, n_i)`` as rows."""
    n = np.asarray(normals, dtype=np.float64)
    ref = np.zeros_like(n)
    near_x = np.abs(n[:, 0]) > 0.9
    ref[~near_x, 0] = 1.0
    ref[near_x, 1] = 1.0
    x = ref - np.sum(ref * n, axis=1, keepdims=True) * n
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(n, x)
    return np.stack([x, y, n], axis=1)


def gradient_operator(vertices: np.ndarray, faces: np.ndarray,
                      frames: np.ndarray | None = None) -> sp.csr_matrix:
    """Sparse ``(2 n, n)`` tangent gradient: rows ``[0, n)`` x, ``[n, 2 n)`` y components.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (F, 3) int
    frames : (n, 3, 3), optional
        From :func:`tangent_frames` (computed when not given).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    n = v.shape[0]
    if frames is None:
        frames = tangent_frames(vertex_normals(v, f))
    c, area = face_gradient_vectors(v, f)
    weight = np.zeros(n)
    for corner in range(3):
        np.add.at(weight, f[:, corner], area)
    weight = np.maximum(weight, 1e-300)
    rows, cols, vals = [], [], []
    for a in range(3):  # the vertex whose gradient gets the contribution
        target = f[:, a]
        w = area / weight[target]
        for b in range(3):  # the vertex whose value contributes
            vec = c[:, b] * w[:, None]  # (F, 3)
            for axis in range(2):
                rows.append(target + axis * n)
                cols.append(f[:, b])
                vals.append(np.sum(vec * frames[target, axis], axis=1))
    G = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * n, n))
    return G.tocsr()


@dataclass(frozen=True)
class ShapeOperators:
    """What a DiffusionNet forward pass needs about one shape (unit-area units).

    Attributes
    ----------
    evals : (k,) float64
    evecs : (n, k) float64, M-orthonormal
    mass : (n,) float64, lumped, summing to 1
    gradient : (2 n, n) scipy.sparse.csr_matrix
    vertices : (n, 3) float64, centred (area-weighted) and scaled to unit area
    frames : (n, 3, 3) float64
    solver : str
        Eigensolver of the spectrum.
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray
    gradient: sp.csr_matrix
    vertices: np.ndarray
    frames: np.ndarray
    solver: str

    @property
    def n_vertices(self) -> int:
        return int(self.mass.shape[0])


def shape_operators(shape: Shape, k: int = 128, laplacian_kind: str = "cotan",
                    cache: Cache | str | None | bool = None) -> ShapeOperators:
    """Eigenpairs (cached, from :func:`compute_spectrum`), frames and gradient of ``shape``."""
    spectrum = compute_spectrum(shape, k=k, laplacian_kind=laplacian_kind, cache=cache)
    area = float(spectrum.mass.sum())
    if not area > 0:
        raise ValueError(f"shape {shape.name!r} has zero area; DiffusionNet needs a surface")
    v = np.asarray(shape.vertices, dtype=np.float64)
    center = (spectrum.mass[:, None] * v).sum(axis=0) / area
    v_unit = (v - center) / np.sqrt(area)
    frames = tangent_frames(vertex_normals(v_unit, shape.faces))
    grad = gradient_operator(v_unit, shape.faces, frames)
    return ShapeOperators(evals=spectrum.evals * area, evecs=spectrum.evecs * np.sqrt(area),
                          mass=spectrum.mass / area, gradient=grad, vertices=v_unit,
                          frames=frames, solver=spectrum.solver)
