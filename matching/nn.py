"""Descriptor-space distances, k nearest neighbours, and the nearest-neighbour matcher.

Everything here works on plain arrays: descriptors are ``(n_vertices, d)`` (any float
dtype; computed in float64 unless ``dtype`` says otherwise). Distances between two sets
are computed a block of query rows at a time (``chunk_size`` rows against all targets;
by default as many rows as keep a block near ``BLOCK_ELEMENTS`` = 2^22 numbers, 32 MB in
float64), so a 12.5K x 12.5K problem never holds an ``n x n`` matrix.

Metrics
-------
``"euclidean"``
    ``||x - y||``. Internally the squared distance ``|x|^2 + |y|^2 - 2 x.y`` (clamped at
    0) is used for ranking, and the square root is taken only for reported distances.
``"sqeuclidean"``
    ``||x - y||^2``; the same ranking as ``"euclidean"``.
``"cosine"``
    ``1 - x.y / (|x| |y|)``. A zero descriptor has distance 1 to everything.

Farthest point sampling (query points, source points of spectral matching) is
:func:`shapebench.geometry.sampling.farthest_points`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

logger = logging.getLogger(__name__)

METRICS = ("euclidean", "sqeuclidean", "cosine")
DEFAULT_CHUNK = None  # automatic: see _rows_per_block
BLOCK_ELEMENTS = 2 ** 22


# -- input checks ---------------------------------------------------------------------
def as_descriptors(x: np.ndarray, name: str = "descriptors", dtype: type = np.float64
                   ) -> np.ndarray:
    """Validate a descriptor array and return it as a C-contiguous 2-D ``dtype`` array.

    Raises
    ------
    ValueError
        When the array is not 2-D, is empty, or holds NaN/inf.
    """
    out = np.ascontiguousarray(x, dtype=dtype)
    if out.ndim != 2:
        raise ValueError(f"{name} must be a (n_vertices, d) array, got shape {out.shape}")
    if out.shape[0] == 0 or out.shape[1] == 0:
        raise ValueError(f"{name} is empty (shape {out.shape})")
    if not np.isfinite(out).all():
        bad = int((~np.isfinite(out)).any(axis=1).sum())
        raise ValueError(f"{name} has {bad} rows with NaN or inf values")
    return out


def _check_pair(x: np.ndarray, y: np.ndarray, metric: str, dtype: type
                ) -> tuple[np.ndarray, np.ndarray]:
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose from {METRICS}")
    x = as_descriptors(x, "source descriptors", dtype)
    y = as_descriptors(y, "target descriptors", dtype)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"descriptor dimensions differ: source {x.shape[1]}, "
                         f"target {y.shape[1]}")
    if metric == "cosine":
        x = _unit_rows(x)
        y = _unit_rows(y)
    return x, y


def _unit_rows(x: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return np.divide(x, norm, out=np.zeros_like(x), where=norm > 0)


# -- distance blocks ------------------------------------------------------------------
def _ranking_block(xc: np.ndarray, y: np.ndarray, y_sq: np.ndarray, metric: str) -> np.ndarray:
    """Distances used for ranking: squared euclidean, or cosine distance."""
    gram = xc @ y.T
    if metric == "cosine":
        return 1.0 - gram
    block = np.einsum("ij,ij->i", xc, xc)[:, None] + y_sq[None, :] - 2.0 * gram
    np.maximum(block, 0.0, out=block)
    return block


def _to_reported(values: np.ndarray, metric: str) -> np.ndarray:
    """Ranking values -> reported distances (square root for ``"euclidean"``)."""
    return np.sqrt(values) if metric == "euclidean" else values


def _rows_per_block(chunk_size: int | None, n_target: int) -> int:
    if chunk_size is None:
        return int(np.clip(BLOCK_ELEMENTS // max(n_target, 1), 16, 8192))
    return max(1, int(chunk_size))


def iter_distance_blocks(source: np.ndarray, target: np.ndarray, metric: str = "euclidean",
                         chunk_size: int | None = DEFAULT_CHUNK, dtype: type = np.float64,
                         rows: np.ndarray | None = None, squared: bool = False
                         ) -> Iterator[tuple[slice, np.ndarray]]:
    """Yield ``(slice, block)`` with the distances of a chunk of source rows to all targets.

    Parameters
    ----------
    source : (n_source, d) array
    target : (n_target, d) array
    metric : {"euclidean", "sqeuclidean", "cosine"}
    chunk_size : int, optional
        Source rows per block; default: about ``BLOCK_ELEMENTS / n_target``.
    dtype : numpy float type
        Precision of the computation (default float64).
    rows : (n_rows,) int array, optional
        Only these source rows, in this order; the slices then index ``rows``.
    squared : bool
        For ``"euclidean"``, yield squared distances (same order, cheaper, no ties
        merged by rounding in the square root).

    Yields
    ------
    slice, (len(slice), n_target) array
    """
    x, y = _check_pair(source, target, metric, dtype)
    if rows is not None:
        x = x[np.asarray(rows, dtype=np.int64)]
    y_sq = np.einsum("ij,ij->i", y, y)
    chunk_size = _rows_per_block(chunk_size, y.shape[0])
    for start in range(0, x.shape[0], chunk_size):
        sl = slice(start, min(start + chunk_size, x.shape[0]))
        block = _ranking_block(x[sl], y, y_sq, metric)
        yield sl, (block if squared else _to_reported(block, metric))


def pairwise_distances(source: np.ndarray, target: np.ndarray, metric: str = "euclidean",
                       dtype: type = np.float64) -> np.ndarray:
    """All distances, ``(n_source, n_target)``. For small inputs (tests, similarity maps)."""
    blocks = [b for _, b in iter_distance_blocks(source, target, metric, dtype=dtype)]
    return np.concatenate(blocks, axis=0)


def paired_distances(source: np.ndarray, target: np.ndarray, pairs: np.ndarray,
                     metric: str = "euclidean") -> np.ndarray:
    """Distances of given vertex pairs only, ``(n_pairs,) float64``.

    ``pairs`` is ``(n_pairs, 2)``: column 0 indexes ``source``, column 1 ``target``.
    Computed directly from differences (no expansion), in float64.
    """
    x, y = _check_pair(source, target, metric, np.float64)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    a, b = x[pairs[:, 0]], y[pairs[:, 1]]
    if metric == "cosine":
        return 1.0 - np.einsum("ij,ij->i", a, b)
    sq = np.einsum("ij,ij->i", a - b, a - b)
    return np.sqrt(sq) if metric == "euclidean" else sq


# -- k nearest neighbours ---------------------------------------------------------------
def knn(source: np.ndarray, target: np.ndarray, k: int, metric: str = "euclidean",
        chunk_size: int | None = DEFAULT_CHUNK, dtype: type = np.float64
        ) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest target rows of every source row.

    Returns
    -------
    indices : (n_source, k) int64
        Sorted by increasing distance; equal distances in increasing index order
        (ties at the k-th place are broken by ``np.argpartition``, i.e. arbitrarily).
    distances : (n_source, k) float64
        Recomputed from differences in float64 (exact to rounding).
    """
    n_target = np.asarray(target).shape[0]
    if not 1 <= k <= n_target:
        raise ValueError(f"k must be in [1, {n_target}], got {k}")
    n_source = np.asarray(source).shape[0]
    indices = np.empty((n_source, k), dtype=np.int64)
    dists = np.empty((n_source, k), dtype=np.float64)
    for sl, block in iter_distance_blocks(source, target, metric, chunk_size, dtype, squared=True):
        if k < n_target:
            part = np.argpartition(block, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(n_target), block.shape).copy()
        vals = np.take_along_axis(block, part, axis=1)
        order = np.lexsort((part, vals), axis=1)
        indices[sl] = np.take_along_axis(part, order, axis=1)
    dists[:] = _exact_distances(source, target, indices, metric)
    return indices, dists


def nearest_target(source: np.ndarray, target: np.ndarray, metric: str = "euclidean",
                   chunk_size: int | None = DEFAULT_CHUNK, dtype: type = np.float64
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Index ``(n_source,) int64`` and distance ``(n_source,) float64`` of each row's
    nearest target (the lowest index among equally near ones; the distance recomputed
    from differences)."""
    n_source = np.asarray(source).shape[0]
    idx = np.empty(n_source, dtype=np.int64)
    dist = np.empty(n_source, dtype=np.float64)
    for sl, block in iter_distance_blocks(source, target, metric, chunk_size, dtype, squared=True):
        idx[sl] = np.argmin(block, axis=1)
    dist[:] = _exact_distances(source, target, idx[:, None], metric)[:, 0]
    return idx, dist


def _exact_distances(source: np.ndarray, target: np.ndarray, indices: np.ndarray, metric: str
                     ) -> np.ndarray:
    """Distances ``(n_source, k)`` from each source row to its ``indices`` target rows,
    recomputed from differences (the expansion used for ranking loses accuracy near 0)."""
    n, k = indices.shape
    rows = np.repeat(np.arange(n), k)
    pairs = np.stack([rows, indices.ravel()], axis=1)
    return paired_distances(source, target, pairs, metric).reshape(n, k)


# -- the matcher ----------------------------------------------------------------------
@dataclass(frozen=True)
class Correspondence:
    """A (partial) point-to-point map from a source shape to a target shape.

    The common output of every matcher in :mod:`shapebench.matching`.

    Attributes
    ----------
    source : (n,) int64
        Source vertex indices.
    target : (n,) int64
        Matched target vertex, ``-1`` where the matcher declined (e.g. non-mutual).
    confidence : (n,) float64
        Higher is more confident; its meaning depends on the matcher (``-distance`` for
        nearest neighbours, the eigenvector entry for spectral matching).
    matcher : str
    params : dict
        The matcher's parameters, for the results table.
    """

    source: np.ndarray
    target: np.ndarray
    confidence: np.ndarray
    matcher: str
    params: dict = field(default_factory=dict)

    @property
    def matched(self) -> np.ndarray:
        """Boolean mask ``(n,)`` of source points that received a target."""
        return self.target >= 0

    def as_point_map(self, n_source: int) -> np.ndarray:
        """A dense ``(n_source,) int64`` map, ``-1`` for source vertices not in the map."""
        out = np.full(int(n_source), -1, dtype=np.int64)
        out[self.source] = self.target
        return out


def nearest_neighbor_match(source: np.ndarray, target: np.ndarray, metric: str = "euclidean",
                           mutual: bool = False, chunk_size: int | None = DEFAULT_CHUNK,
                           dtype: type = np.float64) -> Correspondence:
    """Match every source vertex to its nearest target vertex in descriptor space.

    Parameters
    ----------
    source : (n_source, d) array
        Source descriptors.
    target : (n_target, d) array
        Target descriptors.
    metric : {"euclidean", "sqeuclidean", "cosine"}
    mutual : bool
        Keep only mutual nearest neighbours (``i -> j`` and ``j -> i``); the others get
        target ``-1``.
    chunk_size : int, optional
        Rows per distance block (default: automatic).
    dtype : numpy float type
        Computation precision (float64 by default, so that identical descriptors give
        distance 0 up to rounding far below any descriptor difference).

    Returns
    -------
    Correspondence
        ``source = arange(n_source)``, ``confidence = -distance``.
    """
    fwd, dist = nearest_target(source, target, metric, chunk_size, dtype)
    if mutual:
        back, _ = nearest_target(target, source, metric, chunk_size, dtype)
        keep = back[fwd] == np.arange(fwd.size)
        fwd = np.where(keep, fwd, -1)
        logger.debug("mutual nearest neighbours: %d of %d kept", keep.sum(), keep.size)
    return Correspondence(np.arange(fwd.size, dtype=np.int64), fwd, -dist, "nn",
                          {"metric": metric, "mutual": bool(mutual)})
