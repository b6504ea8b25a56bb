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
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from shapebench.matching.nn import DEFAULT_CHUNK, Correspondence, nearest_target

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
                       adjoint: bool = False) -> np.ndarray:
    """Point map ``(n_rows,) int64`` of a functional map ``(k_source, k_target)``.

    The standard step (Ovsjanikov et al. 2012, ZoomOut, pyFM's default): the delta function
    of target vertex ``y`` pulled back by ``C`` has coefficients ``C Phi_Y[y]^T``, so source
    vertex ``i`` goes to the ``y`` whose ``Phi_Y[y, :k_target] @ C^T`` is nearest to
    ``Phi_X[i, :k_source]``. With ``adjoint`` it compares ``Phi_X[i] @ C`` with the rows of
    ``Phi_Y`` instead (the transported source deltas; exact only for an orthogonal ``C``).
    Float32 arithmetic: the embeddings are well scaled.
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
    idx, _ = nearest_target(emb, targets, "euclidean", chunk_size, dtype=np.float32)
    return idx


def _rms(diff: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", diff, diff))))


def _scale(residual: np.ndarray, values: np.ndarray) -> float:
    """RMS of ``residual``; when the current map fits exactly (0), the RMS of the values."""
    return _rms(residual) or _rms(values) or 1.0


def pointmap_from_fmap_and_descriptors(fmap: np.ndarray, evecs_source: np.ndarray,
                                       evecs_target: np.ndarray, descriptors_source: np.ndarray,
                                       descriptors_target: np.ndarray, weight: float,
                                       current: np.ndarray, rows: np.ndarray | None = None,
                                       chunk_size: int | None = DEFAULT_CHUNK) -> np.ndarray:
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
    """
    if weight < 0:
        raise ValueError(f"descriptor weight must be >= 0, got {weight}")
    if weight == 0:
        return pointmap_from_fmap(fmap, evecs_source, evecs_target, rows, chunk_size)
    k_source, k_target = fmap.shape
    _check_k(evecs_source, k_source, "source")
    _check_k(evecs_target, k_target, "target")
    dx = np.asarray(descriptors_source, dtype=np.float64)
    dy = np.asarray(descriptors_target, dtype=np.float64)
    if dx.ndim != 2 or dy.ndim != 2 or dx.shape[1] != dy.shape[1]:
        raise ValueError(f"descriptors must be (n, d) with one d, got {dx.shape} and {dy.shape}")
    if dx.shape[0] != evecs_source.shape[0] or dy.shape[0] != evecs_target.shape[0]:
        raise ValueError(f"descriptors have {dx.shape[0]} and {dy.shape[0]} rows for "
                         f"{evecs_source.shape[0]} and {evecs_target.shape[0]} vertices")
    emb_x = evecs_source[:, :k_source] if rows is None else evecs_source[np.asarray(rows), :k_source]
    if rows is not None:
        dx = dx[np.asarray(rows)]
    emb_y = evecs_target[:, :k_target] @ fmap.T
    current = np.asarray(current, dtype=np.int64)
    if current.shape != (emb_x.shape[0],):
        raise ValueError(f"current map must have shape ({emb_x.shape[0]},), got {current.shape}")
    s_phi = _scale(emb_x - emb_y[current], emb_x)
    s_d = _scale(dx - dy[current], dx)
    lhs = np.hstack([emb_x / s_phi, (weight / s_d) * dx])
    rhs = np.hstack([emb_y / s_phi, (weight / s_d) * dy])
    idx, _ = nearest_target(lhs, rhs, "euclidean", chunk_size, dtype=np.float32)
    return idx


def _pointmap_step(fmap, evecs_source, evecs_target, descriptors_source, descriptors_target,
                   weight: float, current: np.ndarray | None, rows: np.ndarray | None = None
                   ) -> np.ndarray:
    """ZoomOut's point-map step: the standard one for ``weight == 0``, else with the
    descriptor term, its scales set by ``current`` (the previous iteration's map; the
    standard step's map on the first iteration)."""
    if weight == 0:
        return pointmap_from_fmap(fmap, evecs_source, evecs_target, rows)
    if current is None:
        current = pointmap_from_fmap(fmap, evecs_source, evecs_target, rows)
    return pointmap_from_fmap_and_descriptors(fmap, evecs_source, evecs_target,
                                              descriptors_source, descriptors_target, weight,
                                              current, rows)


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
            descriptor_weight: float = 0.0) -> ZoomOutResult:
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
        Run the iterations on this many source vertices (uniform sample, ``seed``), as
        Melzi et al. do for speed; the final map covers all source vertices.
    progress : bool
        Show a tqdm bar over the iterations.
    bijective : bool
        Bidirectional step (the bijectivity term of Ren et al. 2021, "Discrete optimization
        for shape matching", in its simplest form): each iteration also computes the map
        ``T': Y -> X`` from ``C^T`` (the inverse of an orthogonal ``C``) and averages the
        pull-back of ``T`` with the adjoint (transpose) of the pull-back of ``T'``, so a map
        that sends two regions of ``X`` onto one of ``Y`` (a partial left-right flip) is
        pulled towards a bijection. Needs all vertices (no ``n_samples``).
    mass_target : (n_target,) float, optional
        Least-squares weights on the target, used by ``bijective``.
    descriptors_source, descriptors_target : (n, d) float, optional
        Descriptors for the point-map step's descriptor term (needed when
        ``descriptor_weight > 0``).
    descriptor_weight : float
        Relative weight of that term (:func:`pointmap_from_fmap_and_descriptors`; each of
        its scales is set by the map of the previous iteration). 0, the default, is the
        standard ZoomOut of Melzi et al.
    """
    if bijective and n_samples is not None:
        raise ValueError("bijective ZoomOut runs on all vertices: leave n_samples unset")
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
    n_source = evecs_source.shape[0]
    rows = None
    if n_samples is not None and n_samples < n_source:
        rows = np.sort(np.random.default_rng(seed).choice(n_source, n_samples, replace=False))
    if fmap is None:
        pm = np.asarray(point_map, dtype=np.int64)
        if pm.shape != (n_source,):
            raise ValueError(f"point_map must have shape ({n_source},), got {pm.shape}")
        C = fmap_from_pointmap(pm if rows is None else pm[rows], evecs_source, evecs_target,
                               k_start, k_start, mass_source, rows)
    else:
        C = np.asarray(fmap, dtype=np.float64)
        if C.shape != (k_start, k_start):
            raise ValueError(f"fmap must be ({k_start}, {k_start}), got {C.shape}")
    sizes = list(range(k_start + step, k_end + 1, step))
    if k_end > k_start and (not sizes or sizes[-1] != k_end):
        sizes.append(k_end)
    w = float(descriptor_weight)
    dx, dy = descriptors_source, descriptors_target
    pm_rows = inverse = None
    for k in tqdm(sizes, desc="zoomout", leave=False, disable=not progress):
        pm_rows = _pointmap_step(C, evecs_source, evecs_target, dx, dy, w, pm_rows, rows)
        C_next = fmap_from_pointmap(pm_rows, evecs_source, evecs_target, k, k, mass_source, rows)
        if bijective:
            inverse = _pointmap_step(C.T, evecs_target, evecs_source, dy, dx, w, inverse)
            C_next = 0.5 * (C_next + fmap_from_pointmap(inverse, evecs_target, evecs_source, k, k,
                                                        mass_target).T)
        C = C_next
    final = _pointmap_step(C, evecs_source, evecs_target, dx, dy, w,
                           pm_rows if rows is None else None)
    return ZoomOutResult(final, C, (k_start, *sizes))


def correspondence_from_fmap(fmap: np.ndarray, evecs_source: np.ndarray, evecs_target: np.ndarray,
                             matcher: str, params: dict, point_map: np.ndarray | None = None
                             ) -> Correspondence:
    """A dense :class:`Correspondence` of a functional map (its point map unless given).

    ``confidence`` is ``-`` the distance between the source vertex's and its target's
    spectral embeddings (the quantity the point-map step minimises).
    """
    if point_map is None:
        point_map = pointmap_from_fmap(fmap, evecs_source, evecs_target)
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
