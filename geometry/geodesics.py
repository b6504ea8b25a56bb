"""Geodesic distances on triangle meshes: one solver object, four methods.

Methods (``method=``):

``"fmm"`` (default)
    Fast marching: geometry-central's scheme (the one potpourri3d's
    ``MeshFastMarchingDistanceSolver`` runs), compiled here for blocks of sources
    (:mod:`shapebench.geometry.fast_marching`; equal to potpourri3d's distances to
    rounding, about 0.25x its time). Needs every edge in at most two faces. On a mesh
    with an edge shared by more than two faces the solver falls back to ``fallback``
    (default ``"heat"``, whose robust intrinsic Laplacian handles non-manifold meshes)
    with a warning, and says so in ``solver_name`` (``"... [fallback from fmm]"``);
    with ``fallback=None`` it raises a clear error instead.
``"heat"``
    The heat method (Crane et al. 2013), via potpourri3d's
    ``MeshHeatMethodDistanceSolver``; its linear systems are factored once, when the
    solver is built, and reused for every source.
``"dijkstra"``
    Shortest paths along mesh edges (``scipy.sparse.csgraph.dijkstra``). Always an
    overestimate of the surface geodesic; useful as a baseline.
``"exact"``
    The exact polyhedral geodesic (Mitchell-Mount-Papadimitriou), via ``pygeodesic``.
    Slow: for small meshes and checks only.

Conventions shared by all methods: distances are ``float32``; a vertex that cannot be
reached from a source (another connected component, or a vertex in no face) is at
distance ``inf``, whatever the underlying library returns there.

Example
-------
>>> solver = GeodesicSolver(shape, method="fmm")                 # doctest: +SKIP
>>> result = solver.distances([0, 10])                           # doctest: +SKIP
>>> result.distances.shape                                       # doctest: +SKIP
(2, shape.n_vertices)
>>> D = all_pairs(shape, "fmm")                                  # doctest: +SKIP
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from shapebench.geometry.bars import bar as progress_bar
from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

GEODESIC_METHODS = ("fmm", "heat", "dijkstra", "exact")
GEODESIC_FALLBACKS = ("heat", "dijkstra")
GEODESICS_VERSION = 1
#: The fast-marching implementation's name in results and cache keys (bump the number
#: when its distances change).
FMM_SOLVER_NAME = "fmm:shapebench-fastmarching-1"


def _package_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:  # pragma: no cover - installed with the project
        return "unknown"


@dataclass(frozen=True)
class GeodesicResult:
    """Distances from a few sources to every vertex.

    Attributes
    ----------
    distances : (n_sources, n_vertices) float32
        ``distances[i, j]`` is the geodesic distance from ``sources[i]`` to vertex ``j``
        (``inf`` where unreachable).
    sources : (n_sources,) int64
        The source vertex indices, in the order asked for.
    solver : str
        ``"<method>:<implementation>"``, e.g. ``"fmm:shapebench-fastmarching-1"``.
    """

    distances: np.ndarray
    sources: np.ndarray
    solver: str


def edge_graph(shape: Shape) -> sp.csr_matrix:
    """Symmetric sparse ``(n_vertices, n_vertices)`` matrix of edge lengths.

    Zero-length edges (duplicate vertices) get a tiny positive length, so that sparse
    graph routines do not mistake them for missing edges.
    """
    edges = shape.edges()
    lengths = shape.edge_lengths()
    if lengths.size:
        lengths = np.maximum(lengths, 1e-12 * max(float(lengths.mean()), 1e-300))
    n = shape.n_vertices
    graph = sp.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    return (graph + graph.T).tocsr()


def _count_nonmanifold_edges(faces: np.ndarray) -> int:
    """Number of undirected edges used by more than two faces."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return int((counts > 2).sum())


class GeodesicSolver:
    """Geodesic distances from any vertices of one shape, with precomputation held.

    Parameters
    ----------
    shape : Shape
    method : {"fmm", "heat", "dijkstra", "exact"}
    heat_t_coef : float
        Heat method only: time step as a multiple of the squared mean edge length.
    heat_robust : bool
        Heat method only: use the intrinsic-Delaunay (robust) Laplacian.
    fallback : {"heat", "dijkstra"} or None
        What to use, with a warning, on a mesh fast marching cannot handle; ``None``
        raises a ``ValueError`` naming the shape and the problem instead.

    Attributes
    ----------
    method : str
        The method in use (``fallback`` after a fallback).
    requested_method : str
        The method asked for.
    fallback_reason : str or None
        Why fast marching was replaced, ``None`` when it was not.
    solver_name : str
        ``"<method>:<implementation>"`` (with ``" [fallback from fmm]"`` after a
        fallback), also returned in every :class:`GeodesicResult`.
    params : dict
        The method's parameters (what a cache key needs besides the shape and method).
    """

    def __init__(self, shape: Shape, method: str = "fmm", *, heat_t_coef: float = 1.0,
                 heat_robust: bool = True, fallback: str | None = "heat") -> None:
        if method not in GEODESIC_METHODS:
            raise ValueError(f"unknown geodesic method {method!r}; "
                             f"choose one of {GEODESIC_METHODS}")
        if fallback is not None and fallback not in GEODESIC_FALLBACKS:
            raise ValueError(f"unknown geodesic fallback {fallback!r}; "
                             f"choose one of {GEODESIC_FALLBACKS} or None")
        self.shape = shape
        self.method = method
        self.requested_method = method
        self.fallback = fallback
        self.fallback_reason: str | None = None
        self._heat = (float(heat_t_coef), bool(heat_robust))
        n_components, self._component = csgraph.connected_components(edge_graph(shape),
                                                                     directed=False)
        self._single_component = n_components == 1
        # The compiled backends get only the vertices that some face uses (some drop or
        # reject the others); ``_used`` maps their vertex numbers back to the shape's.
        used = np.unique(shape.faces)
        self._used = None if used.size == shape.n_vertices else used
        V, F = shape.vertices, shape.faces
        if self._used is not None:
            V = V[used]
            F = np.searchsorted(used, F)
        self._VF = (V, F)
        problem = self._build(method)
        if problem is not None:
            self._fall_back(problem)

    def _build(self, method: str) -> str | None:
        """Set up ``method``'s backend; fast marching returns what it cannot handle."""
        V, F = self._VF
        self.method = method
        self.params: dict[str, Any] = {}
        if method == "fmm":
            from shapebench.geometry.fast_marching import FastMarchingTables

            n_bad = _count_nonmanifold_edges(F)
            if n_bad:
                return f"{n_bad} edges are shared by more than two faces"
            self._impl = FastMarchingTables.from_mesh(V, F)
            self.solver_name = FMM_SOLVER_NAME
        elif method == "heat":
            import potpourri3d as pp3d

            t_coef, robust = self._heat
            self.params = {"t_coef": t_coef, "robust": robust}
            self._impl = pp3d.MeshHeatMethodDistanceSolver(V, F, t_coef=t_coef,
                                                           use_robust=robust)
            self.solver_name = (f"heat:potpourri3d-{_package_version('potpourri3d')}"
                                f"(t_coef={t_coef:g},robust={robust})")
        elif method == "dijkstra":
            self._impl = edge_graph(self.shape)
            self.solver_name = f"dijkstra:scipy-{_package_version('scipy')}-csgraph"
        else:
            try:
                import pygeodesic.geodesic as pygeodesic
            except ImportError as exc:  # pragma: no cover - optional dependency
                raise ImportError("method='exact' needs `pip install pygeodesic`") from exc
            self._impl = pygeodesic.PyGeodesicAlgorithmExact(V, F)
            self._all_targets = np.arange(V.shape[0], dtype=np.int32)
            self.solver_name = f"exact:pygeodesic-{_package_version('pygeodesic')}"
        return None

    def _fall_back(self, problem: str) -> None:
        """Fast marching cannot handle the mesh: use ``fallback`` (or raise without one)."""
        if self.fallback is None:
            raise self._fmm_error(problem)
        name = self.shape.name or self.shape.hash[:10]
        logger.warning("fast marching cannot handle shape %r (%s); using the %s method for "
                       "this shape", name, problem, self.fallback)
        self._build(self.fallback)
        self.fallback_reason = problem
        self.params = {**self.params, "fallback_from": "fmm"}
        self.solver_name = f"{self.solver_name} [fallback from fmm]"

    # ------------------------------------------------------------------------------
    def _fmm_error(self, problem: str) -> ValueError:
        name = self.shape.name or self.shape.hash[:10]
        return ValueError(f"fast marching cannot handle shape {name!r}: {problem}. "
                          "It needs a manifold mesh (every edge in at most two faces); "
                          "use method='heat' or method='dijkstra' (or fallback='heat')")

    def _check_sources(self, sources: Any) -> np.ndarray:
        src = np.atleast_1d(np.asarray(sources))
        if src.ndim != 1 or not np.issubdtype(src.dtype, np.integer):
            raise ValueError(f"sources must be a 1-D array of vertex indices, got {src!r}")
        src = src.astype(np.int64)
        n = self.shape.n_vertices
        if src.size and (src.min() < 0 or src.max() >= n):
            raise ValueError(f"source indices must lie in [0, {n}); got min {src.min()}, "
                             f"max {src.max()} for shape {self.shape.name!r}")
        return src

    def _solve_one(self, source: int) -> np.ndarray:
        """Distances from one source, ``(n_vertices,)``, on the shape's own numbering."""
        if self._used is None:
            return self._solve_backend(source)
        out = np.full(self.shape.n_vertices, np.inf)
        local = int(np.searchsorted(self._used, source))
        if local < self._used.size and self._used[local] == source:
            out[self._used] = self._solve_backend(local)
        return out

    def _solve_backend(self, source: int) -> np.ndarray:
        if self.method == "heat":
            return self._impl.compute_distance(source)
        # explicit targets: pygeodesic's targets=None path reads an uninitialised size
        # (seen as "integer out of bounds for int32" now and then)
        distances, _ = self._impl.geodesicDistances(np.array([source], dtype=np.int32),
                                                    self._all_targets)
        return distances

    def distances(self, sources: Any) -> GeodesicResult:
        """Geodesic distances from each of ``sources`` to every vertex.

        Parameters
        ----------
        sources : int or (n_sources,) array_like of int

        Returns
        -------
        GeodesicResult
            ``distances`` is ``(n_sources, n_vertices) float32``.
        """
        src = self._check_sources(sources)
        return GeodesicResult(self._distances(src), src, self.solver_name)

    def _distances(self, src: np.ndarray) -> np.ndarray:
        n = self.shape.n_vertices
        if self.method == "dijkstra":
            out = csgraph.dijkstra(self._impl, directed=False, indices=src).astype(np.float32)
        elif self.method == "fmm":  # the whole block in one compiled call
            out = np.full((src.size, n), np.inf, dtype=np.float32)
            if self._used is None:
                self._impl.distances(src, out=out)
            else:
                local = np.searchsorted(self._used, src).clip(max=self._used.size - 1)
                in_face = self._used[local] == src
                out[np.ix_(in_face, self._used)] = self._impl.distances(local[in_face])
        else:
            out = np.empty((src.size, n), dtype=np.float32)
            for row, s in enumerate(src):
                out[row] = self._solve_one(int(s))
        out[np.arange(src.size), src] = 0.0
        if not self._single_component:
            out[self._component[None, :] != self._component[src][:, None]] = np.inf
        return out


# ----------------------------------------------------------------------------------
def _symmetrize_inplace(D: np.ndarray, block_size: int) -> None:
    """``D <- (D + D.T) / 2`` block by block (two ``block_size``-square temporaries)."""
    n = D.shape[0]
    starts = range(0, n, block_size)
    for i in starts:
        rows = slice(i, min(i + block_size, n))
        for j in starts:
            if j < i:
                continue
            cols = slice(j, min(j + block_size, n))
            avg = 0.5 * (D[rows, cols] + D[cols, rows].T)
            D[rows, cols] = avg
            D[cols, rows] = avg.T


def _fill_all_pairs(solver: GeodesicSolver, D: np.ndarray, block_size: int,
                    symmetrize: bool, progress: bool) -> None:
    n = D.shape[0]
    with progress_bar(total=n, desc=f"geodesics ({solver.method})", unit="src",
                      enabled=progress, leave=False) as bar:
        for start in range(0, n, block_size):
            block = np.arange(start, min(start + block_size, n))
            D[block] = solver.distances(block).distances
            bar.update(block.size)
    if symmetrize:
        _symmetrize_inplace(D, block_size)


def all_pairs(shape: Shape, method: str = "fmm", block_size: int = 256,
              cache: Cache | str | os.PathLike | None | bool = None,
              out: str | os.PathLike | None = None, symmetrize: bool = True,
              progress: bool = True, **solver_params: Any) -> np.ndarray:
    """The full geodesic distance matrix, computed in blocks of sources.

    Sources are streamed ``block_size`` at a time into one preallocated ``float32``
    result; beyond the result, at most one ``(block_size, n_vertices)`` block is held.

    Parameters
    ----------
    shape : Shape
    method : {"fmm", "heat", "dijkstra", "exact"}
    block_size : int
        Sources per block.
    cache : Cache, path, bool or None
        ``None``/``True``: the default cache; ``False``: no caching. Keyed by the
        shape hash, method, solver implementation and parameters. Ignored when
        ``out`` is given (the ``.npy`` file is then the persistent copy).
    out : path, optional
        Write the result into this ``.npy`` file as a ``numpy.memmap`` (for matrices
        that should not live in memory) and return the memmap.
    symmetrize : bool
        Replace ``D`` by ``(D + D.T) / 2`` (fast marching and the heat method are not
        exactly symmetric). Default True.
    progress : bool
        Show a tqdm progress bar.
    **solver_params
        Passed to :class:`GeodesicSolver` (``heat_t_coef``, ``heat_robust``).

    Returns
    -------
    D : (n_vertices, n_vertices) float32 ndarray (or memmap)
        ``D[i, j]`` = geodesic distance between vertices ``i`` and ``j``.
    """
    if block_size < 1:
        raise ValueError(f"block_size must be positive, got {block_size}")
    solver = GeodesicSolver(shape, method, **solver_params)
    n = shape.n_vertices
    if out is not None:
        D = np.lib.format.open_memmap(os.fspath(out), mode="w+", dtype=np.float32, shape=(n, n))
        _fill_all_pairs(solver, D, block_size, symmetrize, progress)
        D.flush()
        return D

    def compute() -> dict[str, np.ndarray]:
        D = np.empty((n, n), dtype=np.float32)
        _fill_all_pairs(solver, D, block_size, symmetrize, progress)
        return {"distances": D}

    params = {"method": method, "solver": solver.solver_name, "symmetrize": bool(symmetrize),
              **solver.params}
    arrays = resolve_cache(cache).get_or_compute(
        "geodesics/all_pairs", shape.hash, params, GEODESICS_VERSION, compute,
        required={"distances": ((n, n), np.float32)})
    return arrays["distances"]


def geodesic_diameter(shape: Shape, method: str = "fmm", exact: bool = False,
                      max_sweeps: int = 6, start: int = 0,
                      cache: Cache | str | os.PathLike | None | bool = None,
                      **solver_params: Any) -> float:
    """The largest geodesic distance between two vertices.

    Parameters
    ----------
    shape : Shape
    method : str
        Geodesic method (see :data:`GEODESIC_METHODS`).
    exact : bool
        ``True``: the maximum of :func:`all_pairs` (cached; ``O(n)`` solves).
        ``False`` (default): an estimate by iterated farthest points: from vertex
        ``start``, jump to the farthest vertex until the distance stops growing (at
        most ``max_sweeps`` solves). It is a lower bound on the exact value and, on the
        meshes in the tests, within 1% of it; near-ties between far vertices can make
        it jump by a fraction of a percent under tiny changes (e.g. rescaling).
    max_sweeps : int
        Estimate only: the most single-source solves.
    start : int
        Estimate only: the first source vertex.
    cache : Cache, path, bool or None
        Exact mode only: cache for the all-pairs matrix.

    Returns
    -------
    float
        The diameter (over finite distances; on a mesh with several components, the
        estimate covers the component of its starting vertex only).
    """
    if exact:
        D = all_pairs(shape, method, cache=cache, **solver_params)
        return float(np.max(D, where=np.isfinite(D), initial=0.0))
    solver = GeodesicSolver(shape, method, **solver_params)
    current = int(start)
    best = -1.0
    for _ in range(max(1, max_sweeps)):
        d = solver.distances([current]).distances[0]
        d = np.where(np.isfinite(d), d, -np.inf)
        far = int(np.argmax(d))
        if d[far] <= best:
            break
        best = float(d[far])
        current = far
    return max(best, 0.0)


# ----------------------------------------------------------------------------------
#: Full-matrix solvers named by the evaluation protocols (:mod:`shapebench.evaluation.protocols`,
#: its ``geodesics`` fact): ``"fmm_symmetric"`` fast marching from every vertex,
#: symmetrised ``0.5 (D + D^T)`` (AttentiveFMaps' MATLAB ``compute_geodesic_dist_matrix``);
#: ``"dijkstra_unit_area"`` shortest paths along the edges of the mesh scaled to unit
#: area (ULRSSM's ``compute_geodesic_distmat`` after ``preprocess.py``).
PROTOCOL_SOLVERS = ("fmm_symmetric", "dijkstra_unit_area")


def unit_area_shape(shape: Shape) -> Shape:
    """``shape`` with its vertices divided by ``sqrt(area)`` (total area 1; same faces)."""
    area = shape.area
    if not area > 0:
        raise ValueError(f"shape {shape.name!r} has no positive area ({area})")
    return Shape(shape.vertices / np.sqrt(area), shape.faces, name=shape.name,
                 source=shape.source)


def distance_matrix(shape: Shape, solver: str,
                    cache: Cache | str | os.PathLike | None | bool = None,
                    progress: bool = False) -> tuple[np.ndarray, str]:
    """The full distance matrix of one of :data:`PROTOCOL_SOLVERS`, cached on disk.

    Parameters
    ----------
    shape : Shape
    solver : {"fmm_symmetric", "dijkstra_unit_area"}
    cache : Cache, path, bool or None
        As in :func:`all_pairs` (keyed by the shape's content hash, the method, the
        implementation and its parameters; ``dijkstra_unit_area`` by the hash of the
        rescaled mesh).
    progress : bool

    Returns
    -------
    D : (n_vertices, n_vertices) float32
        Symmetric; ``dijkstra_unit_area`` distances are those of the unit-area mesh (the
        original's divided by ``sqrt(area)``).
    name : str
        The solver and its implementation, e.g. ``"fmm_symmetric:shapebench-fastmarching-1"``.
        Fast marching does not fall back to another method here: a mesh it cannot
        handle is a ``ValueError`` naming the shape.
    """
    if solver == "fmm_symmetric":
        D = all_pairs(shape, "fmm", cache=cache, symmetrize=True, progress=progress,
                      fallback=None)
        return D, f"fmm_symmetric:{FMM_SOLVER_NAME.split(':', 1)[1]}"
    if solver == "dijkstra_unit_area":
        D = all_pairs(unit_area_shape(shape), "dijkstra", cache=cache, symmetrize=False,
                      progress=progress)
        return D, f"dijkstra_unit_area:scipy-{_package_version('scipy')}-csgraph"
    raise ValueError(f"unknown protocol geodesic solver {solver!r}; choose one of "
                     f"{PROTOCOL_SOLVERS}")
