"""Functional maps from descriptors, refined by ZoomOut (Melzi et al. 2019).

Beyond the paper: a third matcher showing how much each descriptor gains from a modern
refinement. Notation: source ``X`` (``n_x`` vertices), target ``Y``; ``Phi_X`` ``(n_x, k)``
and ``Phi_Y`` are Laplace-Beltrami eigenvectors (M-orthonormal, from
:func:`shapebench.geometry.spectrum.compute_spectrum`).

A point map ``T: X -> Y`` (``point_map[i]`` = target vertex of source vertex ``i``) pulls
functions on ``Y`` back to ``X``; in the eigenbases that pull-back is the functional map
``C`` ``(k_x, k_y)`` with ``Phi_X C ~= Phi_Y[T]``:

- :func:`fmap_from_pointmap`: ``C = argmin sum_i m_i ||Phi_X[i] C - Phi_Y[T(i)]||^2``
  (mass-weighted least squares; ``= Phi_X^T M_X Phi_Y[T]`` for the full orthonormal basis).
- :func:`pointmap_from_fmap`: ``T(i)`` = the target vertex ``y`` whose pulled-back delta
  ``Phi_Y[y] C^T`` is nearest to ``Phi_X[i]`` (the standard step).
- The descriptor functional map that starts ZoomOut is in :mod:`shapebench.matching.fmap`.
- :func:`zoomout`: alternate point map and functional map while growing the basis from
  ``k_start`` to ``k_end`` by ``step``.
- :func:`pointmap_from_fmap_and_descriptors`: the point-map step with a descriptor term
  (``descriptor_weight`` of :func:`zoomout`), for descriptors precise enough that the
  spectral step alone loses their detail.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse

from shapebench.geometry.bars import bar
from shapebench.matching.fmap import cached_operators
from shapebench.matching.nn import DEFAULT_CHUNK, Correspondence, nearest_target
from shapebench.matching.nn_kernels import (
    CELLS_FROM,
    CandidateCheck,
    CellPartition,
    FixedTerm,
    kmeans_labels,
    nearest_indices,
    nearest_indices_columns,
    nearest_indices_with_fixed,
    resolve_device,
)

logger = logging.getLogger(__name__)


def _check_k(evecs: np.ndarray, k: int, name: str) -> None:
    if not 1 <= k <= evecs.shape[1]:
        raise ValueError(f"{name}: asked for {k} eigenvectors, {evecs.shape[1]} available")


def fmap_from_pointmap(point_map: np.ndarray, evecs_source: np.ndarray,
                       evecs_target: np.ndarray, k_source: int, k_target: int | None = None,
                       mass_source: np.ndarray | None = None,
                       rows: np.ndarray | None = None) -> np.ndarray:
    """Functional map ``(k_source, k_target)`` of a point map.

    Parameters
    ----------
    point_map : (n_rows,) int
        Target vertex of each source vertex in ``rows`` (all source vertices by default).
    evecs_source : (n_source, >= k_source) float
    evecs_target : (n_target, >= k_target) float
    k_source, k_target : int
        Basis sizes (``k_target`` defaults to ``k_source``).
    mass_source : (n_source,) float, optional
        Least-squares weights (the lumped mass); uniform when omitted.
    rows : (n_rows,) int, optional
        Source vertices the map is given on (a subsample, for speed).
    """
    k_target = k_source if k_target is None else k_target
    _check_k(evecs_source, k_source, "source")
    _check_k(evecs_target, k_target, "target")
    point_map = np.asarray(point_map, dtype=np.int64)
    rows = np.arange(evecs_source.shape[0]) if rows is None else np.asarray(rows, np.int64)
    if point_map.shape != rows.shape:
        raise ValueError(f"point map has {point_map.size} entries for {rows.size} rows")
    if mass_source is not None and rows.size == evecs_source.shape[0]:
        # all rows, M-orthonormal basis: the weighted least squares is a projection
        mass = np.asarray(mass_source)[rows]
        return (evecs_source[rows, :k_source] * mass[:, None]).T @ evecs_target[point_map, :k_target]
    w = np.ones(rows.size) if mass_source is None else np.asarray(mass_source)[rows]
    sw = np.sqrt(w)[:, None]
    lhs = sw * evecs_source[rows, :k_source]
    rhs = sw * evecs_target[point_map, :k_target]
    C, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return C


def pointmap_from_fmap(fmap: np.ndarray, evecs_source: np.ndarray, evecs_target: np.ndarray,
                       rows: np.ndarray | None = None, chunk_size: int | None = DEFAULT_CHUNK,
                       adjoint: bool = False, nn_kernel: str = "fused", device: str = "cpu"
                       ) -> np.ndarray:
    """Point map ``(n_rows,) int64`` of a functional map ``(k_source, k_target)``.

    The standard step (Ovsjanikov et al. 2012, ZoomOut, pyFM's default): the delta function
    of target vertex ``y`` pulled back by ``C`` has coefficients ``C Phi_Y[y]^T``, so source
    vertex ``i`` goes to the ``y`` whose ``Phi_Y[y, :k_target] @ C^T`` is nearest to
    ``Phi_X[i, :k_source]``. With ``adjoint`` it compares ``Phi_X[i] @ C`` with the rows of
    ``Phi_Y`` instead (the transported source deltas; exact only for an orthogonal ``C``).
    Float32 arithmetic (the embeddings are well scaled), by the nearest-neighbour kernel
    ``nn_kernel`` on ``device`` (:mod:`shapebench.matching.nn_kernels`; ``chunk_size`` is
    the rows per block of the ``"blocks"`` kernel).
    """
    k_source, k_target = fmap.shape
    _check_k(evecs_source, k_source, "source")
    _check_k(evecs_target, k_target, "target")
    emb = evecs_source[:, :k_source] if rows is None else evecs_source[np.asarray(rows), :k_source]
    targets = evecs_target[:, :k_target]
    if adjoint:
        emb = emb @ fmap
    else:
        targets = targets @ fmap.T
    if nn_kernel == "blocks" and chunk_size is not None:
        return nearest_target(emb, targets, "euclidean", chunk_size, dtype=np.float32)[0]
    return nearest_indices(emb, targets, nn_kernel, device)


def _rms(diff: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", diff, diff))))


def _scale(residual: np.ndarray, values: np.ndarray) -> float:
    """RMS of ``residual``; when the current map fits exactly (0), the RMS of the values."""
    return _rms(residual) or _rms(values) or 1.0


def _check_descriptor_pair(dx, dy, n_source: int, n_target: int) -> tuple[np.ndarray, np.ndarray]:
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    if dx.ndim != 2 or dy.ndim != 2 or dx.shape[1] != dy.shape[1]:
        raise ValueError(f"descriptors must be (n, d) with one d, got {dx.shape} and {dy.shape}")
    if dx.shape[0] != n_source or dy.shape[0] != n_target:
        raise ValueError(f"descriptors have {dx.shape[0]} and {dy.shape[0]} rows for "
                         f"{n_source} and {n_target} vertices")
    return dx, dy


def pointmap_from_fmap_and_descriptors(fmap: np.ndarray, evecs_source: np.ndarray,
                                       evecs_target: np.ndarray, descriptors_source: np.ndarray,
                                       descriptors_target: np.ndarray, weight: float,
                                       current: np.ndarray, rows: np.ndarray | None = None,
                                       chunk_size: int | None = DEFAULT_CHUNK,
                                       nn_kernel: str = "fused", device: str = "cpu"
                                       ) -> np.ndarray:
    """The point-map step with a descriptor term: ``(n_rows,) int64``.

    Source vertex ``i`` goes to the target vertex ``y`` minimising

    ``||Phi_X[i] - Phi_Y[y] C^T||^2 / s_phi^2 + weight^2 ||d_X[i] - d_Y[y]||^2 / s_d^2``

    where ``s_phi`` and ``s_d`` are the root-mean-square residuals of the two terms under
    the ``current`` map (``s_phi^2 = mean_i ||Phi_X[i] - Phi_Y[current(i)] C^T||^2``, the
    same for the descriptors; a term the current map fits exactly is scaled by the RMS of
    its values instead). Each term is thus measured in units of its own present misfit, so
    the step does not depend on the descriptors' scale, and ``weight`` is the relative
    weight of the descriptors (0: the standard step of :func:`pointmap_from_fmap`).
    Solved exactly as a nearest neighbour in the concatenated embedding ``[Phi / s_phi,
    weight d / s_d]``, the way the discrete solvers of Ren et al. 2021 ("Discrete
    optimization for shape matching") turn map energies into nearest-neighbour problems;
    the descriptor-preservation energy itself is the oldest term of functional maps
    (Ovsjanikov et al. 2012), here kept at full resolution instead of through ``C``.

    Parameters
    ----------
    fmap : (k_source, k_target) float
    evecs_source : (n_source, >= k_source) float
    evecs_target : (n_target, >= k_target) float
    descriptors_source : (n_source, d) float
    descriptors_target : (n_target, d) float
    weight : float
        Relative weight of the descriptor term, >= 0.
    current : (n_rows,) int
        The present target of each source row (sets the two scales).
    rows : (n_rows,) int, optional
        Source vertices to map (all by default).
    nn_kernel, device : str
        The nearest-neighbour kernel (:mod:`shapebench.matching.nn_kernels`).
    """
    if weight < 0:
        raise ValueError(f"descriptor weight must be >= 0, got {weight}")
    if weight == 0:
        return pointmap_from_fmap(fmap, evecs_source, evecs_target, rows, chunk_size,
                                  nn_kernel=nn_kernel, device=device)
    k_source, k_target = fmap.shape
    _check_k(evecs_source, k_source, "source")
    _check_k(evecs_target, k_target, "target")
    dx, dy = _check_descriptor_pair(descriptors_source, descriptors_target,
                                    evecs_source.shape[0], evecs_target.shape[0])
    src_rows = np.arange(evecs_source.shape[0]) if rows is None else np.asarray(rows, np.int64)
    current = np.asarray(current, dtype=np.int64)
    if current.shape != src_rows.shape:
        raise ValueError(f"current map must have shape {src_rows.shape}, got {current.shape}")
    run = _Rows(evecs_source, evecs_target, (k_source, k_target), src_rows, None, None, dx, dy,
                nn_kernel, device)
    return run.step(fmap, weight, current)


def _cell_labels(rows: np.ndarray, n_cells: int, seed: int) -> np.ndarray:
    """The ``"cells"`` kernel's k-means cells of one shape's basis rows
    (:func:`~shapebench.matching.nn_kernels.kmeans_labels`), memoised in the process with
    the operator terms (:func:`~shapebench.matching.fmap.cached_operators`): a shape is in
    many pairs of a cell (the effect through the runner: docs/matching_core.md)."""
    # keyed by the float32 rows the k-means reads (half the bytes to hash)
    return cached_operators("cell labels", kmeans_labels, np.asarray(rows, dtype=np.float32),
                            n_cells=int(n_cells), seed=int(seed))


class _Rows:
    """One ZoomOut run on given source and target rows, its per-run arrays prepared once.

    ``k_end`` is the largest basis size (or ``(k_source, k_target)``); ``rows_source``
    ``(n_r,)`` and ``rows_target`` ``(m_r,)`` (``None``: all vertices) are
    the vertices the point-map steps map from and to; point maps here are local (index
    into ``rows_target``). Holds both bases, the target's also transposed (the columns the
    nearest-neighbour kernel multiplies by) and, for the projection of a point map onto a
    functional map, the mass-weighted source basis (only in float32 when all source rows
    are used: a projection) or, for a subsample of rows, the weighted basis and the Gram
    matrix of the weighted least squares (made on the first fit). ``steps`` is how many
    point-map steps the run takes on these rows (the cells kernel makes its partition for
    several, or for one with ``memoised_cells``: the shapes' cells are memoised, so a
    step of every pair they are in shares their k-means).
    """

    def __init__(self, evecs_source: np.ndarray, evecs_target: np.ndarray, k_end: int | tuple[int, int],
                 rows_source: np.ndarray | None, rows_target: np.ndarray | None,
                 mass_source: np.ndarray | None, descriptors_source: np.ndarray | None,
                 descriptors_target: np.ndarray | None, nn_kernel: str, device: str,
                 regions: np.ndarray | None = None, steps: int = 1,
                 memoised_cells: bool = False, weights: np.ndarray | None = None) -> None:
        n = evecs_source.shape[0]
        # the cells kernel's partition: made on the first step of a run of several steps
        # on these rows (its k-means costs about one full step and serves every step);
        # for a single step only with ``memoised_cells`` (the final full step of a sampled
        # run: its shapes' cells are memoised for the other pairs they are in)
        self.make_cells = steps > 1 or memoised_cells
        kx, ky = (k_end, k_end) if isinstance(k_end, int) else k_end
        self.all_source = rows_source is None or rows_source.size == n
        ex = evecs_source[:, :kx] if rows_source is None else evecs_source[rows_source, :kx]
        ey = evecs_target[:, :ky] if rows_target is None else evecs_target[rows_target, :ky]
        self.phi_x = np.ascontiguousarray(ex, dtype=np.float64)
        self.phi_y = np.ascontiguousarray(ey, dtype=np.float64)
        self.phi_y_t = np.ascontiguousarray(self.phi_y.T)  # (k, m_r)
        self.phi_y32_t = self.phi_y_t.astype(np.float32)
        self.kernel, self.device = nn_kernel, device
        self.weighted = self.weighted32 = self.gram = None
        self.projection = mass_source is not None and (self.all_source or regions is not None)
        if self.projection and regions is not None:
            # each sample stands for its region: the projection of the map extended from
            # the samples to their regions, sum_v M_v Phi_X[v] per region (s_x, k); with
            # weights, v's mass spread over its samples (regions (n, p), weights (n, p))
            near = np.asarray(regions).reshape(n, -1)
            share = np.ones(near.shape) if weights is None else np.asarray(weights)
            members = scipy.sparse.csr_matrix(
                ((share * np.asarray(mass_source, dtype=np.float64)[:, None]).ravel(),
                 (near.ravel(), np.repeat(np.arange(n), near.shape[1]))),
                shape=(len(rows_source), n))  # (s_x, n): w_vj M_v in the row of v's j-th sample
            self.weighted32 = (members @ evecs_source[:, :kx]).astype(np.float32)
        elif self.projection:
            # all rows, M-orthonormal basis: the weighted least squares is a projection
            mass = np.asarray(mass_source, dtype=np.float64)
            # only its float32 copy is kept (the float64 one is n x k of memory for nothing)
            self.weighted32 = (self.phi_x * (mass if rows_source is None else mass[rows_source])
                               [:, None]).astype(np.float32)
        else:
            self.weights = (np.ones(self.phi_x.shape[0]) if mass_source is None else
                            np.asarray(mass_source, dtype=np.float64)[
                                rows_source if rows_source is not None else slice(None)])
        self.dx = self.dy = self.fixed = self.partition = self.check = None
        self.unpaid = 0
        if descriptors_source is not None and descriptors_target is not None:
            self.dx = np.asarray(descriptors_source if rows_source is None
                                 else descriptors_source[rows_source], dtype=np.float64)
            self.dy = np.asarray(descriptors_target if rows_target is None
                                 else descriptors_target[rows_target], dtype=np.float64)

    def fit(self, point_map: np.ndarray, k: int) -> np.ndarray:
        """Functional map ``(k, k)`` of a local point map: the mass-weighted least squares
        (for all source rows the projection ``Phi_X^T M Phi_Y[T]``, summed in float32)."""
        if self.projection:
            gathered = self.phi_y32_t[:k, point_map]  # (k, n_r)
            return (gathered @ self.weighted32[:, :k]).T.astype(np.float64)
        if self.gram is None:  # (k_end, k_end); its leading blocks serve every k < k_end
            # made on the first fit: a run's final full step (sampled ZoomOut) never fits
            self.weighted = self.phi_x * self.weights[:, None]
            self.gram = self.weighted.T @ self.phi_x
        rhs = self.weighted[:, :k].T @ self.phi_y[point_map, :k]
        try:
            factor = scipy.linalg.cho_factor(self.gram[:k, :k])
            return scipy.linalg.cho_solve(factor, rhs)
        except np.linalg.LinAlgError:
            return np.linalg.lstsq(self.gram[:k, :k], rhs, rcond=None)[0]

    def step(self, fmap: np.ndarray, weight: float, current: np.ndarray | None,
             scales: tuple[float, float] | None = None) -> np.ndarray:
        """ZoomOut's point-map step (local indices): the standard one for ``weight == 0``,
        else with the descriptor term, scaled by the residuals of ``current`` (computed by
        the standard step when ``None``) or by given ``scales``."""
        kx, ky = fmap.shape
        if weight == 0:  # the pull-back C Phi_Y^T, as columns (float64: near-ties re-ranked)
            cells = self.cells()  # first: its k-means does not overlap the step's arrays
            columns = fmap @ self.phi_y_t[:ky]
            return nearest_indices_columns(self.phi_x[:, :kx], columns, self.kernel, self.device,
                                           partition=cells)
        if scales is None:
            if current is None:  # the standard step's map sets the scales (and bounds below)
                current = self.step(fmap, 0.0, None)
            scales = self.scales(fmap, current)
        s_phi, s_d = scales
        emb_y = self.phi_y[:, :ky] @ fmap.T
        if current is not None and self.keeps_fixed_term():
            # [Phi t, d] with t = s_d / (weight s_phi): the same argmin. The current map
            # bounds each row's nearest; where that leaves most rows few targets by
            # descriptor (FixedTerm.candidates), they are ranked against those alone
            t = s_d / (weight * s_phi)
            if self.check is None:
                self.check = CandidateCheck(self.dx, self.dy)
            if self.check.pays(self.phi_x[:, :kx], emb_y, current, self.fixed, scale=t):
                x, y = self.phi_x[:, :kx] * t, emb_y * t
                return nearest_indices_with_fixed(x, y.T, self.fixed_term(), current=current)
            self.unpaid += 1
            cells = self.cells() if self.unpaid >= 2 else None
            if cells is not None:
                # from the second step the candidates do not pay (WKS's, the triplet CNN's
                # descriptors: every step; diffusionnet's: the first alone), the cells
                # kernel with the descriptors' scores kept for the run (made once: a step
                # multiplies k columns, not k + d)
                x, y = self.phi_x[:, :kx] * t, emb_y * t
                return nearest_indices_with_fixed(x, y.T, self.fixed_term(), partition=cells)
        lhs = np.hstack([self.phi_x[:, :kx] / s_phi, (weight / s_d) * self.dx])
        rhs = np.hstack([emb_y / s_phi, (weight / s_d) * self.dy])
        return nearest_indices(lhs, rhs, self.kernel, self.device, partition=self.cells())

    def cells(self) -> CellPartition | None:
        """The ``"cells"`` kernel's partition of both row sets, made from the largest bases
        on the first step of a run of several steps (``steps``) and kept for its later
        steps (``None`` for a single step without ``memoised_cells``, and for the other
        kernels)."""
        if self.kernel != "cells" or not self.make_cells \
                or resolve_device(self.device) != "cpu" \
                or self.phi_x.shape[0] * self.phi_y.shape[0] < CELLS_FROM:
            return None
        if self.partition is None:
            self.partition = CellPartition(self.phi_x, self.phi_y, labels=_cell_labels)
        return self.partition

    def fixed_term(self) -> FixedTerm | None:
        """The descriptors' scores (:class:`shapebench.matching.nn_kernels.FixedTerm`),
        made on the first step that uses it and kept for the run (``None`` where
        :meth:`keeps_fixed_term` is false). A step whose rows are ranked against their
        candidates uses it; so does, with the ``"cells"`` kernel, every step after the
        first on which the candidates do not pay (its scores against the cells made once,
        each step multiplying the ``k`` spectral columns only: docs/matching_core.md). The
        first such step ranks the concatenated embedding (a descriptor whose candidates
        pay from the next step on, diffusionnet's, never makes the cells' scores)."""
        if self.fixed is None and self.keeps_fixed_term():
            self.fixed = FixedTerm(self.dx, self.dy)
        return self.fixed

    def keeps_fixed_term(self) -> bool:
        """Whether the descriptor steps may use a :class:`FixedTerm` (its scores fit in
        memory, on the CPU, for the exact kernels)."""
        return (self.kernel in ("fused", "cells") and resolve_device(self.device) == "cpu"
                and FixedTerm.fits(self.dx.shape[0], self.dy.shape[0]))

    def scales(self, fmap: np.ndarray, current: np.ndarray | None) -> tuple[float, float]:
        """``(s_phi, s_d)``: the RMS residuals of the two terms under ``current``."""
        kx, ky = fmap.shape
        if current is None:
            current = self.step(fmap, 0.0, None)
        emb_x = self.phi_x[:, :kx]
        emb_y_current = self.phi_y[current, :ky] @ fmap.T
        return (_scale(emb_x - emb_y_current, emb_x),
                _scale(self.dx - self.dy[current], self.dx))


@dataclass(frozen=True)
class SampleLevel:
    """The samples of the sampled ZoomOut iterations up to basis size ``k_last``
    (:func:`zoomout`'s ``sample_levels``).

    Attributes
    ----------
    k_last : int
        The largest basis size fitted on these samples.
    samples_source : (s_x,) int
        Source vertices the iterations map from.
    samples_target : (s_y,) int, optional
        Target vertices they map onto (``None``: all target vertices).
    regions : (n_source,) or (n_source, p) int, optional
        Each source vertex's sample, an index into ``samples_source``, or its ``p``
        samples (:func:`zoomout`'s ``sample_regions``).
    weights : (n_source, p) float, optional
        With 2-D ``regions``: each vertex's share of each of its samples
        (:func:`zoomout`'s ``sample_weights``).
    """

    k_last: int
    samples_source: np.ndarray | None
    samples_target: np.ndarray | None = None
    regions: np.ndarray | None = None
    weights: np.ndarray | None = None


@dataclass(frozen=True)
class ZoomOutResult:
    """Output of :func:`zoomout`.

    Attributes
    ----------
    point_map : (n_source,) int64
        Final target vertex of every source vertex.
    fmap : (k_end, k_end) float64
        Final functional map.
    sizes : tuple of int
        Basis sizes visited.
    """

    point_map: np.ndarray
    fmap: np.ndarray
    sizes: tuple[int, ...]


def zoomout(evecs_source: np.ndarray, evecs_target: np.ndarray, k_start: int, k_end: int,
            step: int = 5, fmap: np.ndarray | None = None, point_map: np.ndarray | None = None,
            mass_source: np.ndarray | None = None, n_samples: int | None = None,
            seed: int = 0, progress: bool = True, bijective: bool = False,
            mass_target: np.ndarray | None = None, descriptors_source: np.ndarray | None = None,
            descriptors_target: np.ndarray | None = None,
            descriptor_weight: float = 0.0, samples_source: np.ndarray | None = None,
            samples_target: np.ndarray | None = None, nn_kernel: str = "cells",
            device: str = "cpu", sample_regions: np.ndarray | None = None,
            sample_levels: Sequence[SampleLevel] | None = None,
            sample_weights: np.ndarray | None = None) -> ZoomOutResult:
    """ZoomOut refinement from an initial functional map or point map.

    Parameters
    ----------
    evecs_source : (n_source, >= k_end) float
    evecs_target : (n_target, >= k_end) float
    k_start, k_end : int
        First and last basis sizes (the same on both shapes).
    step : int
        Basis growth per iteration (the last step is shortened to land on ``k_end``).
    fmap : (k_start, k_start) float, optional
        Initial functional map; give this or ``point_map``.
    point_map : (n_source,) int, optional
        Initial point map (e.g. descriptor nearest neighbours).
    mass_source : (n_source,) float, optional
        Least-squares weights (recommended: the spectrum's mass).
    n_samples : int, optional
        Run the iterations on this many source vertices (uniform sample, ``seed``), mapped
        onto all target vertices; the final map covers all source vertices.
    progress : bool
        Show a tqdm bar over the iterations.
    bijective : bool
        Bidirectional step (the bijectivity term of Ren et al. 2021, "Discrete optimization
        for shape matching", in its simplest form): each iteration also computes the map
        ``T': Y -> X`` from ``C^T`` (the inverse of an orthogonal ``C``) and averages the
        pull-back of ``T`` with the adjoint (transpose) of the pull-back of ``T'``, so a map
        that sends two regions of ``X`` onto one of ``Y`` (a partial left-right flip) is
        pulled towards a bijection. Needs all vertices (no ``n_samples`` or samples).
    mass_target : (n_target,) float, optional
        Least-squares weights on the target, used by ``bijective``.
    descriptors_source, descriptors_target : (n, d) float, optional
        Descriptors for the point-map step's descriptor term (needed when
        ``descriptor_weight > 0``).
    descriptor_weight : float
        Relative weight of that term (:func:`pointmap_from_fmap_and_descriptors`; each of
        its scales is set by the map of the previous iteration). 0, the default, is the
        standard ZoomOut of Melzi et al.
    samples_source, samples_target : (s_x,) and (s_y,) int, optional
        Sampled ZoomOut. With both, the fast variant of Melzi et al.: every iteration maps
        the source samples onto the target samples only (and fits each functional map by
        weighted least squares on them); with ``samples_source`` alone, the source samples
        onto all target vertices. One full point-map step, all source vertices onto all
        target vertices, gives the final map; with the descriptor term its two scales are
        those of the last sampled map. Typically farthest-point samples
        (:func:`shapebench.geometry.sampling.farthest_points`).
    sample_regions : (n_source,) int, optional
        With ``samples_source`` and ``mass_source``: each source vertex's sample (an
        index into ``samples_source``; e.g. its nearest, a Voronoi region). Every
        functional map of the sampled iterations is then the mass-weighted projection of
        the map extended from each sample to its region, ``sum_v M_v Phi_X[v] Phi_Y[T(s_v)]``
        (Magnet and Ovsjanikov 2023, "Scalable and efficient functional map computations
        on dense meshes", with a piecewise-constant extension), instead of the least
        squares on the samples alone. ``(n_source, p)``: each vertex's ``p`` samples,
        its mass shared among them by ``sample_weights``.
    sample_weights : (n_source, p) float, optional
        With 2-D ``sample_regions``: each vertex's share of each of its samples, rows
        non-negative and summing to 1 (a partition of unity, e.g.
        :func:`shapebench.geometry.sampling.sample_partition_of_unity`). The projection
        is then ``sum_v M_v Phi_X[v] sum_j w_vj Phi_Y[T(s_vj)]``: the map extended
        smoothly from the samples.
    sample_levels : sequence of SampleLevel, optional
        Sampled ZoomOut whose samples grow with the basis: each :class:`SampleLevel` gives
        the samples (and regions) of the sizes up to its ``k_last`` and above the previous
        level's (``k_last`` increasing, the last at least ``k_end``). Instead of
        ``samples_source``, ``samples_target``, ``sample_regions`` and
        ``sample_weights``, which are the one level ``SampleLevel(k_end, samples_source,
        samples_target, sample_regions, sample_weights)``. A
        small basis is resolved by fewer samples than a large one, and a step's cost grows
        with the square of their number (docs/matching_core.md).
    nn_kernel, device : str
        The nearest-neighbour kernel of every point-map step and where it runs
        (:mod:`shapebench.matching.nn_kernels`: ``"cells"``, the default, prunes every
        step of a run of several with cells of each shape's largest basis; ``"fused"``,
        ``"blocks"`` or ``"ivf"``; ``"cpu"``, ``"cuda"`` or ``"auto"``).
    """
    if sample_levels is not None and (samples_source is not None or samples_target is not None
                                      or sample_regions is not None
                                      or sample_weights is not None):
        raise ValueError("give sample_levels or samples_source/samples_target/sample_regions, "
                         "not both")
    if sample_levels is None and samples_source is not None:
        sample_levels = [SampleLevel(k_end, samples_source, samples_target, sample_regions,
                                     sample_weights)]
    elif sample_levels is None and sample_weights is not None:
        raise ValueError("sample_weights needs samples_source and sample_regions")
    elif sample_levels is None and (samples_target is not None or sample_regions is not None):
        raise ValueError("samples_target needs samples_source" if sample_regions is None
                         else "sample_regions needs samples_source and mass_source")
    sampled = bool(sample_levels)
    if sampled and n_samples is not None:
        raise ValueError("give n_samples or samples_source/samples_target, not both")
    if bijective and (n_samples is not None or sampled):
        raise ValueError("bijective ZoomOut runs on all vertices: leave n_samples and the "
                         "samples unset")
    if (fmap is None) == (point_map is None):
        raise ValueError("give exactly one of fmap and point_map")
    if descriptor_weight and (descriptors_source is None or descriptors_target is None):
        raise ValueError("descriptor_weight > 0 needs descriptors_source and descriptors_target")
    if not 1 <= k_start <= k_end:
        raise ValueError(f"need 1 <= k_start <= k_end, got {k_start}, {k_end}")
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    _check_k(evecs_source, k_end, "source")
    _check_k(evecs_target, k_end, "target")
    n_source, n_target = evecs_source.shape[0], evecs_target.shape[0]
    w = float(descriptor_weight)
    dx = dy = None
    if w:
        dx, dy = _check_descriptor_pair(descriptors_source, descriptors_target, n_source, n_target)
    if sampled:
        levels = _check_levels(sample_levels, n_source, n_target, k_end, mass_source)
    elif n_samples is not None and n_samples < n_source:
        rows = np.sort(np.random.default_rng(seed).choice(n_source, n_samples, replace=False))
        levels = [SampleLevel(k_end, rows)]
    else:
        levels = [SampleLevel(k_end, None)]
    runs: dict[int, _Rows] = {}
    rows_x = levels[0].samples_source
    sizes = zoomout_sizes(k_start, k_end, step)
    level_of = [next(i for i, lv in enumerate(levels) if k <= lv.k_last) for k in sizes]
    steps_at = [level_of.count(i) for i in range(len(levels))]  # point-map steps a level
    if not sampled and rows_x is None:
        steps_at[-1] += 1  # the final step, on the last size's rows

    def rows_of(level: int) -> _Rows:  # made when a size first needs them
        if level not in runs:
            lv = levels[level]
            runs[level] = _Rows(evecs_source, evecs_target, k_end, lv.samples_source,
                                lv.samples_target, mass_source, dx, dy, nn_kernel, device,
                                lv.regions, steps=steps_at[level], weights=lv.weights)
        return runs[level]

    if fmap is None:
        pm = np.asarray(point_map, dtype=np.int64)
        if pm.shape != (n_source,):
            raise ValueError(f"point_map must have shape ({n_source},), got {pm.shape}")
        C = fmap_from_pointmap(pm if rows_x is None else pm[rows_x], evecs_source, evecs_target,
                               k_start, k_start, mass_source, rows_x)
    else:
        C = np.asarray(fmap, dtype=np.float64)
        if C.shape != (k_start, k_start):
            raise ValueError(f"fmap must be ({k_start}, {k_start}), got {C.shape}")
    bwd = (_Rows(evecs_target, evecs_source, k_end, None, None, mass_target, dy, dx,
                 nn_kernel, device, steps=len(sizes)) if bijective else None)
    pm_rows = inverse = None
    level, fwd = 0, None
    for k, at in zip(bar(sizes, desc="zoomout", leave=False, enabled=progress), level_of,
                     strict=True):
        if at != level:  # the samples of a larger basis (local maps anew)
            level, pm_rows = at, None
        fwd = rows_of(level)
        pm_rows = fwd.step(C, w, pm_rows)
        C_next = fwd.fit(pm_rows, k)
        if bwd is not None:
            inverse = bwd.step(C.T, w, inverse)
            C_next = 0.5 * (C_next + bwd.fit(inverse, k).T)
        C = C_next
    fwd = fwd or rows_of(level)
    if not sampled and rows_x is None:
        final = fwd.step(C, w, pm_rows)
    else:
        scales = fwd.scales(C, None) if (w and sampled) else None
        # the final full step with the cells of each shape's largest basis (memoised: a
        # shape's k-means is paid once in a cell of pairs; docs/matching_core.md, item 2)
        full = _Rows(evecs_source, evecs_target, k_end, None, None, None, dx, dy, nn_kernel,
                     device, memoised_cells=True)
        final = full.step(C, w, None, scales)
    return ZoomOutResult(final, C, (k_start, *sizes))


def zoomout_sizes(k_start: int, k_end: int, step: int) -> list[int]:
    """The basis sizes :func:`zoomout` fits after ``k_start``: ``k_start + step``, ... by
    ``step``, the last shortened to land on ``k_end`` (empty when they are equal)."""
    sizes = list(range(k_start + step, k_end + 1, step))
    if k_end > k_start and (not sizes or sizes[-1] != k_end):
        sizes.append(k_end)
    return sizes


def _check_levels(levels: Sequence[SampleLevel], n_source: int, n_target: int, k_end: int,
                  mass_source: np.ndarray | None) -> list[SampleLevel]:
    """The levels with their samples checked (vertex indices, no repeats) and their regions
    (indices into the level's source samples)."""
    out, previous = [], 0
    for i, lv in enumerate(levels):
        name = "" if len(levels) == 1 else f"sample_levels[{i}]: "
        if lv.samples_source is None:
            raise ValueError(f"{name}samples_source is needed")
        if int(lv.k_last) <= previous:
            raise ValueError(f"{name}k_last must grow from level to level, got {lv.k_last} "
                             f"after {previous}")
        previous = int(lv.k_last)
        rows_x = _check_samples(lv.samples_source, n_source, name + "samples_source")
        rows_y = (None if lv.samples_target is None
                  else _check_samples(lv.samples_target, n_target, name + "samples_target"))
        regions, weights = lv.regions, lv.weights
        if regions is not None:
            if mass_source is None:
                raise ValueError(f"{name}sample_regions needs samples_source and mass_source")
            regions = np.asarray(regions, dtype=np.int64)
            if regions.ndim not in (1, 2) or regions.shape[0] != n_source or regions.size == 0 \
                    or regions.min() < 0 or regions.max() >= len(rows_x):
                raise ValueError(f"{name}sample_regions must be ({n_source},) or ({n_source}, "
                                 f"p) indices into the {len(rows_x)} source samples")
            weights = _check_weights(weights, regions, name)
        elif weights is not None:
            raise ValueError(f"{name}sample_weights needs sample_regions")
        out.append(SampleLevel(int(lv.k_last), rows_x, rows_y, regions, weights))
    if previous < k_end:
        raise ValueError(f"the last sample level ends at k = {previous}, before k_end = {k_end}")
    return out


def _check_weights(weights: np.ndarray | None, regions: np.ndarray, name: str
                   ) -> np.ndarray | None:
    """The shares of 2-D regions: ``(n, p)``, non-negative, each row summing to 1."""
    if regions.ndim == 1:
        if weights is not None:
            raise ValueError(f"{name}sample_weights needs 2-D sample_regions (each vertex's "
                             f"samples), got regions of shape {regions.shape}")
        return None
    if weights is None:
        raise ValueError(f"{name}2-D sample_regions need sample_weights")
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != regions.shape:
        raise ValueError(f"{name}sample_weights must have the shape of sample_regions, "
                         f"{regions.shape}, got {weights.shape}")
    if not np.all(weights >= 0) or not np.allclose(weights.sum(axis=1), 1.0, atol=1e-9):
        raise ValueError(f"{name}sample_weights must be non-negative with rows summing to 1")
    return weights


def _check_samples(samples: np.ndarray, n_vertices: int, name: str) -> np.ndarray:
    out = np.asarray(samples, dtype=np.int64).ravel()
    if out.size == 0 or out.min() < 0 or out.max() >= n_vertices:
        raise ValueError(f"{name} must be vertex indices in [0, {n_vertices}), got "
                         f"{out.size} of them in [{out.min() if out.size else '-'}, "
                         f"{out.max() if out.size else '-'}]")
    if np.unique(out).size != out.size:
        raise ValueError(f"{name} has repeated vertices")
    return out


def correspondence_from_fmap(fmap: np.ndarray, evecs_source: np.ndarray, evecs_target: np.ndarray,
                             matcher: str, params: dict, point_map: np.ndarray | None = None,
                             nn_kernel: str = "fused", device: str = "cpu") -> Correspondence:
    """A dense :class:`Correspondence` of a functional map (its point map unless given).

    ``confidence`` is ``-`` the distance between the source vertex's and its target's
    spectral embeddings (the quantity the point-map step minimises).
    """
    if point_map is None:
        point_map = pointmap_from_fmap(fmap, evecs_source, evecs_target, nn_kernel=nn_kernel,
                                       device=device)
    kx, ky = fmap.shape
    diff = evecs_source[:, :kx] - evecs_target[point_map, :ky] @ fmap.T
    dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
    return Correspondence(np.arange(evecs_source.shape[0], dtype=np.int64),
                          np.asarray(point_map, dtype=np.int64), -dist, matcher, dict(params))


def zoomout_match(spectrum_source, spectrum_target, descriptors_source: np.ndarray,
                  descriptors_target: np.ndarray, k_start: int = 30, k_end: int = 100,
                  step: int = 5, n_samples: int | None = None, seed: int = 0,
                  shape_source=None, shape_target=None, **fmap_params) -> Correspondence:
    """Descriptor functional map at ``k_start`` refined by ZoomOut (thin wrapper).

    Parameters
    ----------
    spectrum_source, spectrum_target : shapebench.geometry.spectrum.Spectrum
        Need at least ``k_end`` eigenpairs.
    descriptors_source : (n_source, d) float
    descriptors_target : (n_target, d) float
    k_start, k_end, step, n_samples, seed
        See :func:`zoomout`.
    shape_source, shape_target : Shape, optional
        For the orientation term of the functional map (skipped without them).
    **fmap_params
        Weights etc. of :func:`shapebench.matching.fmap.fmap_from_descriptors`.
    """
    from shapebench.matching.fmap import fmap_from_descriptors

    C0 = fmap_from_descriptors(spectrum_source, spectrum_target, descriptors_source,
                               descriptors_target, k_start, shape_source=shape_source,
                               shape_target=shape_target, **fmap_params)
    result = zoomout(spectrum_source.evecs, spectrum_target.evecs, k_start, k_end, step, fmap=C0,
                     mass_source=spectrum_source.mass, n_samples=n_samples, seed=seed,
                     progress=False)
    params = {"k_start": k_start, "k_end": k_end, "step": step, "n_samples": n_samples,
              **fmap_params}
    return correspondence_from_fmap(result.fmap, spectrum_source.evecs, spectrum_target.evecs,
                                    "zoomout", params, point_map=result.point_map)
