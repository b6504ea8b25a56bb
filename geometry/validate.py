"""Checking a mesh before anything expensive is computed on it.

:func:`validate_mesh` counts the usual defects and returns a :class:`MeshReport`.

Always errors (:class:`MeshValidationError`), whatever ``strict`` says:

* an empty mesh (no vertices or no faces);
* face indices that are negative or not smaller than ``n_vertices``;
* NaN or infinite coordinates.

Errors only under ``strict=True`` (the default):

* unreferenced vertices. Every vertex must belong to a face: an isolated vertex has no
  stiffness, so it adds a spurious zero eigenvalue (and a meaningless eigenvector entry)
  to the Laplace-Beltrami spectrum, and a descriptor at that vertex means nothing.
  Pass ``strict=False`` to accept them (the cotangent Laplacian gives them a tiny mass).

Warnings only (listed in :attr:`MeshReport.warnings` and logged), because the
per-face cotangent Laplacian copes with them and real benchmark meshes have them:

* duplicate vertices (identical coordinates);
* degenerate faces (zero area, including faces that repeat a vertex index);
* non-manifold edges (an edge shared by more than two faces; a few FAUST_r meshes have some);
* non-manifold vertices (a "bowtie": the faces around a vertex form more than one fan,
  i.e. they are not all connected through edges at that vertex);
* several connected components;
* boundary loops (open surfaces, e.g. the original TOSCA meshes have holes).

Definitions
-----------
* A face is degenerate when ``2 * area <= 1e-12 * (longest edge)**2`` (its height is
  below ``1e-12`` of its longest edge), or it repeats a vertex index.
* Edge counts (non-manifold, boundary) ignore faces that repeat a vertex index.
* Connected components are those of the vertex graph of the faces, counting only
  vertices that some face uses.
* ``n_boundary_loops`` is the cycle count (``edges - vertices + components``) of the
  graph of boundary edges (edges in exactly one face): one per simple hole, and two for
  a figure-eight of holes meeting at a vertex.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

DEGENERATE_TOLERANCE = 1e-12


class MeshValidationError(ValueError):
    """A mesh is unusable. The message names the file (or shape) and the problem."""


@dataclass
class MeshReport:
    """What :func:`validate_mesh` found.

    Attributes
    ----------
    n_vertices, n_faces : int
        Sizes of the mesh.
    n_components : int
        Connected components (over the vertices that faces use).
    n_boundary_loops : int
        Independent cycles of boundary edges; 0 for a closed surface.
    n_nonmanifold_edges : int
        Edges shared by more than two faces.
    n_nonmanifold_vertices : int
        Vertices whose incident faces form more than one fan (bowties).
    n_degenerate_faces : int
        Faces of (numerically) zero area.
    n_duplicate_vertices : int
        Vertices whose coordinates equal those of an earlier vertex.
    n_unreferenced_vertices : int
        Vertices no face uses.
    warnings : list of str
        One human-readable line per tolerated problem.
    """

    n_vertices: int
    n_faces: int
    n_components: int = 0
    n_boundary_loops: int = 0
    n_nonmanifold_edges: int = 0
    n_nonmanifold_vertices: int = 0
    n_degenerate_faces: int = 0
    n_duplicate_vertices: int = 0
    n_unreferenced_vertices: int = 0
    warnings: list[str] = field(default_factory=list)

    @property
    def is_closed(self) -> bool:
        return self.n_boundary_loops == 0

    @property
    def is_clean(self) -> bool:
        """True when nothing at all was found to warn about."""
        return not self.warnings


def validate_mesh(shape: Shape, *, source: str | None = None, strict: bool = True) -> MeshReport:
    """Check ``shape`` for defects; raise on fatal ones, report the rest.

    Parameters
    ----------
    shape : Shape
        The mesh to check.
    source : str, optional
        What to call the mesh in messages (a file path); defaults to ``shape.source``,
        then ``shape.name``.
    strict : bool
        Also treat unreferenced vertices as errors (see the module docstring).

    Returns
    -------
    MeshReport
        Counts of every defect, and a warning line for each tolerated one.

    Raises
    ------
    MeshValidationError
        For an empty mesh, out-of-range or negative face indices, NaN/inf coordinates, and
        (``strict=True``) unreferenced vertices.
    """
    where = source or shape.source or shape.name or "<unnamed shape>"
    v, f = shape.vertices, shape.faces
    n, m = shape.n_vertices, shape.n_faces

    def fail(problem: str) -> MeshValidationError:
        return MeshValidationError(f"{where}: {problem}")

    # -- always fatal ------------------------------------------------------------------
    if n == 0 or m == 0:
        raise fail(f"empty mesh ({n} vertices, {m} faces)")
    bad_index = (f < 0) | (f >= n)
    if bad_index.any():
        rows = np.flatnonzero(bad_index.any(axis=1))
        raise fail(f"face indices out of range: face {rows[0]} is {f[rows[0]].tolist()} but "
                   f"indices must lie in 0..{n - 1} ({rows.size} bad faces)")
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        rows = np.flatnonzero(~finite)
        raise fail(f"non-finite (NaN or inf) coordinates at {rows.size} vertices, the first "
                   f"is vertex {rows[0]}: {v[rows[0]].tolist()}")

    report = MeshReport(n_vertices=n, n_faces=m)

    # -- vertices ----------------------------------------------------------------------
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    report.n_unreferenced_vertices = int(n - used.sum())
    report.n_duplicate_vertices = _count_duplicate_rows(v)

    if strict and report.n_unreferenced_vertices:
        first = int(np.flatnonzero(~used)[0])
        raise fail(f"{report.n_unreferenced_vertices} unreferenced vertices (in no face), the "
                   f"first is vertex {first}; pass strict=False to accept them")

    # -- faces -------------------------------------------------------------------------
    e01 = v[f[:, 1]] - v[f[:, 0]]
    e12 = v[f[:, 2]] - v[f[:, 1]]
    e20 = v[f[:, 0]] - v[f[:, 2]]
    twice_area = np.linalg.norm(np.cross(e01, -e20), axis=1)
    longest_sq = np.max([np.einsum("ij,ij->i", e, e) for e in (e01, e12, e20)], axis=0)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    degenerate = repeated | (twice_area <= DEGENERATE_TOLERANCE * longest_sq)
    report.n_degenerate_faces = int(degenerate.sum())

    # -- edges -------------------------------------------------------------------------
    proper = f[~repeated]  # a face that repeats a vertex has no edges of its own
    edges = np.concatenate([proper[:, [0, 1]], proper[:, [1, 2]], proper[:, [2, 0]]], axis=0)
    edges.sort(axis=1)
    keys, counts = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)
    unique_edges = np.column_stack([keys // n, keys % n])
    report.n_nonmanifold_edges = int((counts > 2).sum())
    report.n_nonmanifold_vertices = _count_nonmanifold_vertices(proper, n)
    report.n_components = _count_components(unique_edges, used)
    report.n_boundary_loops = _count_cycles(unique_edges[counts == 1])

    # -- tolerated problems ------------------------------------------------------------
    notes = []
    if report.n_unreferenced_vertices:
        notes.append(f"{report.n_unreferenced_vertices} unreferenced vertices")
    if report.n_duplicate_vertices:
        notes.append(f"{report.n_duplicate_vertices} duplicate vertices (identical "
                     f"coordinates)")
    if report.n_degenerate_faces:
        notes.append(f"{report.n_degenerate_faces} degenerate (zero-area) faces")
    if report.n_nonmanifold_edges:
        notes.append(f"{report.n_nonmanifold_edges} non-manifold edges (in more than two "
                     f"faces)")
    if report.n_nonmanifold_vertices:
        notes.append(f"{report.n_nonmanifold_vertices} non-manifold vertices (faces around "
                     f"them form several fans, e.g. a bowtie)")
    if report.n_components > 1:
        notes.append(f"{report.n_components} connected components")
    if report.n_boundary_loops:
        notes.append(f"{report.n_boundary_loops} boundary loops (open surface)")
    report.warnings = [f"{where}: {note}" for note in notes]
    for line in report.warnings:
        logger.info(line)
    return report


def _count_duplicate_rows(vertices: np.ndarray) -> int:
    """How many rows equal an earlier row (sort lexicographically, compare neighbours)."""
    order = np.lexsort(vertices.T[::-1])
    ordered = vertices[order]
    return int((ordered[1:] == ordered[:-1]).all(axis=1).sum())


def _count_nonmanifold_vertices(faces: np.ndarray, n: int) -> int:
    """Vertices whose incident faces split into several fans.

    Each (face, corner) is a node; two corners of one vertex are joined when their faces
    share an edge through that vertex. A vertex is manifold when its corners form one
    connected group.
    """
    m = len(faces)
    if m == 0:
        return 0
    corner = np.arange(3 * m).reshape(m, 3)  # node id of (face, corner)
    uses = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = faces[:, i], faces[:, j]
        key = np.minimum(a, b) * n + np.maximum(a, b)
        low_is_a = a < b
        uses.append(np.column_stack([key, np.where(low_is_a, corner[:, i], corner[:, j]),
                                      np.where(low_is_a, corner[:, j], corner[:, i])]))
    table = np.concatenate(uses)  # per edge use: key, node of its lower vertex, of its upper
    table = table[np.argsort(table[:, 0], kind="stable")]
    same = table[1:, 0] == table[:-1, 0]  # consecutive uses of one edge: join their corners
    rows = np.concatenate([table[:-1][same, 1], table[:-1][same, 2]])
    cols = np.concatenate([table[1:][same, 1], table[1:][same, 2]])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m))
    _, labels = connected_components(graph, directed=False)
    vertex = faces.ravel()  # vertex of each node (node id = 3 * face + corner)
    fans = np.unique(vertex.astype(np.int64) * (3 * m) + labels) // (3 * m)
    return int((np.bincount(fans, minlength=n) > 1).sum())


def _count_components(edges: np.ndarray, used: np.ndarray) -> int:
    """Connected components of the edge graph over the vertices faces use."""
    n = used.shape[0]
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    n_all, _ = connected_components(graph, directed=False)
    return int(n_all - (~used).sum())  # each unused vertex is a component of its own


def _count_cycles(edges: np.ndarray) -> int:
    """Independent cycles (``E - V + C``) of the graph made of ``edges``."""
    if len(edges) == 0:
        return 0
    nodes, inverse = np.unique(edges, return_inverse=True)
    inverse = inverse.reshape(edges.shape)
    k = nodes.size
    graph = sp.coo_matrix((np.ones(len(edges)), (inverse[:, 0], inverse[:, 1])), shape=(k, k))
    n_components, _ = connected_components(graph, directed=False)
    return int(len(edges) - k + n_components)
