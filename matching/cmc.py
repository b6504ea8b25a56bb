"""Cumulative match characteristic (CMC) of descriptors.

``cmc[k - 1]`` is the fraction of queries whose ground-truth match is among the ``k``
nearest target vertices in descriptor space, ``k = 1..max_rank`` (the paper quotes
``k = 50``). Two protocols:

``"exact"`` (:func:`cmc_exact`)
    Every ground-truth pair ``(i, j)`` is a query; a hit at ``k`` when target vertex ``j``
    itself is among the ``k`` nearest targets of source descriptor ``i``.
``"osd"`` (:func:`cmc_osd`)
    Queries are a farthest-point sample of the ground-truth source points; a hit at ``k``
    when *any* of the ``k`` nearest targets lies within geodesic ``tolerance`` of the
    ground-truth target ``j`` (so it needs target geodesic distances from each ``j``).

Ties are counted pessimistically. A query's rank is the number of target vertices whose
descriptor distance is ``<=`` that of the best acceptable target (``j`` itself, or the
nearest target within the tolerance), so any target tied with it is ranked *before* it.
A constant descriptor therefore gets rank ``n_target`` everywhere, never a lucky 1.
Ranks are computed on squared euclidean (or cosine) distances, in float64.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shapebench.matching.geodesic_error import DistanceInput, distance_rows
from shapebench.matching.nn import DEFAULT_CHUNK, iter_distance_blocks


@dataclass(frozen=True)
class CMCResult:
    """Ranks and the CMC curve.

    Attributes
    ----------
    ranks : (n_queries,) int64
        Pessimistic rank (1 = best) of each query's first acceptable target.
    cmc : (max_rank,) float64
        ``cmc[k - 1]`` = fraction of queries with ``rank <= k``.
    protocol : str
        ``"exact"`` or ``"osd"``.
    metric : str
    tolerance : float or None
        Geodesic tolerance of the OSD protocol (in the distances' units).
    """

    ranks: np.ndarray
    cmc: np.ndarray
    protocol: str
    metric: str
    tolerance: float | None = None

    @property
    def k(self) -> np.ndarray:
        """``(max_rank,) int64``: ``1..max_rank``."""
        return np.arange(1, self.cmc.size + 1)

    def at(self, k: int) -> float:
        """Fraction of queries with rank ``<= k`` (any ``k >= 1``)."""
        return float(np.mean(self.ranks <= k))


def cmc_from_ranks(ranks: np.ndarray, max_rank: int) -> np.ndarray:
    """``(max_rank,) float64`` with entry ``k - 1`` the fraction of ``ranks <= k``."""
    ranks = np.asarray(ranks, dtype=np.int64)
    counts = np.bincount(np.clip(ranks, 1, max_rank + 1), minlength=max_rank + 2)[1:max_rank + 1]
    return np.cumsum(counts) / max(ranks.size, 1)


def _check_pairs(pairs: np.ndarray, n_source: int, n_target: int) -> np.ndarray:
    pairs = np.asarray(pairs)
    if pairs.ndim != 2 or pairs.shape[1] != 2 or pairs.shape[0] == 0:
        raise ValueError(f"ground-truth pairs must be a non-empty (n_pairs, 2) array, "
                         f"got shape {pairs.shape}")
    pairs = pairs.astype(np.int64)
    if pairs.min() < 0 or pairs[:, 0].max() >= n_source or pairs[:, 1].max() >= n_target:
        raise ValueError(f"ground-truth pairs out of range ({n_source} source, {n_target} "
                         "target vertices)")
    return pairs


def cmc_exact(source_descriptors: np.ndarray, target_descriptors: np.ndarray,
              gt_pairs: np.ndarray, max_rank: int = 50, metric: str = "euclidean",
              chunk_size: int | None = DEFAULT_CHUNK) -> CMCResult:
    """CMC with the exact ground-truth vertex as the only acceptable match.

    Parameters
    ----------
    source_descriptors : (n_source, d) array
    target_descriptors : (n_target, d) array
    gt_pairs : (n_pairs, 2) int
        Column 0 source vertex, column 1 ground-truth target vertex
        (:func:`shapebench.datasets.base.ground_truth_pairs`).
    max_rank : int
        Length ``K`` of the curve.
    metric : {"euclidean", "sqeuclidean", "cosine"}
    chunk_size : int, optional
        Queries per distance block (default: automatic, ~2^22 numbers per block).
    """
    n_target = np.asarray(target_descriptors).shape[0]
    pairs = _check_pairs(gt_pairs, np.asarray(source_descriptors).shape[0], n_target)
    ranks = np.empty(pairs.shape[0], dtype=np.int64)
    for sl, block in iter_distance_blocks(source_descriptors, target_descriptors, metric,
                                          chunk_size, rows=pairs[:, 0], squared=True):
        d_gt = block[np.arange(block.shape[0]), pairs[sl, 1]]
        ranks[sl] = np.count_nonzero(block <= d_gt[:, None], axis=1)
    return CMCResult(ranks, cmc_from_ranks(ranks, max_rank), "exact", metric)


def cmc_osd(source_descriptors: np.ndarray, target_descriptors: np.ndarray,
            query_pairs: np.ndarray, distances_from_gt: DistanceInput, tolerance: float,
            max_rank: int = 50, metric: str = "euclidean",
            chunk_size: int | None = DEFAULT_CHUNK) -> CMCResult:
    """CMC where any target within geodesic ``tolerance`` of the ground truth is a hit.

    Parameters
    ----------
    source_descriptors : (n_source, d) array
    target_descriptors : (n_target, d) array
    query_pairs : (n_queries, 2) int
        The query ground-truth pairs (typically an FPS sample of the ground-truth source
        points, see :func:`shapebench.geometry.sampling.farthest_points`).
    distances_from_gt : DistanceInput
        Target geodesic distances from each query's ground-truth target: an
        ``(n_queries, n_target)`` array row-aligned with ``query_pairs`` or a callable.
    tolerance : float
        Geodesic radius, in the units of ``distances_from_gt``. The ground-truth vertex
        itself is always acceptable.
    max_rank, metric, chunk_size
        As in :func:`cmc_exact`.
    """
    if not tolerance >= 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    n_target = np.asarray(target_descriptors).shape[0]
    pairs = _check_pairs(query_pairs, np.asarray(source_descriptors).shape[0], n_target)
    geo = distance_rows(distances_from_gt, pairs[:, 1], n_target, "distances_from_gt")
    ranks = np.empty(pairs.shape[0], dtype=np.int64)
    for sl, block in iter_distance_blocks(source_descriptors, target_descriptors, metric,
                                          chunk_size, rows=pairs[:, 0], squared=True):
        ok = geo[sl] <= tolerance
        ok[np.arange(block.shape[0]), pairs[sl, 1]] = True
        d_best = np.where(ok, block, np.inf).min(axis=1)
        ranks[sl] = np.count_nonzero(block <= d_best[:, None], axis=1)
    return CMCResult(ranks, cmc_from_ranks(ranks, max_rank), "osd", metric, float(tolerance))


def hit_rates(source_descriptors: np.ndarray, target_descriptors: np.ndarray,
              gt_pairs: np.ndarray, ks: Sequence[int] = (1, 10, 50), metric: str = "euclidean"
              ) -> dict[str, float]:
    """Exact-vertex hit rates: how often the ground-truth target is among the ``k`` nearest.

    :func:`cmc_exact` read at a few ``k`` (ties counted against the descriptor): the one
    hit-rate function of the package (validation during training, the conformance check).

    Parameters
    ----------
    source_descriptors : (n_source, d), target_descriptors : (n_target, d)
    gt_pairs : (n_pairs, 2) int
        Ground-truth pairs (source vertex, target vertex).
    ks : ints >= 1
    metric : {"euclidean", "sqeuclidean", "cosine"}

    Returns
    -------
    dict ``{"top1": ..., "top10": ..., "top50": ..., "n": n_pairs}`` (one ``top{k}`` per k).
    """
    result = cmc_exact(source_descriptors, target_descriptors, gt_pairs, max_rank=max(ks),
                       metric=metric)
    out: dict[str, float] = {f"top{k}": result.at(k) for k in ks}
    out["n"] = int(result.ranks.size)
    return out


def mean_hit_rates(descriptors: Sequence[np.ndarray],
                   pairs: Sequence[tuple[int, int, np.ndarray]], ks: Sequence[int] = (1, 10, 50),
                   prefix: str = "val_") -> dict[str, float]:
    """The mean over shape pairs of :func:`hit_rates` (each pair weighs the same).

    Parameters
    ----------
    descriptors : sequence of (n_i, d) arrays, one per shape
    pairs : sequence of ``(a, b, gt_pairs)``
        Shape indices into ``descriptors`` and their ``(n_pairs, 2)`` ground truth.
    ks : ints >= 1
    prefix : str
        Put before each key: ``{prefix + "top1": ..., ...}``.
    """
    if not pairs:
        raise ValueError("no shape pairs to compute hit rates on")
    rates = [hit_rates(descriptors[a], descriptors[b], gt, ks) for a, b, gt in pairs]
    return {f"{prefix}top{k}": float(np.mean([r[f"top{k}"] for r in rates])) for k in ks}
