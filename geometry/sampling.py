"""Farthest point sampling of mesh vertices, in 3-D or geodesic distance.

:func:`farthest_points` is the one greedy sampler of the package (query points, template
classes, feature points all use it); :func:`farthest_point_sampling` applies it to a
:class:`Shape` with a seeded first vertex. :func:`sample_partition_of_unity` spreads
every point over its nearest samples with smooth weights (sampled ZoomOut's extension
of a map from its samples to all vertices).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from shapebench.geometry.geodesics import GeodesicSolver
from shapebench.geometry.shape import Shape

FPS_METRICS = ("euclidean", "geodesic")
#: Samples each point is spread over by :func:`sample_partition_of_unity`.
PARTITION_SAMPLES = 4


def farthest_point_sampling(shape: Shape, k: int, seed: int = 0, metric: str = "euclidean",
                            geodesic_method: str = "fmm") -> np.ndarray:
    """``k`` well-spread vertices, chosen greedily.

    The first vertex is drawn uniformly at random with ``numpy.random.default_rng(seed)``;
    each next one is the vertex farthest from all those chosen so far (ties go to the
    lowest index). The same ``seed`` always gives the same samples.

    Parameters
    ----------
    shape : Shape
    k : int
        Number of samples, ``1 <= k <= n_vertices``.
    seed : int
        Seed for the first sample.
    metric : {"euclidean", "geodesic"}
        Distance in 3-D, or along the surface (one geodesic solve per sample).
    geodesic_method : str
        Method of :class:`~shapebench.geometry.geodesics.GeodesicSolver` for
        ``metric="geodesic"``.

    Returns
    -------
    (k,) int64
        Distinct vertex indices, in the order chosen.
    """
    n = shape.n_vertices
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, {n}] for shape {shape.name!r}, got {k}")
    if metric not in FPS_METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {FPS_METRICS}")
    first = int(np.random.default_rng(seed).integers(n))
    if metric == "euclidean":
        return farthest_points(shape.vertices, k, first=first)
    solver = GeodesicSolver(shape, geodesic_method)
    return farthest_points(lambda i: solver.distances([i]).distances[0], k, first=first)


def farthest_points(distances_from: Callable[[int], np.ndarray] | np.ndarray, n_samples: int,
                    first: int = 0, candidates: np.ndarray | None = None) -> np.ndarray:
    """Greedy farthest point sampling; no point is picked twice.

    Each next sample is the point (or candidate) farthest from all those picked so far,
    ties going to the lowest index. A picked point is never picked again, even when
    points coincide (distance 0) or every remaining point is at distance 0.

    Parameters
    ----------
    distances_from : callable or (n_points, 3) array
        ``distances_from(v)`` returns the ``(n_points,)`` distances (geodesic, say) from
        point ``v`` to every point; or an array of positions, for Euclidean distances.
    n_samples : int
        ``1 <= n_samples <=`` the number of points (or of distinct candidates).
    first : int
        The first sample: a point index, or with ``candidates`` a position in ``candidates``.
    candidates : (n_candidates,) int array, optional
        Pick only among these point indices (e.g. the ground-truth source points; a
        repeated index is still picked at most once); distances are measured to all points.

    Returns
    -------
    (n_samples,) int64
        Distinct point indices, in the order picked.
    """
    dist_fn = distances_from if callable(distances_from) else _euclidean_from(distances_from)

    pool = None if candidates is None else np.asarray(candidates, dtype=np.int64).ravel()
    current = int(pool[first]) if pool is not None else int(first)
    d = np.array(dist_fn(current), dtype=np.float64)
    size = d.shape[0] if pool is None else np.unique(pool).size
    if not 1 <= n_samples <= size:
        raise ValueError(f"cannot pick {n_samples} samples from {size} points")
    picked = np.empty(n_samples, dtype=np.int64)
    picked[0] = current
    d[current] = -1.0  # picked: never the farthest again (distances are >= 0)
    for i in range(1, n_samples):
        values = d if pool is None else d[pool]
        nxt = int(np.argmax(values))
        current = nxt if pool is None else int(pool[nxt])
        picked[i] = current
        np.minimum(d, np.asarray(dist_fn(current), dtype=np.float64), out=d)
        d[current] = -1.0
    return picked


def _euclidean_from(points: np.ndarray) -> Callable[[int], np.ndarray]:
    """``v -> (n_points,)`` Euclidean distances from point ``v``, float64.

    The values of ``np.linalg.norm(points - points[v], axis=1)`` (the same sums, in the
    same order, so bit for bit), from one contiguous array per coordinate into buffers
    made once: the row-wise norm of an ``(n, 3)`` array is a slow short-axis reduction,
    and this sampler calls it once per sample.
    """
    columns = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)  # (dim, n)
    if columns.ndim != 2:
        raise ValueError(f"points must be (n_points, dim), got shape {np.shape(points)}")
    total = np.empty(columns.shape[1])
    term = np.empty(columns.shape[1])

    def dist_fn(v: int) -> np.ndarray:
        total.fill(0.0)
        for column in columns:  # ((0 + dx^2) + dy^2) + dz^2, as the norm's reduction
            np.subtract(column, column[v], out=term)
            np.multiply(term, term, out=term)
            np.add(total, term, out=total)
        return np.sqrt(total, out=term)  # the buffer: the caller takes its minimum at once

    return dist_fn


def sample_partition_of_unity(points: np.ndarray, samples: np.ndarray,
                              k: int = PARTITION_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Each point's ``k`` nearest samples and smooth weights that sum to 1 (a partition of
    unity over the samples).

    Point ``v`` with Euclidean distances ``d_1 <= ... <= d_k`` to its ``k`` nearest samples
    and ``rho`` to its ``(k + 1)``-th gets ``w_j = (1 - (d_j / rho)^2)^2``, normalised
    to sum 1: a sample's weight falls smoothly to 0 as it leaves the ``k`` nearest, so the
    weights vary continuously over the surface (unlike each point's nearest sample, which
    jumps at the border of its region). A local extension in the spirit of Magnet and
    Ovsjanikov 2023 ("Scalable and efficient functional map computations on dense
    meshes"), who spread points over the samples within a geodesic radius; Euclidean
    distances here, as the regions of :func:`farthest_points` samples use.

    Parameters
    ----------
    points : (n, 3) float
    samples : (s,) int
        Indices into ``points``, ``s > k``.
    k : int

    Returns
    -------
    nearest : (n, k) int64
        Indices into ``samples``, nearest first (ties: scipy's k-d tree order).
    weights : (n, k) float64
        Non-negative, each row summing to 1 (a point at distance 0 from its ``k + 1``
        nearest samples, a duplicate, gets all its weight on the nearest).
    """
    points = np.asarray(points, dtype=np.float64)
    samples = np.asarray(samples, dtype=np.int64)
    if k < 1 or samples.size <= k:
        raise ValueError(f"a partition over k = {k} nearest samples needs more than {k} "
                         f"samples and k >= 1, got {samples.size}")
    distances, nearest = cKDTree(points[samples]).query(points, k + 1)
    rho = distances[:, k:]
    with np.errstate(invalid="ignore", divide="ignore"):
        weights = np.clip(1.0 - (distances[:, :k] / rho) ** 2, 0.0, None) ** 2
    weights[~np.isfinite(weights)] = 0.0
    total = weights.sum(axis=1)
    flat = total <= 0.0
    weights[flat] = 0.0
    weights[flat, 0] = 1.0
    total[flat] = 1.0
    return nearest[:, :k].astype(np.int64), weights / total[:, None]
