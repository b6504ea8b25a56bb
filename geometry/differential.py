"""First-order differential quantities of piecewise-linear functions on a triangle mesh.

* :func:`face_gradient_vectors`: per face the vectors ``c_fi`` with
  ``grad f = sum_i f_i c_fi`` (the FEM gradient, ``(N x e_i) / (2 A)``, ``e_i`` the edge
  opposite corner ``i``). DiffusionNet's gradient operator is built from it.
* :func:`orientation_sign`: ``+1`` when the faces are oriented outwards (positive signed
  volume), ``-1`` otherwise.
* :func:`gradient_cross`: for pairs of per-vertex functions ``(f, g)``, the pseudo-scalar
  ``N . (grad f x grad g)`` averaged to the vertices. It is intrinsic up to orientation
  (a rotation of ``grad f`` by 90 degrees in the tangent plane, dotted with ``grad g``)
  and changes sign under a reflection of the surface, which every function of intrinsic
  scalars (HKS, WKS and their statistics) cannot do: it tells a left hand from a right
  hand.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def face_gradient_vectors(vertices: np.ndarray, faces: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Per face and corner, the vector ``c_fi`` with ``grad f = sum_i f_i c_fi`` on face f.

    Returns
    -------
    c : (n_faces, 3, 3) float64
        ``c[f, i]`` for corner ``i``.
    area : (n_faces,) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]  # (F, 3 corners, 3)
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    safe = np.maximum(double_area, 1e-300)
    normal = cross / safe[:, None]
    c = np.empty_like(p)
    for i in range(3):
        edge = p[:, (i + 2) % 3] - p[:, (i + 1) % 3]  # opposite corner i, counter-clockwise
        c[:, i] = np.cross(normal, edge) / safe[:, None]
    c[double_area < 1e-300] = 0.0
    return c, 0.5 * double_area


def orientation_sign(vertices: np.ndarray, faces: np.ndarray) -> float:
    """``+1.0`` if the signed volume ``sum_f p0 . (p1 x p2) / 6`` is >= 0, else ``-1.0``.

    On a closed mesh a positive signed volume means outward-facing normals; on an open
    one it is the orientation that encloses more volume towards the origin side, which
    still agrees between meshes of one kind of surface placed alike.
    """
    p = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    volume = float(np.einsum("fi,fi->", p[:, 0], np.cross(p[:, 1], p[:, 2]))) / 6.0
    return 1.0 if volume >= 0.0 else -1.0


def gradient_cross(vertices: np.ndarray, faces: np.ndarray, functions: np.ndarray,
                   pairs: Sequence[tuple[int, int]], outward: bool = True) -> np.ndarray:
    """``N . (grad f_a x grad f_b) * area(S)`` per vertex, for each pair ``(a, b)``.

    Computed per face (the gradients of piecewise-linear functions are constant on a face)
    and averaged to the vertices with face-area weights. Multiplying by the total area
    makes it invariant to a uniform scaling of the mesh (each gradient scales as
    ``1 / length``).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (F, 3) int
    functions : (n, k) float
        Per-vertex functions ``f_0 .. f_{k-1}``.
    pairs : sequence of (a, b)
        Column pairs of ``functions``.
    outward : bool
        Orient the normals outwards first (:func:`orientation_sign`), so that the value
        does not depend on how a file happens to order its corners.

    Returns
    -------
    (n, len(pairs)) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    values = np.asarray(functions, dtype=np.float64)
    if values.ndim != 2 or values.shape[0] != v.shape[0]:
        raise ValueError(f"functions must be (n_vertices, k) = ({v.shape[0]}, k), "
                         f"got {values.shape}")
    c, area = face_gradient_vectors(v, f)
    p = v[f]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    if outward:
        normal *= orientation_sign(v, f)
    grads = np.einsum("fic,fik->fkc", c, values[f])  # (F, k, 3)
    weight = np.zeros(v.shape[0])
    for corner in range(3):
        np.add.at(weight, f[:, corner], area)
    weight = np.maximum(weight, 1e-300)
    total_area = float(area.sum())
    out = np.zeros((v.shape[0], len(pairs)))
    for j, (a, b) in enumerate(pairs):
        per_face = np.einsum("fc,fc->f", normal, np.cross(grads[:, a], grads[:, b]))
        per_face *= area * total_area
        for corner in range(3):
            out[:, j] += np.bincount(f[:, corner], per_face, minlength=v.shape[0])
        out[:, j] /= weight
    return out
