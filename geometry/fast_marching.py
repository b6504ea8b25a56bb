"""Fast marching on triangle meshes, many sources at a time: the kernel behind ``method="fmm"``.

The scheme is geometry-central's ``FMMDistance`` (the one potpourri3d's
``MeshFastMarchingDistanceSolver`` runs; Kimmel & Sethian 1998 for acute triangles and
Sharp's rule for obtuse ones), written again here as array code so that a whole block of
sources runs in one compiled call:

* a vertex is accepted in order of distance; its neighbours not yet accepted get the
  edge update ``d(v) + |v w|``;
* for a neighbour ``w`` already accepted, the third vertex ``c`` of each triangle on the
  edge ``(v, w)`` gets the triangle update :func:`eikonal_update` from ``d(v)`` and
  ``d(w)``, when it is not yet accepted.

The distances it returns equal potpourri3d's to rounding (``tests/geometry/
test_fast_marching.py`` checks 1e-12 relative on several meshes). What differs is the
bookkeeping: an indexed binary heap with decrease-key (each vertex at most once in the
heap) instead of a heap of stale entries, and the per-triangle constants (``cos theta``,
the quadratic's leading term, the obtuse triangle's altitude) computed once per mesh
rather than once per update. On a 5,000-vertex FAUST_r mesh, one thread, that is about
0.25x potpourri3d's time per source (``tests/benchmarks/test_bench_geometry.py -k
fmm_kernel``).

Example
-------
>>> tables = FastMarchingTables.from_mesh(V, F)               # doctest: +SKIP
>>> D = tables.distances(np.array([0, 7]))                    # doctest: +SKIP
>>> D.shape                                                   # doctest: +SKIP
(2, V.shape[0])
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

# Columns of ``FastMarchingTables.constants``, one row per (vertex, neighbour, third
# vertex) triple of a face: the edge length ``|v w|``, then the triangle's constants.
_EDGE, _A, _B, _ACUTE, _COS, _SIN2, _QUAD_A, _ALTITUDE, _LOW, _HIGH = range(10)


@dataclass(frozen=True)
class FastMarchingTables:
    """A mesh's fast-marching tables (built once; reused for every source).

    Each face ``(p, q, r)`` gives six rows, one for each ordered pair of its vertices
    ``(v, w)``, with ``c`` the third vertex: ``a = |v c|``, ``b = |w c|`` and ``theta``
    the face's angle at ``c``.

    Attributes
    ----------
    offsets : (n_vertices + 1,) int32
        Rows ``offsets[v]:offsets[v + 1]`` are those of vertex ``v``.
    vertices : (6 n_faces, 2) int32
        ``(w, c)`` of each row.
    constants : (6 n_faces, 10) float64
        Edge length and triangle constants of each row (columns as ``_EDGE`` ...).
    """

    offsets: np.ndarray
    vertices: np.ndarray
    constants: np.ndarray

    @property
    def n_vertices(self) -> int:
        return self.offsets.shape[0] - 1

    @classmethod
    def from_mesh(cls, vertices: np.ndarray, faces: np.ndarray) -> FastMarchingTables:
        """Tables of a mesh.

        Parameters
        ----------
        vertices : (n_vertices, 3) float
        faces : (n_faces, 3) int
            Every vertex index in ``[0, n_vertices)``. Vertices in no face are never
            reached (their distance is ``inf``).
        """
        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces, dtype=np.int64)
        n = V.shape[0]
        p, q, r = F[:, 0], F[:, 1], F[:, 2]
        v = np.concatenate([p, p, q, q, r, r])
        w = np.concatenate([q, r, p, r, p, q])
        c = np.concatenate([r, q, r, p, q, p])
        order = np.argsort(v, kind="stable")
        v, w, c = v[order], w[order], c[order]
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.add.at(offsets, v + 1, 1)
        offsets = np.cumsum(offsets)

        edge = _norm(V[v] - V[w])
        a = _norm(V[v] - V[c])
        b = _norm(V[w] - V[c])
        with np.errstate(divide="ignore", invalid="ignore"):
            # The angle at c from the unit vectors towards v and w, as geometry-central
            # computes the corner angles of an embedded mesh. Not the law of cosines: a
            # right angle must fall on the same side of pi / 2 as there, for the two
            # branches of the update differ by up to 15 % on a grid of right triangles.
            to_v = (V[v] - V[c]) * (1.0 / a)[:, None]
            to_w = (V[w] - V[c]) * (1.0 / b)[:, None]
            dot = to_v[:, 0] * to_w[:, 0] + to_v[:, 1] * to_w[:, 1] + to_v[:, 2] * to_w[:, 2]
            theta = np.arccos(np.clip(dot, -1.0, 1.0))
            cos = np.cos(theta)
            acute = theta <= math.pi / 2
            # A degenerate triangle (a zero side) gives no angle: its third vertex then
            # gets only the two edge paths, min(d(w) + b, d(v) + a).
            degenerate = ~np.isfinite(theta)
            quad_a = a * a + b * b - 2 * a * b * cos
            altitude = np.where(acute | degenerate, np.inf,
                                (0.5 * np.sin(theta) * a * b) * 2 / np.sqrt(quad_a))
            high = np.where(acute, a / np.where(acute, cos, 1.0), 0.0)
        acute &= ~degenerate
        constants = np.stack([edge, a, b, acute.astype(np.float64), cos, 1.0 - cos * cos,
                              quad_a, altitude, a * cos, high], axis=1)
        return cls(offsets.astype(np.int32), np.stack([w, c], axis=1).astype(np.int32),
                   np.ascontiguousarray(constants))

    def distances(self, sources: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Fast-marching distances from each source to every vertex.

        Parameters
        ----------
        sources : (n_sources,) int
            Vertex indices in ``[0, n_vertices)``.
        out : (n_sources, n_vertices) float32 or float64 array, optional
            Written in place and returned.

        Returns
        -------
        (n_sources, n_vertices) float64 (or ``out``'s dtype)
            ``inf`` where a vertex cannot be reached.
        """
        src = np.ascontiguousarray(sources, dtype=np.int32)
        if out is None:
            out = np.empty((src.size, self.n_vertices), dtype=np.float64)
        _march(self.offsets, self.vertices, self.constants, src, out)
        return out


def _norm(x: np.ndarray) -> np.ndarray:
    """Row lengths of ``(n, 3)`` vectors, summed x, y, z in that order."""
    return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1] + x[:, 2] * x[:, 2])


@numba.njit(cache=True, inline="always", error_model="numpy")
def eikonal_update(a: float, b: float, acute: bool, cos: float, sin2: float, quad_a: float,
                   altitude: float, low: float, high: float, d_w: float, d_v: float) -> float:
    """The triangle update of the third vertex ``c`` from ``d(w)`` and ``d(v)``.

    Acute angle at ``c``: the planar wave through ``v`` and ``w`` (the larger root ``t``
    of its quadratic) when it reaches ``c`` from inside the triangle, else the shorter
    edge path. Obtuse: the shorter of the edge paths and ``max(d(v), d(w))`` plus the
    triangle's altitude over ``v w`` (a bound, as in geometry-central).
    """
    if acute:
        u = d_v - d_w
        quad_b = 2 * b * u * (low - b)
        quad_c = b * b * (u * u - a * a * sin2)
        t = (-quad_b + math.sqrt(quad_b * quad_b - 4 * quad_a * quad_c)) / (2 * quad_a)
        y = b * (t - u) / t
        if u < t and low < y and y < high:
            return d_w + t
        return min(b + d_w, a + d_v)
    return min(b + d_w, a + d_v, max(d_w, d_v) + altitude)


@numba.njit(cache=True)
def _sift_down(keys, heap, slot, size, key, item):  # pragma: no cover - compiled
    """Put ``item`` with ``key`` at the root of the heap of ``size`` entries and sift it
    down: each smaller child moves up a level (the vertex's ``slot`` kept)."""
    i = 0
    child = 1
    while child < size:
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        keys[i], heap[i] = keys[child], heap[child]
        slot[heap[i]] = i
        i, child = child, 2 * child + 1
    keys[i], heap[i] = key, item
    slot[item] = i


@numba.njit(cache=True)
def _sift_up(keys, heap, slot, j, key, item):  # pragma: no cover - compiled
    """Put ``item`` with ``key`` at place ``j`` (a new last entry, or its own place after
    its key decreased) and sift it up: each larger parent moves down a level."""
    while j > 0:
        parent = (j - 1) >> 1
        if keys[parent] <= key:
            break
        keys[j], heap[j] = keys[parent], heap[parent]
        slot[heap[j]] = j
        j = parent
    keys[j], heap[j] = key, item
    slot[item] = j


@numba.njit(cache=True, error_model="numpy")
def _march(offsets, vertices, constants, sources, out):  # pragma: no cover - compiled
    """Fill ``out[row]`` with the distances from ``sources[row]`` (compiled on first use,
    cached on disk by numba)."""
    n = offsets.shape[0] - 1
    keys = np.empty(n, np.float64)
    heap = np.empty(n, np.int32)
    slot = np.empty(n, np.int32)  # each vertex's place in the heap, -1 when not in it
    dist = np.empty(n, np.float64)
    done = np.empty(n, np.bool_)
    for row in range(sources.shape[0]):
        s = sources[row]
        dist[:] = np.inf
        done[:] = False
        slot[:] = -1
        keys[0] = 0.0
        heap[0] = s
        slot[s] = 0
        dist[s] = 0.0
        size = 1
        while size > 0:
            d = keys[0]
            v = heap[0]
            slot[v] = -1
            size -= 1
            if size > 0:  # the last entry to the root, sifted down
                _sift_down(keys, heap, slot, size, keys[size], heap[size])
            dist[v] = d
            done[v] = True
            for e in range(offsets[v], offsets[v + 1]):
                w = vertices[e, 0]
                if not done[w] and w != s:
                    new = d + constants[e, _EDGE]
                    target = w
                else:
                    target = vertices[e, 1]
                    if done[target] or target == s:
                        continue
                    k = constants[e]
                    new = eikonal_update(k[_A], k[_B], k[_ACUTE] != 0.0, k[_COS], k[_SIN2],
                                         k[_QUAD_A], k[_ALTITUDE], k[_LOW], k[_HIGH], dist[w], d)
                if new < dist[target]:
                    dist[target] = new
                    j = slot[target]
                    if j < 0:  # a new entry at the end, else a decreased key in place
                        j = size
                        size += 1
                    _sift_up(keys, heap, slot, j, new, target)
        for i in range(n):
            out[row, i] = dist[i]
