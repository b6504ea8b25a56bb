"""The nearest-neighbour step of point-map conversion, at the cost of its matrix product.

Functional-map pipelines (ZoomOut, the point map of a functional map, the descriptor term
of :func:`shapebench.matching.zoomout.pointmap_from_fmap_and_descriptors`) turn every
iteration into one exact Euclidean nearest-neighbour problem: for each row ``x_i`` of
``source`` ``(n, k)``, the row ``y_j`` of ``target`` ``(m, k)`` minimising ``||x_i - y_j||``.
Only the index is wanted, so the kernel here ranks by

``0.5 |y_j|^2 - x_i . y_j``  (the squared distance halved, less the constant ``0.5 |x_i|^2``)

in float32, one block of source rows at a time into one reused buffer sized for the cache
(``block_elements`` numbers, 4 MiB by default): one GEMM of ``[x, 1]`` and ``[-y, 0.5
|y|^2]`` into the buffer (so the halved norms cost no pass of their own) and an
``argmin``, with no ``n x m`` matrix, no ``|x|^2`` term and no clamp. The rows whose
best two float32 scores are within float32's error of each other (a small fraction of the
rows of a FAUST_r ZoomOut step) are re-ranked by distances from differences in float64
(:class:`_Exact`), so the answer is the float64 nearest neighbour, whatever the BLAS, the
block size or the device. Ties go to the lowest target index, as in
:func:`shapebench.matching.nn.nearest_target`.

Kernels (the ``nn_kernel`` parameter of the ZoomOut and functional-map matchers):

``"fused"``
    The kernel above (the default). A part of the embedding that stays the same over
    many calls (ZoomOut's descriptor term) can be a :class:`FixedTerm`, whose scores are
    computed once and added to each block's product (:func:`nearest_indices_with_fixed`);
    given the previous map as a bound, a row is ranked against only its nearest targets
    by the fixed part (:meth:`FixedTerm.candidates`) when no other target can win.
``"blocks"``
    :func:`shapebench.matching.nn.nearest_target`, the general distance blocks (float32
    here, no re-ranking: the kernel of eeec36d), kept so that benchmarks can put the two
    side by side.
``"ivf"``
    Approximate, for large meshes (an inverted file, as in Jegou et al. 2011 and faiss's
    ``IndexIVFFlat``): the targets are split into ``c = sqrt(IVF_PROBES * m)`` cells
    around ``c`` of their own rows (each target in the cell of its nearest centre), and
    each source row is ranked by the fused kernel against the members of the
    ``IVF_PROBES`` cells whose centres are nearest to it (rows grouped by nearest centre,
    one product per group over the union of its rows' cells). Cost ``O(n sqrt(m) k)``
    instead of ``O(n m k)``; below ``IVF_FROM`` source-target pairs it is the exact
    ``"fused"`` kernel. Its error against exact search is measured in
    docs/matching_core.md.
``"cells"``
    Exact, with the work pruned: the source and the target rows are grouped into cells
    (a :class:`CellPartition` the caller makes once and passes with every call: k-means on
    an embedding that holds over many calls, such as ZoomOut's largest basis; without one
    it is the fused kernel), and each group of source rows is ranked against only the
    target cells that the triangle inequality cannot rule out (a cell's centre and radius
    against an upper bound from a first product over the rows' nearest cells). Error
    bounds are carried through every test, so the answer is the fused kernel's; its cost
    depends on how compact the cells are (docs/matching_core.md). With a
    :class:`FixedTerm` (:func:`nearest_indices_with_fixed` given the partition) only the
    changing part is multiplied: the fixed part's scores against the targets and against
    the cells' centres are made once for the partition and added to each product, and a
    cell's centre and radius are those of both parts.

Devices: ``"cpu"`` (numpy), ``"cuda"`` (the same arithmetic in torch on a CUDA device,
blocks of ``block_elements`` on the device), ``"auto"`` (CUDA when torch is importable
and sees a device, else the CPU; torch is imported only for ``"auto"`` and ``"cuda"``).
"""

from __future__ import annotations

import functools
import importlib.util
import logging
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

logger = logging.getLogger(__name__)

KERNELS = ("fused", "blocks", "ivf", "cells")
DEVICES = ("auto", "cpu", "cuda")
#: Numbers in one block of the fused kernel: 2^20 float32 = 4 MiB (measured on 2-core AMD
#: EPYC: 5,000 x 5,000 problems run at 0.8x the time of a plain GEMM + argmin, flat from
#: 2^18 to 2^21).
FUSED_BLOCK_ELEMENTS = 2 ** 20
MIN_BLOCK_ROWS = 64
#: ``"ivf"``: cells each source row is ranked against, and the problem size
#: (``n_source * n_target``) below which it is the exact fused kernel.
IVF_PROBES = 8
IVF_FROM = 10 ** 8
#: ``"cells"``: the problem size below which ZoomOut keeps the fused kernel. Measured on
#: FAUST_r (one thread, 2-core AMD EPYC, 2026-12-25): a sampled run's 2,000 x 2,000 and
#: 2,500 x 2,500 steps are 13 % and 9 % faster fused, its 3,000 x 3,000 steps 7 % faster
#: by cells, and the exact run's 5,000 x 5,000 steps about 30 % (docs/matching_core.md).
CELLS_FROM = 8 * 10 ** 6
#: Largest ``n_source * n_target`` whose :class:`FixedTerm` scores are kept (float32:
#: 256 MiB; a 5,000-vertex pair needs 95 MiB).
FIXED_TERM_MAX_ELEMENTS = 2 ** 26
#: :class:`FixedTerm`: each source row's nearest targets by the fixed part alone that
#: are kept for pruning (:meth:`FixedTerm.candidates`). A one-off count on a FAUST_r
#: diffusionnet ZoomOut pair: from its third step on, every target that can beat a row's
#: current map is among its 32 nearest for 98 % of the rows (64: 99.5-100 %; the median
#: row has 3 such targets); 32 and 64 timed alike on two pairs, 32 a little faster.
FIXED_CANDIDATES = 32
#: Ranking against candidates pays where at least this fraction of the rows settle, with
#: at most this many candidates within their bound on average (a FAUST_r diffusionnet
#: pair: 98 % and about 5 from its third step on; WKS: a third of the rows, about 56, so
#: its steps rank the concatenated embedding), checked on this many rows until a step
#: passes; and only with this many times more targets than candidates.
PRUNE_MIN_SETTLED = 0.8
PRUNE_MAX_CANDIDATES = 16.0
PRUNE_SAMPLE_ROWS = 256
FIXED_CANDIDATES_MIN_TARGETS = 4
#: ``"cells"``: source rows per source cell, target cells per square root of the target
#: count (566 cells for 5,000 targets), and Lloyd steps of the k-means that makes them
#: (chosen by a one-off sweep over 25-400 rows and 3.0-15.0 on a FAUST_r ZoomOut's 24
#: steps, one thread; the kernel's cost against the fused one is measured by
#: tests/benchmarks/test_bench_matching.py -k gemm_bound).
CELL_SOURCE_ROWS = 50
CELL_TARGET_FACTOR = 8.0
CELL_KMEANS_ITERATIONS = 5


@functools.lru_cache(maxsize=1)
def cuda_available() -> bool:
    """Whether torch is installed and sees a CUDA device (torch is imported to ask)."""
    if importlib.util.find_spec("torch") is None:
        return False
    import torch

    return bool(torch.cuda.is_available())


def resolve_device(device: str) -> str:
    """``"auto"`` -> ``"cuda"`` or ``"cpu"``; ``"cuda"`` without a device is an error."""
    if device not in DEVICES:
        raise ValueError(f"unknown device {device!r}; choose from {DEVICES}")
    if device == "auto":
        return "cuda" if cuda_available() else "cpu"
    if device == "cuda" and not cuda_available():
        raise ValueError("device 'cuda' asked for, but torch sees no CUDA device "
                         "(use device = 'auto' or 'cpu')")
    return device


def _rows_per_block(n_target: int, block_elements: int) -> int:
    """Source rows per block: ``block_elements`` numbers, but at least ``MIN_BLOCK_ROWS`` (a
    GEMM of fewer rows runs at half speed: 10-row blocks against 100,000 targets took 2.2x
    the time of 167-row ones)."""
    return int(np.clip(block_elements // max(n_target, 1), MIN_BLOCK_ROWS, 4096))


def _checked_rows(x: np.ndarray, name: str) -> np.ndarray:
    out = np.asarray(x)
    if out.ndim != 2 or out.shape[0] == 0 or out.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (n, k) array, got shape {out.shape}")
    return out


def _as_float32(x: np.ndarray, name: str) -> np.ndarray:
    return _checked_rows(x, name).astype(np.float32, copy=False)


def nearest_indices(source: np.ndarray, target: np.ndarray, kernel: str = "fused",
                    device: str = "cpu", block_elements: int = FUSED_BLOCK_ELEMENTS,
                    partition: CellPartition | None = None) -> np.ndarray:
    """Index of each source row's nearest target row (Euclidean), ``(n_source,) int64``.

    Parameters
    ----------
    source : (n_source, k) float
    target : (n_target, k) float
        Cast to float32 (the embeddings of functional maps are well scaled). The caller
        checks finiteness (a non-finite row ranks arbitrarily).
    kernel : {"fused", "blocks", "ivf", "cells"}
        See the module notes.
    device : {"cpu", "cuda", "auto"}
    block_elements : int
        Numbers per block of the fused kernel.
    partition : CellPartition, optional
        The cells of the ``"cells"`` kernel; without them it is the fused kernel (the same
        answer: cells pay for their k-means only over many calls).
    """
    y = _checked_rows(target, "target embedding")  # as given: near-ties re-ranked in it
    return nearest_indices_columns(source, y.T, kernel, device, block_elements, partition)


def nearest_indices_columns(source: np.ndarray, target_columns: np.ndarray, kernel: str = "fused",
                            device: str = "cpu", block_elements: int = FUSED_BLOCK_ELEMENTS,
                            partition: CellPartition | None = None) -> np.ndarray:
    """:func:`nearest_indices` with the target given as columns, ``(k, n_target)``.

    The layout the fused kernel multiplies by: a caller that builds the target embedding
    as ``C @ Phi^T`` passes it without a transposed copy.
    """
    if kernel not in KERNELS:
        raise ValueError(f"unknown nn_kernel {kernel!r}; choose from {KERNELS}")
    x = _as_float32(source, "source embedding")
    y_t = _as_float32(target_columns, "target embedding")
    if x.shape[1] != y_t.shape[0]:
        raise ValueError(f"embedding dimensions differ: source {x.shape[1]}, target {y_t.shape[0]}")
    where = resolve_device(device)
    if kernel == "blocks" and where == "cpu":
        from shapebench.matching.nn import nearest_target

        return nearest_target(x, y_t.T, "euclidean", dtype=np.float32)[0]
    exact = _Exact(_Part(source, target_columns))
    if where == "cuda":
        return _nearest_torch(x, y_t.T, "cuda", block_elements, exact)
    if kernel == "ivf" and x.shape[0] * y_t.shape[1] >= IVF_FROM:
        return _nearest_ivf(x, y_t, block_elements, exact)
    if kernel == "cells" and partition is not None:
        return _nearest_cells(x, y_t, partition, exact)
    return _nearest_numpy(x, y_t, block_elements, exact)


class _Part(NamedTuple):
    """One part of a concatenated embedding: the source rows ``x`` ``(n, k)`` and the target
    columns ``y_t`` ``(k, m)``, with the error bound of its float32 scores and their
    magnitude per source row (``None``: those of a float32 product, :func:`_product_bound`)."""

    x: np.ndarray
    y_t: np.ndarray
    tolerance: np.ndarray | None = None
    magnitude: np.ndarray | None = None


def _product_bound(x: np.ndarray, y_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(tolerance, magnitude)`` per source row of the float32 scores of one product:
    magnitude ``|x_r| max|y| + max|y|^2 / 2``, tolerance ``2 sqrt(k + 1) eps32`` times it."""
    y_max = float(np.sqrt(np.einsum("ij,ij->j", y_t, y_t).max()))
    magnitude = np.sqrt(np.einsum("ij,ij->i", x, x)) * y_max + 0.5 * y_max ** 2
    return 2.0 * np.sqrt(x.shape[1] + 1) * float(np.finfo(np.float32).eps) * magnitude, magnitude


def _augmented_product(x: np.ndarray, y_t: np.ndarray) -> np.ndarray:
    """``0.5 |y_j|^2 - x_i . y_j`` ``(n, m) float32``: one float32 product of ``[x, 1]``
    and ``[-y, 0.5 |y|^2]`` (the fused kernel's), so its error bound is that of a float32
    product (:func:`_product_bound`; chosen by measurement for a :class:`FixedTerm`: the
    float64 product cost 7 % of a descriptor-term ZoomOut pair)."""
    n, d = x.shape
    x_aug = np.empty((n, d + 1), dtype=np.float32)
    x_aug[:, :d] = x
    x_aug[:, d] = 1.0
    y_aug = np.empty((d + 1, y_t.shape[1]), dtype=np.float32)
    np.negative(y_t, out=y_aug[:d])
    y_aug[d] = 0.5 * np.einsum("ij,ij->j", y_t, y_t)
    return x_aug @ y_aug


class _Exact:
    """The inputs in their own precision, to re-rank the near-ties of the float32 ranking.

    The embedding may come in parts (:class:`_Part`: the columns of one concatenated
    embedding). Row ``r``'s float32 scores ``0.5 |y_j|^2 - x_r . y_j`` are within
    ``tolerance(r)`` of the exact ones: per part of dimension ``k``, ``2 sqrt(k + 1) eps32
    (|x_r| max|y| + max|y|^2 / 2)`` (the halved squared norm is one more term of the
    product's sum) unless the part brings its own bound, summed, plus one rounding of the
    sum (measured on FAUST_r ZoomOut embeddings, k = 30..140: the largest error was 0.38
    of the one-part bound), so when the best two float32 scores are farther apart than
    that, the float32 argmin is the exact one; otherwise the targets within the tolerance
    are ranked by their squared distances computed from differences in float64 (ties: the
    lowest index).
    """

    def __init__(self, *parts: _Part) -> None:
        self.parts = [(np.asarray(part.x), np.asarray(part.y_t)) for part in parts]
        self.tolerance = 0.0
        magnitude = 0.0
        for part, (x, y_t) in zip(parts, self.parts, strict=True):
            own, size = ((part.tolerance, part.magnitude) if part.tolerance is not None
                         else _product_bound(x, y_t))
            self.tolerance = self.tolerance + own
            magnitude = magnitude + size
        if len(self.parts) > 1:  # the sum of the parts' scores, rounded once more
            self.tolerance = self.tolerance + float(np.finfo(np.float32).eps) * magnitude

    def subset(self, rows: np.ndarray, columns: np.ndarray | None) -> _Exact:
        out = object.__new__(_Exact)
        out.parts = [(x[rows], y_t if columns is None else y_t[:, columns])
                     for x, y_t in self.parts]
        out.tolerance = self.tolerance[rows]
        return out

    def resolve(self, scores: np.ndarray, best: np.ndarray, offset: int,
                rows: np.ndarray | None = None, columns: np.ndarray | None = None) -> None:
        """Re-rank, in place, the rows of ``best`` (block rows ``offset + i``, or source rows
        ``rows[i]``) whose best two ``scores`` are within the tolerance; block column ``j``
        is target ``j`` (or ``columns[j]``; ties go to the lowest target index)."""
        at = np.arange(scores.shape[0])
        first = scores[at, best]
        scores[at, best] = np.inf
        second = scores.min(axis=1)
        scores[at, best] = first
        source = np.arange(offset, offset + scores.shape[0]) if rows is None else rows
        tol = self.tolerance[source]
        near = np.flatnonzero(second - first <= tol)
        if near.size == 0:
            return
        # every (row, target) within its row's tolerance, ranked by exact squared distance
        which, candidates = np.nonzero(scores[near] <= (first[near] + tol[near])[:, None])
        targets = candidates if columns is None else columns[candidates]
        d2 = np.zeros(which.size)
        for x, y_t in self.parts:
            diff = (y_t[:, targets].T.astype(np.float64)
                    - x[source[near[which]]].astype(np.float64))
            d2 += np.einsum("ij,ij->i", diff, diff)
        order = np.lexsort((targets, d2, which))  # by row, then distance, then target index
        firsts = order[np.r_[0, np.flatnonzero(np.diff(which[order])) + 1]]
        best[near[which[firsts]]] = candidates[firsts]


def _nearest_numpy(x: np.ndarray, y_t: np.ndarray, block_elements: int,
                   exact: _Exact | None = None, fixed: np.ndarray | None = None) -> np.ndarray:
    """The fused kernel: ``x`` ``(n, k)``, the target as columns ``y_t`` ``(k, m)``; near-ties
    re-ranked by ``exact`` when given; ``fixed`` ``(n, m)`` float32 scores added to every
    row's (a :class:`FixedTerm`'s).

    One product a block: ``0.5 |y|^2 - x . y`` is the product of ``[x, 1]`` and ``[-y,
    0.5 |y|^2]``, so the halved norms cost no pass of their own; the block's ``fixed``
    scores are added to it (chosen by measurement on 5,000 x 5,000 problems: scipy's
    ``sgemm`` writing onto a copy of them, ``beta = 1``, was no faster, and slower
    without them).
    """
    n, k = x.shape
    m = y_t.shape[1]
    x_aug = np.empty((n, k + 1), dtype=np.float32)
    x_aug[:, :k] = x
    x_aug[:, k] = 1.0
    y_aug = np.empty((k + 1, m), dtype=np.float32)
    np.negative(y_t, out=y_aug[:k])
    y_aug[k] = 0.5 * np.einsum("ij,ij->j", y_t, y_t)
    rows = _rows_per_block(m, block_elements)
    buffer = np.empty((min(rows, n), m), dtype=np.float32)
    out = np.empty(n, dtype=np.int64)
    for start in range(0, n, rows):
        stop = min(start + rows, n)
        scores = buffer[:stop - start]
        np.matmul(x_aug[start:stop], y_aug, out=scores)
        if fixed is not None:
            np.add(scores, fixed[start:stop], out=scores)
        best = scores.argmin(axis=1)
        if exact is not None:
            exact.resolve(scores, best, start)
        out[start:stop] = best
    return out


class FixedTerm:
    """The part of a concatenated embedding that every step of a run shares, its scores
    computed once.

    When the nearest neighbour of ``[x_i, a_i]`` among ``[y_j, b_j]`` is asked for again
    and again with ``a`` and ``b`` fixed and only ``x`` and ``y`` changing (the descriptor
    term of ZoomOut's point-map step), the ``a . b`` half of every product is the same
    each time: this holds its scores ``0.5 |b_j|^2 - a_i . b_j`` ``(n, m)`` (one float32
    product), so that a step multiplies only the changing
    part (:func:`nearest_indices_with_fixed`). Their error is that of a float32 product
    (``tolerance``, per source row, :func:`_product_bound`), and near-ties are re-ranked
    from ``a`` and ``b`` themselves.

    Parameters
    ----------
    source : (n, d) float
        ``a``.
    target : (m, d) float
        ``b``.
    """

    def __init__(self, source: np.ndarray, target: np.ndarray) -> None:
        self.source = np.asarray(source, dtype=np.float64)
        self.target = np.ascontiguousarray(target, dtype=np.float64)  # rows, for gathers
        self.target_columns = np.ascontiguousarray(self.target.T)
        a, b_t = self.source, self.target_columns
        if a.ndim != 2 or b_t.ndim != 2 or a.shape[1] != b_t.shape[0] or not a.size or not b_t.size:
            raise ValueError(f"fixed term dimensions differ or are empty: {a.shape} and "
                             f"{b_t.T.shape}")
        self.shape = (a.shape[0], b_t.shape[1])
        self.tolerance, self.magnitude = _product_bound(a, b_t)  # (n,) per row
        self._candidates: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        #: whether the last step ranked against candidates paid (:class:`CandidateCheck`)
        self.pruning = False
        #: ``(partition, _FixedCells)`` of the last partition the ``"cells"`` kernel used
        self._cells: tuple[CellPartition, _FixedCells] | None = None

    @functools.cached_property
    def scores(self) -> np.ndarray:
        """``0.5 |b_j|^2 - a_i . b_j`` ``(n, m) float32``, made on first use (the ``"cells"``
        kernel makes its own, in its cells' order: :func:`_fixed_cells`)."""
        return _augmented_product(self.source, self.target_columns)

    def candidates(self, rows: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Each source row's ``FIXED_CANDIDATES`` nearest targets by the fixed part alone
        (all rows: made once and kept; given ``rows``: made for those).

        Returns
        -------
        targets : (n, count) int64
            The targets of the ``count`` smallest float32 scores of each row.
        distances : (n, count) float64
            Their squared distances ``|a_i - b_j|^2``, from differences in float64 (as
            :class:`_Exact` computes them).
        others : (n,) float64
            A lower bound of every other target's squared distance: the next smallest
            float32 score, lowered by its error bound (``|a_i|^2 + 2 (s - tolerance)``).

        ``None`` when there are no more targets than ``count`` (nothing to prune).
        """
        n, m = self.shape
        count = FIXED_CANDIDATES
        if m <= count:
            return None
        if rows is not None:
            return self._nearest_by_fixed(np.asarray(rows, dtype=np.int64), count)
        if self._candidates is None:
            self._candidates = self._nearest_by_fixed(np.arange(n), count)
        return self._candidates

    def _nearest_by_fixed(self, rows: np.ndarray, count: int
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        m = self.shape[1]
        a, b = self.source[rows], self.target
        targets = np.empty((rows.size, count), dtype=np.int64)
        next_score = np.empty(rows.size)
        block = max(1, FUSED_BLOCK_ELEMENTS // m)
        for start in range(0, rows.size, block):  # argpartition's int64 indices, a block at a time
            scores = self.scores[rows[start:start + block]]
            part = np.argpartition(scores, count, axis=1)
            targets[start:start + block] = part[:, :count]
            next_score[start:start + block] = np.take_along_axis(scores, part[:, count:count + 1],
                                                                 axis=1)[:, 0]
        distances = np.empty((rows.size, count))
        block = max(1, FUSED_BLOCK_ELEMENTS // (count * a.shape[1]))
        for start in range(0, rows.size, block):
            diff = b[targets[start:start + block]] - a[start:start + block, None, :]
            distances[start:start + block] = np.einsum("ijk,ijk->ij", diff, diff)
        others = np.einsum("ij,ij->i", a, a) + 2.0 * (next_score - self.tolerance[rows])
        return targets, distances, others

    @staticmethod
    def fits(n_source: int, n_target: int) -> bool:
        """Whether the scores of an ``n_source x n_target`` problem stay within
        ``FIXED_TERM_MAX_ELEMENTS``."""
        return n_source * n_target <= FIXED_TERM_MAX_ELEMENTS


def nearest_indices_with_fixed(source: np.ndarray, target_columns: np.ndarray, fixed: FixedTerm,
                               block_elements: int = FUSED_BLOCK_ELEMENTS,
                               current: np.ndarray | None = None,
                               partition: CellPartition | None = None) -> np.ndarray:
    """Index of each row of ``[source, fixed.source]``'s nearest row of ``[target,
    fixed.target]`` (Euclidean, exact as the fused kernel: the float64 argmin, ties to the
    lowest index), ``(n_source,) int64``, on the CPU.

    Parameters
    ----------
    source : (n_source, k) float
    target_columns : (k, n_target) float
        The changing part of the embeddings (the target as columns).
    fixed : FixedTerm
        The fixed part, ``(n_source, d)`` and ``(n_target, d)``.
    current : (n_source,) int, optional
        A map whose distances bound each row's nearest (ZoomOut's previous step): the rows
        whose every possible winner is among their :meth:`FixedTerm.candidates` are ranked
        against those only (:func:`_nearest_among_candidates`), the others by the fused
        kernel. The answer is the same.
    partition : CellPartition, optional
        Without ``current``: rank by the ``"cells"`` kernel on these cells, the fixed
        part's scores added to each product of the changing part (the same answer).
    """
    x = _as_float32(source, "source embedding")
    y_t = _as_float32(target_columns, "target embedding")
    if x.shape[1] != y_t.shape[0]:
        raise ValueError(f"embedding dimensions differ: source {x.shape[1]}, target {y_t.shape[0]}")
    if fixed.shape != (x.shape[0], y_t.shape[1]):
        raise ValueError(f"fixed term is {fixed.shape} for a "
                         f"{x.shape[0]} x {y_t.shape[1]} problem")
    exact = _Exact(_Part(source, target_columns),
                   _Part(fixed.source, fixed.target_columns, fixed.tolerance, fixed.magnitude))
    if current is None and partition is not None:
        return _nearest_cells(x, y_t, partition, exact, fixed)
    if current is None or fixed.candidates() is None:
        return _nearest_numpy(x, y_t, block_elements, exact, fixed.scores)
    out = np.empty(x.shape[0], dtype=np.int64)
    rest = _nearest_among_candidates(np.asarray(source, dtype=np.float64),
                                     np.ascontiguousarray(np.asarray(target_columns,
                                                                     dtype=np.float64).T),
                                     fixed, np.asarray(current, dtype=np.int64), out)
    if rest.size:
        out[rest] = _nearest_numpy(x[rest], y_t, block_elements, exact.subset(rest, None),
                                   fixed.scores[rest])
    return out


class CandidateCheck:
    """Whether ranking rows against their :meth:`FixedTerm.candidates` pays at a step,
    counted on a sample of the rows; made once per run.

    It pays when most rows settle with few candidates (a discriminative fixed part, and a
    map near its fixed point): at least ``PRUNE_MIN_SETTLED`` of the rows, with at most
    ``PRUNE_MAX_CANDIDATES`` within their bound on average. They are counted on
    ``PRUNE_SAMPLE_ROWS`` evenly spaced source rows, whose candidates are made for them
    alone (no ``n x m`` product); after a step that paid (``fixed.pruning``), that step's
    own count decides.

    Parameters
    ----------
    descriptors_source, descriptors_target : (n, d) and (m, d) float
        The fixed part.
    """

    def __init__(self, descriptors_source: np.ndarray, descriptors_target: np.ndarray) -> None:
        n, m = len(descriptors_source), len(descriptors_target)
        self.rows = np.unique(np.linspace(0, n - 1, min(n, PRUNE_SAMPLE_ROWS)).round()
                              .astype(np.int64))
        self.term = self.candidates = None
        if m > FIXED_CANDIDATES_MIN_TARGETS * FIXED_CANDIDATES:
            self.term = FixedTerm(np.asarray(descriptors_source)[self.rows], descriptors_target)
            self.candidates = self.term.candidates()

    def pays(self, source: np.ndarray, target: np.ndarray, current: np.ndarray,
             fixed: FixedTerm | None = None, scale: float = 1.0) -> bool:
        """For the changing part's rows ``scale * source`` ``(n, k)`` and ``scale *
        target`` ``(m, k)`` (float64; the scaling of :func:`nearest_indices_with_fixed`)
        and the ``current`` map ``(n,)`` that bounds each row's nearest. Only the sampled
        rows and their current targets are scaled (a step that does not pay makes no
        scaled copy of the embeddings)."""
        if self.candidates is None:
            return False
        if fixed is not None and fixed.pruning:
            return True
        at = current[self.rows]
        settled, mean = _settle_counts(scale * source[self.rows], scale * target[at],
                                       self.term.source, self.term.target[at], self.candidates)
        return settled >= PRUNE_MIN_SETTLED and mean <= PRUNE_MAX_CANDIDATES


def _current_bound(x: np.ndarray, y_current: np.ndarray, a: np.ndarray,
                   b_current: np.ndarray) -> np.ndarray:
    """Each row's squared distance to its current target ``|x - y_p|^2 + |a - b_p|^2``
    (float64 differences; ``y_current``, ``b_current``: the rows of each row's current
    target), raised by a float64 rounding margin: an upper bound of its nearest distance."""
    diff = y_current - x
    spectral = np.einsum("ij,ij->i", diff, diff)
    diff = b_current - a
    return (spectral + np.einsum("ij,ij->i", diff, diff)) * (1.0 + 1e-12)


def _settle_counts(x: np.ndarray, y_current: np.ndarray, a: np.ndarray, b_current: np.ndarray,
                   candidates: tuple[np.ndarray, np.ndarray, np.ndarray] | None
                   ) -> tuple[float, float]:
    """``(settled fraction, mean candidates within the bound per settled row)`` of source
    rows ``x`` and ``a`` with their ``candidates`` (:meth:`FixedTerm.candidates`), each
    row's bound from its current target's rows ``y_current`` and ``b_current``."""
    if candidates is None:
        return 0.0, np.inf
    _, distances, others = candidates
    bound = _current_bound(x, y_current, a, b_current)
    settled = others > bound
    within = (distances[settled] <= bound[settled, None]).sum()
    return float(settled.mean()), float(within / max(1, settled.sum()))


def _nearest_among_candidates(x: np.ndarray, y: np.ndarray, fixed: FixedTerm,
                              current: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Answer, in ``out``, the rows that :meth:`FixedTerm.candidates` settle; return the others.

    ``x`` ``(n, k)`` and ``y`` ``(m, k)`` are the changing part's rows (float64).

    Row ``i``'s nearest target is at most as far as its current target ``p_i``:
    ``u_i = |x_i - y_p|^2 + |a_i - b_p|^2``. Every target ``j`` is at least ``|a_i -
    b_j|^2`` away, so only those with ``|a_i - b_j|^2 <= u_i`` can win; when the fixed
    part's bound for the targets outside row ``i``'s candidates exceeds ``u_i``, they are
    all among its candidates, and the winner is the nearest of them by squared distances
    from differences in float64 (the sums :class:`_Exact` makes; ties: the lowest index).
    """
    targets, distances, others = fixed.candidates()
    bound = _current_bound(x, y[current], fixed.source, fixed.target[current])
    settled = np.flatnonzero(others > bound)
    which, slot = np.nonzero(distances[settled] <= bound[settled, None])
    rows, cand = settled[which], targets[settled[which], slot]
    # the next step prunes again only if this one paid
    fixed.pruning = (settled.size >= PRUNE_MIN_SETTLED * x.shape[0]
                     and rows.size <= PRUNE_MAX_CANDIDATES * max(1, settled.size))
    diff = y[cand] - x[rows]
    d2 = np.einsum("ij,ij->i", diff, diff) + distances[rows, slot]
    if rows.size:  # each settled row's nearest, ties to the lowest index (rows come sorted)
        starts = np.r_[0, np.flatnonzero(np.diff(rows)) + 1]
        best = np.minimum.reduceat(d2, starts)
        group = np.cumsum(np.r_[0, np.diff(rows)] != 0)
        tied = np.where(d2 == best[group], cand, np.iinfo(np.int64).max)
        out[rows[starts]] = np.minimum.reduceat(tied, starts)
    done = np.zeros(x.shape[0], dtype=bool)
    done[rows] = True  # a settled row always has its current target among its candidates
    return np.flatnonzero(~done)


def _nearest_ivf(x: np.ndarray, y_t: np.ndarray, block_elements: int,
                 exact: _Exact | None = None, probes: int = IVF_PROBES) -> np.ndarray:
    """The ``"ivf"`` kernel (module notes): approximate, ``O(n sqrt(m) k)``."""
    n, m = x.shape[0], y_t.shape[1]
    y = np.ascontiguousarray(y_t.T)
    n_cells = int(min(m, max(probes, round(np.sqrt(probes * m)))))
    centre_rows = np.unique(np.linspace(0, m - 1, n_cells).round().astype(np.int64))
    centres_t = np.ascontiguousarray(y[centre_rows].T)
    cell_of = _nearest_numpy(y, centres_t, block_elements)
    order = np.argsort(cell_of, kind="stable")  # members of each cell, in index order
    starts = np.searchsorted(cell_of[order], np.arange(len(centre_rows) + 1))
    probes = min(probes, len(centre_rows))
    half_sq = 0.5 * np.einsum("ij,ij->j", centres_t, centres_t)
    nearest_cells = np.empty((n, probes), dtype=np.int64)
    rows_per = _rows_per_block(len(centre_rows), block_elements)
    for start in range(0, n, rows_per):  # each row's `probes` nearest centres
        scores = half_sq - x[start:start + rows_per] @ centres_t
        top = np.argpartition(scores, probes - 1, axis=1)[:, :probes] if probes < scores.shape[1] \
            else np.broadcast_to(np.arange(scores.shape[1]), scores.shape)
        best = np.take_along_axis(scores, top, axis=1).argmin(axis=1)
        top, at = np.array(top), np.arange(len(top))
        first = top[at, best].copy()
        top[at, best] = top[:, 0]
        top[:, 0] = first
        nearest_cells[start:start + rows_per] = top  # column 0: the nearest
    groups = np.argsort(nearest_cells[:, 0], kind="stable")
    bounds = np.searchsorted(nearest_cells[groups, 0], np.arange(len(centre_rows) + 1))
    out = np.empty(n, dtype=np.int64)
    for g in range(len(centre_rows)):
        rows = groups[bounds[g]:bounds[g + 1]]
        if rows.size == 0:
            continue
        cells = np.unique(nearest_cells[rows])
        members = np.sort(np.concatenate([order[starts[c]:starts[c + 1]] for c in cells]))
        local = _nearest_numpy(x[rows], np.ascontiguousarray(y[members].T), block_elements,
                               None if exact is None else exact.subset(rows, members))
        out[rows] = members[local]
    return out


class CellPartition:
    """Source and target rows grouped into cells of nearby rows, for the ``"cells"`` kernel.

    Lloyd's k-means (``CELL_KMEANS_ITERATIONS`` steps from distinct rows drawn with
    ``seed``; ``n / CELL_SOURCE_ROWS`` source cells, ``CELL_TARGET_FACTOR sqrt(m)`` target
    cells) on an embedding that holds for many calls: for ZoomOut, each
    shape's largest spectral basis, whose cells stay compact in every smaller basis (a
    prefix of coordinates never lengthens a distance) and, up to the near-orthogonal
    functional map, in the pulled-back target embedding too. A coarse partition only costs
    speed, never exactness.

    Parameters
    ----------
    source : (n, k) float
    target : (m, k') float
    seed : int
    labels : callable, optional
        ``labels(rows, n_cells=..., seed=...) -> (n,) int64``, the cells of one side:
        :func:`kmeans_labels` (the default) or a memoised form of it (ZoomOut's, since a
        shape's cells are the same in every pair it is in).

    Attributes
    ----------
    source_groups : list of (g,) int64
        The source rows of each source cell.
    target_order : (m,) int64
        The target rows cell by cell (in index order within a cell).
    target_bounds : (c + 1,) int64
        Cell ``c`` holds ``target_order[target_bounds[c]:target_bounds[c + 1]]``.
    """

    def __init__(self, source: np.ndarray, target: np.ndarray, seed: int = 0,
                 labels: Callable[..., np.ndarray] | None = None) -> None:
        n, m = len(source), len(target)
        cells_of = labels or kmeans_labels
        labels_x = cells_of(source, n_cells=max(1, round(n / CELL_SOURCE_ROWS)), seed=seed)
        labels_y = cells_of(target, n_cells=max(1, round(CELL_TARGET_FACTOR * np.sqrt(m))),
                            seed=seed)
        order = np.argsort(labels_x, kind="stable")
        cuts = np.flatnonzero(np.diff(labels_x[order])) + 1
        self.source_groups = [g for g in np.split(order, cuts) if g.size]
        self.target_order = np.argsort(labels_y, kind="stable")  # members of a cell in index order
        self.target_bounds = np.r_[0, np.cumsum(np.bincount(labels_y))]  # cell c: order[b[c]:b[c+1]]
        self.n_source, self.n_target = n, m


def kmeans_labels(rows: np.ndarray, n_cells: int, seed: int) -> np.ndarray:
    """Cell of every row ``(n,) int64``, cells numbered from 0 without gaps: Lloyd's
    k-means from ``n_cells`` distinct rows drawn with ``seed``, each assignment one fused
    product."""
    data = _as_float32(rows, "cell embedding")
    if n_cells >= len(data):
        return np.arange(len(data))
    centres = data[np.sort(np.random.default_rng(seed).choice(len(data), n_cells, replace=False))]
    for _ in range(CELL_KMEANS_ITERATIONS):
        labels = _nearest_numpy(data, np.ascontiguousarray(centres.T), FUSED_BLOCK_ELEMENTS)
        order = np.argsort(labels, kind="stable")
        counts = np.bincount(labels)
        starts = np.r_[0, np.cumsum(counts)[:-1]][counts > 0]
        sums = np.add.reduceat(data[order], starts, axis=0)  # float32: the cells need not be exact
        centres = (sums / counts[counts > 0, None]).astype(np.float32)
    labels = _nearest_numpy(data, np.ascontiguousarray(centres.T), FUSED_BLOCK_ELEMENTS)
    return np.unique(labels, return_inverse=True)[1]  # empty cells dropped


class _FixedCells(NamedTuple):
    """What the ``"cells"`` kernel needs of a :class:`FixedTerm` on one partition, made once
    for a run (:func:`_fixed_cells`): the fixed part's scores with their source rows in
    the order of the source cells and their targets cell by cell, ``(n, m) float32``;
    against the cells' fixed-part centres ``(n, c) float32`` with that product's
    ``tolerance`` and ``magnitude`` ``(n,)``; the fixed part's squared norm of every source
    row ``(n,)``, and each target's squared distance to its cell's fixed-part centre
    ``(m,)`` (cell by cell), float64."""

    scores: np.ndarray
    centre_scores: np.ndarray
    centre_tolerance: np.ndarray
    centre_magnitude: np.ndarray
    source_sq: np.ndarray
    target_spread: np.ndarray


def _fixed_cells(fixed: FixedTerm, partition: CellPartition) -> _FixedCells:
    """The :class:`_FixedCells` of ``fixed`` on ``partition``, kept on ``fixed`` for the
    partition it was last made for."""
    made = fixed._cells
    if made is not None and made[0] is partition:
        return made[1]
    order, bounds = partition.target_order, partition.target_bounds
    sources = np.concatenate(partition.source_groups)
    grouped = fixed.target[order]  # (m, d) float64, cell by cell
    starts, sizes = bounds[:-1], np.diff(bounds)
    centres = np.add.reduceat(grouped, starts, axis=0) / sizes[:, None]  # (c, d)
    spread = grouped - np.repeat(centres, sizes, axis=0)
    centres_t = np.ascontiguousarray(centres.T)
    tolerance, magnitude = _product_bound(fixed.source, centres_t)
    # the scores in the cells' order: the same product as FixedTerm.scores (its bound)
    scores = _augmented_product(fixed.source[sources], np.ascontiguousarray(grouped.T))
    out = _FixedCells(scores, _augmented_product(fixed.source, centres_t), tolerance, magnitude,
                      np.einsum("ij,ij->i", fixed.source, fixed.source),
                      np.einsum("ij,ij->i", spread, spread))
    fixed._cells = (partition, out)
    return out


def _nearest_cells(x: np.ndarray, y_t: np.ndarray, partition: CellPartition,
                   exact: _Exact, fixed: FixedTerm | None = None) -> np.ndarray:
    """The ``"cells"`` kernel (module notes): exact, each source row ranked against the
    targets of the cells that may hold its nearest neighbour.

    For a group of source rows (a source cell), a first product against the cells of its
    rows' nearest centres gives each row an upper bound ``u`` on its nearest distance (the
    float32 best score plus its error bound); a cell of centre ``c`` and radius ``r`` may
    hold a nearer target only if ``|x - c| - r <= u`` (the triangle inequality; ``|x - c|``
    from float32 scores less their error bound, ``r`` from float64 differences), and the
    group's second product covers every such cell not ranked yet. The exact argmin is
    among the targets ranked, so the near-tie re-ranking of :class:`_Exact` over them (ties
    to the lowest target index) gives the fused kernel's answer.

    With ``fixed`` (a :class:`FixedTerm`, and ``exact`` holding its part too) the
    embedding is ``[x, fixed.source]`` against ``[y, fixed.target]``: only ``x`` and
    ``y`` are multiplied, and the fixed part's scores, against the targets and against
    the cells' centres (:func:`_fixed_cells`, made once for the partition), are added to
    the products; a cell's centre and radius are those of both parts.
    """
    n, k = x.shape
    m = y_t.shape[1]
    if partition.n_source != n or partition.n_target != m:
        raise ValueError(f"cell partition is for {partition.n_source} x {partition.n_target}, "
                         f"the problem is {n} x {m}")
    order, bounds = partition.target_order, partition.target_bounds
    n_cells = len(bounds) - 1
    grouped = np.ascontiguousarray(y_t.T[order])  # (m, k), cell by cell
    half_sq = 0.5 * np.einsum("ij,ij->i", grouped, grouped)
    part = None if fixed is None else _fixed_cells(fixed, partition)
    centres, radius = _cell_spheres(grouped, bounds,
                                    None if part is None else part.target_spread)
    centres_t = np.ascontiguousarray(centres.T)
    # scores 0.5 |c|^2 - x . c against the centres, one product of [x, 1] and [-c, 0.5 |c|^2]
    # a group at a time (no n x c matrix)
    augmented = np.empty((k + 1, n_cells), dtype=np.float32)
    np.negative(centres_t, out=augmented[:k])
    augmented[k] = 0.5 * np.einsum("ij,ij->j", centres_t, centres_t)
    x_aug = np.empty((n, k + 1), dtype=np.float32)
    x_aug[:, :k] = x
    x_aug[:, k] = 1.0
    # a cell may hold a target within u of row x when |x - c| - r <= u, i.e. (with |x - c|^2
    # = 2 score + |x|^2, the score lowered by twice its error bound and float32's rounding
    # of |x|^2) when score <= 0.5 (u^2 - |x|^2) + slack + u r + 0.5 r^2
    centre_tol, centre_size = _product_bound(x, centres_t)
    x64 = x.astype(np.float64)
    x_sq = np.einsum("ij,ij->i", x64, x64)
    if part is not None:  # both parts' centre scores, and their float32 sum's rounding
        x_sq = x_sq + part.source_sq
        centre_tol = (centre_tol + part.centre_tolerance
                      + float(np.finfo(np.float32).eps) * (centre_size + part.centre_magnitude))
    slack = 2.0 * centre_tol + 2.0 * float(np.finfo(np.float32).eps) * x_sq
    half_r_sq = 0.5 * radius * radius
    out = np.empty(n, dtype=np.int64)
    start = 0
    for rows in partition.source_groups:
        xs = x[rows]
        centre_scores = x_aug[rows] @ augmented  # (g, c)
        if part is not None:  # its rows come group by group
            fixed_rows = part.scores[start:start + len(rows)]
            centre_scores += part.centre_scores[rows]
            start += len(rows)
        first = np.unique(centre_scores.argmin(axis=1))
        members = _cell_rows(first, bounds)  # rows of `grouped`
        scores = half_sq[members] - xs @ grouped[members].T
        if part is not None:
            scores += fixed_rows[:, members]
        upper = np.sqrt(np.maximum(2.0 * (scores.min(axis=1) + exact.tolerance[rows])
                                   + x_sq[rows], 0.0)) * (1 + 1e-6) + 1e-12
        level = (0.5 * (upper * upper - x_sq[rows]) + slack[rows]).astype(np.float32)
        bound = level[:, None] + upper.astype(np.float32)[:, None] * radius + half_r_sq
        more = (centre_scores <= bound).any(axis=0)
        more[first] = False
        if more.any():  # the cells not ruled out, beyond the first ones
            extra = _cell_rows(np.flatnonzero(more), bounds)
            members = np.concatenate([members, extra])
            scores_extra = half_sq[extra] - xs @ grouped[extra].T
            if part is not None:
                scores_extra += fixed_rows[:, extra]
            scores = np.hstack([scores, scores_extra])
        local = scores.argmin(axis=1)  # float32 ties: re-ranked below, to the lowest index
        targets = order[members]
        exact.resolve(scores, local, 0, rows, targets)
        out[rows] = targets[local]
    return out


def _cell_spheres(grouped: np.ndarray, bounds: np.ndarray, spread: np.ndarray | None = None,
                  chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Centre ``(c, k) float32`` (the mean of its rows) and radius about it ``(c,) float32``
    (float64 differences, rounded up) of every cell ``c`` of the rows ``grouped`` cell by
    cell (cell ``c``: rows ``bounds[c]:bounds[c + 1]``), ``chunk`` cells at a time. With
    ``spread`` ``(m,)``, each row's squared distance to its cell's centre in other
    coordinates (a fixed part), the radius is that of both parts."""
    n_cells = len(bounds) - 1
    centres = np.empty((n_cells, grouped.shape[1]), dtype=np.float32)
    radius = np.empty(n_cells)
    for c0 in range(0, n_cells, chunk):
        c1 = min(c0 + chunk, n_cells)
        rows = grouped[bounds[c0]:bounds[c1]].astype(np.float64)
        starts, sizes = bounds[c0:c1] - bounds[c0], np.diff(bounds[c0:c1 + 1])
        centres[c0:c1] = np.add.reduceat(rows, starts, axis=0) / sizes[:, None]
        rows -= np.repeat(centres[c0:c1].astype(np.float64), sizes, axis=0)
        squared = np.einsum("ij,ij->i", rows, rows)
        if spread is not None:
            squared += spread[bounds[c0]:bounds[c1]]
        radius[c0:c1] = np.sqrt(np.maximum.reduceat(squared, starts))
    return centres, (radius * (1 + 1e-6) + 1e-12).astype(np.float32)


def _cell_rows(cells: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """The rows ``bounds[c]:bounds[c + 1]`` of every cell ``c`` in ``cells``, concatenated."""
    starts, lengths = bounds[cells], bounds[cells + 1] - bounds[cells]
    offsets = np.cumsum(lengths) - lengths
    return np.arange(lengths.sum()) - np.repeat(offsets - starts, lengths)


def _nearest_torch(x: np.ndarray, y: np.ndarray, device: str, block_elements: int,
                   exact: _Exact | None = None) -> np.ndarray:
    """The fused kernel in torch on ``device`` (float32; ties to the first minimum); the
    rows whose best two scores are near-ties are re-ranked on the CPU by ``exact``."""
    import torch

    with torch.no_grad():
        xt = torch.from_numpy(np.ascontiguousarray(x)).to(device)
        yt = torch.from_numpy(np.ascontiguousarray(y)).to(device)
        half_sq = 0.5 * (yt * yt).sum(dim=1)
        rows = _rows_per_block(yt.shape[0], 16 * block_elements)
        out = np.empty(xt.shape[0], dtype=np.int64)
        tol = None if exact is None else torch.from_numpy(exact.tolerance.astype(np.float32)).to(device)
        for start in range(0, xt.shape[0], rows):
            scores = torch.addmm(half_sq, xt[start:start + rows], yt.T, alpha=-1.0)
            best = scores.argmin(dim=1).cpu().numpy()
            if tol is not None and scores.shape[1] > 1:
                two = torch.topk(scores, 2, dim=1, largest=False).values
                near = torch.nonzero(two[:, 1] - two[:, 0] <= tol[start:start + rows]).ravel()
                if near.numel():  # the few near-ties: re-ranked on the CPU
                    picked = near.cpu().numpy()
                    chosen = best[picked]
                    exact.subset(start + picked, None).resolve(scores[near].cpu().numpy(), chosen, 0)
                    best[picked] = chosen
            out[start:start + len(best)] = best
        return out


def nearest_indices_torch_cpu(source: np.ndarray, target: np.ndarray,
                              block_elements: int = FUSED_BLOCK_ELEMENTS) -> np.ndarray:
    """The torch kernel run on the CPU: the CUDA path's arithmetic, testable without a GPU."""
    x = _as_float32(source, "source embedding")
    y = _as_float32(target, "target embedding")
    return _nearest_torch(x, y, "cpu", block_elements, _Exact(_Part(source, np.asarray(target).T)))
