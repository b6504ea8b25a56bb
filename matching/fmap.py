"""Functional maps from descriptors, as the literature computes them.

Notation: source ``X`` (``n_x`` vertices), target ``Y``; ``Phi_X`` ``(n_x, k_x)`` and
``Phi_Y`` are Laplace-Beltrami eigenvectors, M-orthonormal (``Phi^T M Phi = I``). The
functional map ``C`` ``(k_x, k_y)`` is the pull-back of the point map ``T: X -> Y`` in the
eigenbases: a function ``g = Phi_Y b`` on ``Y`` goes to ``g o T ~= Phi_X C b`` on ``X``.

:func:`fmap_from_descriptors` minimises, over ``C``, the weighted sum of

``descriptors``  ``||C B - A||^2`` (Ovsjanikov et al. 2012): ``A = Phi_X^T M_X F_X``,
    ``B = Phi_Y^T M_Y F_Y``, the descriptors' spectral coefficients, each descriptor
    column scaled to unit ``L2(M)`` norm first;
``laplacian``  ``sum_ij mask_ij C_ij^2``, Laplacian commutativity. ``mask = (mu_j -
    lambda_i)^2`` is ``||C L_Y - L_X C||^2`` itself (``"squared"``); the default
    ``"resolvent"`` mask of Ren et al. 2019 (``|r(lambda_i) - r(mu_j)|^2`` with
    ``r(t) = 1 / (t^gamma - i)``) is bounded and has the same zeros. Eigenvalues are
    multiplied by their shape's area (scale-free) and then divided by the largest of
    both spectra;
``commutativity``  ``sum_d ||C D_Y^d - D_X^d C||^2`` (Nogneng & Ovsjanikov 2017):
    ``D^d = Phi^T M diag(f_d) Phi`` is multiplication by descriptor ``d`` in the reduced
    basis; a map that preserves ``f_d`` commutes with it;
``orientation``  ``sum_d ||C G_Y^d - G_X^d C||^2`` (Ren et al. 2018): ``G^d g = <n x grad
    f_d, grad g>``, the operator that changes sign under a reflection, so the term
    separates a map from its left-right mirror image.

Each term is divided by its canonical scale, the normalisation of pyFM 1.3
(``pyFM.optimize.weights.canonical_taus``; definitions read from its documentation), so
that its weight is dimensionless and only the ratios of the weights matter. With ``m =
min(k_x, k_y)`` and ``p_eff = (tr G)^2 / ||G||_F^2`` (``G = F^T F`` of the coefficients
without the constant mode, the effective number of independent descriptors, averaged
over both shapes):

* descriptors: ``m ||B_{1:}||^2 / (k_y p_eff)`` (the constant mode left out);
* laplacian: ``m sum(mask) / (k_x k_y)``;
* commutativity: ``m T / (k_x k_y p_eff)`` with ``T = sum_d k_x ||D_Y^d||^2 + k_y
  ||D_X^d||^2 - 2 tr D_Y^d tr D_X^d``, the trace of the term's Hessian;
* orientation: the same without the cross term (the operators are skew).

A degenerate term (scale 0) is left unscaled. All four terms are
quadratic in ``C``: the minimiser solves one ``(k_x k_y)``-square symmetric positive
definite linear system (Cholesky; a least-squares solve if it is singular). That is the
exact global optimum, not an iterate, so "did the solver converge" has a definite answer.

The operator terms' large products (:func:`multiplication_operators`,
:func:`orientation_operators`: ``n k^2 p`` and ``2 F k^2 p`` flops) run in float32 by
default, their chunks summed in float64: the operators agree with float64 ones to about
1e-6 relative, and the 190 FAUST_r test maps of WKS + fmap+zoomout and of the seed-0
diffusionnet + fmap+zoomout-desc cell were the same file for file (docs/matching_core.md).
``dtype=np.float64`` gives the float64 products (the tests of the definitions).
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import DTypeLike

from shapebench.matching.nn import as_descriptors

logger = logging.getLogger(__name__)

LAPLACIAN_MASKS = ("resolvent", "squared")
#: Elements of the largest temporary of the operator terms, ``(rows, k * k)``: meshes whose
#: ``n * k * k`` is larger are summed in row chunks of this size (128 MiB of float64), so
#: that memory stays flat in the mesh size (one chunk: the single product, as before).
OPERATOR_CHUNK_ELEMENTS = 2 ** 24
#: Elements of the ``(faces, k, p)`` temporary of :func:`orientation_operators` per chunk
#: (2^20: 8 MiB of float64, cache-sized; measured fastest on 2-core AMD EPYC).
ORIENTATION_CHUNK_ELEMENTS = 2 ** 20


#: Bytes of reduced operators kept in this process (:func:`cached_operators`): a cell's
#: shapes appear in many pairs, and a shape's operators depend on its arrays alone.
OPERATOR_CACHE_BYTES = 256 * 2 ** 20
_OPERATORS: OrderedDict[tuple, Any] = OrderedDict()  # arrays or tuples of arrays


def _digest(array: np.ndarray) -> str:
    """The memo key of one array: dtype, shape and a SHA-1 of its bytes (a content address,
    as git's; SHA-1 runs in the CPU's SHA instructions where it has them: 2.4x blake2b's
    speed on a 5,000 x 140 float64 basis on 2-core AMD EPYC, and a pair of a cell hashes
    its two shapes' arrays, about 20 MB, once per matcher)."""
    data = np.ascontiguousarray(array)
    return f"{data.dtype.str}{data.shape}" + hashlib.sha1(data.view(np.uint8),
                                                          usedforsecurity=False).hexdigest()


def cached_operators(kind: str, compute: Callable[..., Any], *arrays: np.ndarray,
                     digest: Callable[[np.ndarray], str] = _digest, **options) -> Any:
    """``compute(*arrays, **options)``, memoised in this process by the arrays' contents.

    The operator terms of a shape (:func:`multiplication_operators`,
    :func:`orientation_operators`) depend only on its mesh, basis, mass and descriptors,
    so the pairs of a cell that share a shape compute them once per worker. Least recently
    used entries are dropped beyond ``OPERATOR_CACHE_BYTES``; the result, an array or a
    tuple of arrays, is read-only. ``digest`` hashes one array (a caller that passes the
    same arrays to several calls gives one that remembers them: :func:`memo_digest`).
    """
    key = (kind, *(digest(a) for a in arrays), tuple(sorted(options.items())))
    if key in _OPERATORS:
        _OPERATORS.move_to_end(key)
        return _OPERATORS[key]
    value = compute(*arrays, **options)
    for part in _parts(value):
        part.setflags(write=False)
    _OPERATORS[key] = value
    while sum(part.nbytes for v in _OPERATORS.values() for part in _parts(v)) \
            > OPERATOR_CACHE_BYTES and len(_OPERATORS) > 1:
        _OPERATORS.popitem(last=False)
    return value


def _parts(value: np.ndarray | tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    return value if isinstance(value, tuple) else (value,)


def memo_digest() -> Callable[[np.ndarray], str]:
    """:func:`_digest` that hashes each array object once (it keeps them alive meanwhile):
    for the operator terms of one functional map, whose calls share arrays."""
    seen: dict[int, tuple[np.ndarray, str]] = {}

    def digest(array: np.ndarray) -> str:
        if id(array) not in seen:
            seen[id(array)] = (array, _digest(array))
        return seen[id(array)][1]

    return digest


def clear_operator_cache() -> None:
    """Forget the memoised operators (benchmarks of a cold pair call this)."""
    _OPERATORS.clear()


def _row_chunks(n_rows: int, k: int) -> list[slice]:
    step = max(1, OPERATOR_CHUNK_ELEMENTS // max(1, k * k))
    return [slice(start, min(start + step, n_rows)) for start in range(0, n_rows, step)]


# -- reduced-basis quantities ------------------------------------------------------------
def unit_columns(values: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Columns of ``values`` ``(n, p)`` scaled to unit ``L2(M)`` norm (zero columns stay 0)."""
    norm = np.sqrt(np.asarray(mass) @ values ** 2)
    return np.divide(values, norm, out=np.zeros_like(values), where=norm > 0)


def prepare_descriptors(descriptors: np.ndarray, mass: np.ndarray, step: int = 1) -> np.ndarray:
    """The descriptor columns the functional map uses: every ``step``-th, unit ``L2(M)`` norm.

    Returns ``(n_vertices, ceil(d / step)) float64``.
    """
    if step < 1:
        raise ValueError(f"descriptor step must be >= 1, got {step}")
    values = as_descriptors(descriptors, "descriptors")[:, ::step]
    return unit_columns(values, np.asarray(mass, dtype=np.float64))


def spectral_coefficients(evecs: np.ndarray, mass: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``Phi^T M values``: ``(k, p)`` coefficients of ``p`` functions ``(n, p)``."""
    return evecs.T @ (np.asarray(mass)[:, None] * values)


def multiplication_operators(evecs: np.ndarray, mass: np.ndarray, values: np.ndarray,
                             dtype: DTypeLike = np.float32) -> np.ndarray:
    """``D^d = Phi^T M diag(f_d) Phi`` for each column ``f_d`` of ``values``: ``(p, k, k)``.

    Each ``D^d`` is symmetric: only the ``k (k + 1) / 2`` entries ``i <= j`` are summed
    (one ``(pairs, n) x (n, p)`` product, its factors and product in ``dtype``, row chunks
    summed in float64), then mirrored. float32 (the default) is 2x faster than float64
    (5K vertices, k = 30, 100 columns) and agrees with it to about 1e-6 relative; the maps
    of the FAUST_r pairs are the same (module notes).
    """
    n, k = evecs.shape
    weighted = (np.asarray(mass)[:, None] * evecs).astype(dtype, copy=False)  # (n, k)
    basis = np.asarray(evecs).astype(dtype, copy=False)
    columns = np.asarray(values).astype(dtype, copy=False)
    upper_i, upper_j = np.triu_indices(k)
    flat = np.zeros((upper_i.size, values.shape[1]))
    for rows in _row_chunks(n, k):  # (rows, k k) at a time: memory flat in n
        flat += (weighted[rows][:, upper_i] * basis[rows][:, upper_j]).T @ columns[rows]
    ops = np.empty((values.shape[1], k, k))
    ops[:, upper_i, upper_j] = flat.T
    ops[:, upper_j, upper_i] = flat.T
    return ops


def face_gradients(vertices: np.ndarray, faces: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Gradients of piecewise-linear functions, constant per face: ``(n_faces, 3, m)``.

    ``values`` is ``(n_vertices, m)``. On a triangle with unit normal ``n``, area ``a``
    and edges ``e_i`` opposite vertex ``i`` (counter-clockwise),
    ``grad g = sum_i g_i (n x e_i) / (2 a)``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    twice_area = np.linalg.norm(cross, axis=1)
    normal = np.divide(cross, twice_area[:, None], out=np.zeros_like(cross),
                       where=twice_area[:, None] > 0)
    inv = np.divide(1.0, twice_area, out=np.zeros_like(twice_area), where=twice_area > 0)
    out = np.zeros((f.shape[0], 3, values.shape[1]))
    for i, edge in enumerate((p2 - p1, p0 - p2, p1 - p0)):
        rot = np.cross(normal, edge) * inv[:, None]  # (F, 3)
        out += rot[:, :, None] * values[f[:, i]][:, None, :]
    return out


def orientation_operators(vertices: np.ndarray, faces: np.ndarray, evecs: np.ndarray,
                          mass: np.ndarray, values: np.ndarray, reversing: bool = False,
                          dtype: DTypeLike = np.float32) -> np.ndarray:
    """``G^d = Phi^T M O_d Phi``, ``O_d g = <n x grad f_d, grad g>``, per column: ``(p, k, k)``.

    ``O_d g`` is computed per face and carried to the vertices by the lumped mass (each
    face gives a third of its area to each of its vertices), so ``(Phi^T M O_d Phi)_ij =
    sum_faces (a / 3) (sum of Phi_i over the face's vertices) <n x grad f_d, grad Phi_j>``.
    ``reversing`` flips the sign (for maps that reverse orientation).

    On a face with unit normal ``n``, area ``a`` and edges ``e_v`` opposite vertex ``v``,
    ``grad g = sum_v g_v R_v`` with ``R_v = n x e_v / (2 a)`` (:func:`face_gradients`), and
    ``n x grad f = -sum_v f_v e_v / (2 a)`` (``n x (n x e) = -e`` in the face's plane). So
    ``T[F, j, d] = <n x grad f_d, grad Phi_j>`` is one ``(k, 3) x (3, p)`` product per face
    and ``G = spread^T T`` one ``(k, F) x (F, k p)`` product (``2 F k^2 p`` flops), faces a
    chunk at a time. The face geometry is float64; ``T`` and the product are in ``dtype``
    (float32 by default: 1.9x faster, about 1e-6 relative to float64), chunks summed in
    float64.
    """
    v = np.asarray(vertices, dtype=np.float64)
    faces_all = np.asarray(faces, dtype=np.int64)
    k, p = evecs.shape[1], values.shape[1]
    flat = np.zeros((k, k * p))
    chunk_faces = max(1, ORIENTATION_CHUNK_ELEMENTS // max(1, k * p))
    for start in range(0, faces_all.shape[0], chunk_faces):
        f = faces_all[start:start + chunk_faces]
        p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        cross = np.cross(p1 - p0, p2 - p0)
        twice_area = np.linalg.norm(cross, axis=1)
        normal = np.divide(cross, twice_area[:, None], out=np.zeros_like(cross),
                           where=twice_area[:, None] > 0)
        inv = np.divide(1.0, twice_area, out=np.zeros_like(twice_area), where=twice_area > 0)
        edges = np.stack([p2 - p1, p0 - p2, p1 - p0], axis=2) * inv[:, None, None]  # [F, c, v]
        grad_t = np.cross(normal[:, :, None], edges, axis=1)  # [F, c, v] = R_v
        phi = evecs[f]  # (F, 3, k)
        grad_basis = np.matmul(grad_t, phi).astype(dtype, copy=False)  # (F, 3, k)
        rotated = np.matmul(-edges, values[f]).astype(dtype, copy=False)  # (F, 3, p)
        T = np.matmul(grad_basis.transpose(0, 2, 1), rotated)  # (F, k, p)
        spread = ((twice_area / 6.0)[:, None] * phi.sum(axis=1)).astype(dtype, copy=False)
        flat += spread.T @ T.reshape(f.shape[0], k * p)
    ops = flat.reshape(k, k, p).transpose(2, 0, 1)
    return -ops if reversing else ops


def laplacian_mask(evals_source: np.ndarray, evals_target: np.ndarray, kind: str = "resolvent",
                   gamma: float = 0.5) -> np.ndarray:
    """Penalty ``(k_x, k_y)`` on each entry of ``C`` for Laplacian commutativity (module notes).

    Both spectra are divided by the largest absolute eigenvalue among them first.
    """
    if kind not in LAPLACIAN_MASKS:
        raise ValueError(f"laplacian mask must be one of {LAPLACIAN_MASKS}, got {kind!r}")
    lx = np.abs(np.asarray(evals_source, dtype=np.float64))
    ly = np.abs(np.asarray(evals_target, dtype=np.float64))
    scale = max(float(lx.max()), float(ly.max()), 1e-300)
    lx, ly = lx / scale, ly / scale
    if kind == "squared":
        return (ly[None, :] - lx[:, None]) ** 2
    rx, ry = 1.0 / (lx ** gamma - 1j), 1.0 / (ly ** gamma - 1j)
    return np.abs(rx[:, None] - ry[None, :]) ** 2


# -- the solver -------------------------------------------------------------------------
def _hessian(B: np.ndarray, mask: np.ndarray, descriptor_weight: float, laplacian_weight: float,
             families: Sequence[tuple[float, np.ndarray, np.ndarray]]) -> np.ndarray:
    """Hessian ``(k_x k_y)^2`` of the energy in row-major ``vec(C)``, assembled in place.

    ``descriptor_weight ||C B - A||^2`` gives ``I (x) B B^T``; ``laplacian_weight`` the
    diagonal of ``mask``; each family ``(weight, Gx (p, k_x, k_x), Gy (p, k_y, k_y))`` of
    ``weight sum_d ||C Gy_d - Gx_d C||^2``, with ``K_d = I (x) Gy_d^T - Gx_d (x) I``:
    ``sum_d K_d^T K_d = I (x) sum Gy Gy^T + sum Gx^T Gx (x) I - sum (Gx (x) Gy + Gx^T (x)
    Gy^T)``. The ``I (x) .`` and ``. (x) I`` parts of all terms are summed first and added
    to the blocks they touch, and the cross terms of every family come from one product,
    so no ``(k_x k_y)^2`` matrix is made but the result.
    """
    kx, ky = mask.shape
    left = descriptor_weight * (B @ B.T)  # (k_y, k_y): I (x) left
    right = np.zeros((kx, kx))  # right (x) I
    hess = np.zeros((kx * ky, kx * ky))
    if families:
        gx = np.concatenate([w * ops_x for w, ops_x, _ in families])  # weights on one side
        gy = np.concatenate([ops_y for _, _, ops_y in families])
        for w, ops_x, ops_y in families:
            left += w * np.einsum("dij,dlj->il", ops_y, ops_y)  # sum Gy Gy^T
            right += w * np.einsum("dji,djl->il", ops_x, ops_x)  # sum Gx^T Gx
        # [(i, k), (j, l)] = sum_d w_d Gx_d[i, k] Gy_d[j, l], then to [(i, j), (k, l)]
        cross = gx.reshape(len(gx), kx * kx).T @ gy.reshape(len(gy), ky * ky)
        np.negative(cross.reshape(kx, kx, ky, ky).transpose(0, 2, 1, 3),
                    out=hess.reshape(kx, ky, kx, ky))
        hess += hess.T  # - cross - cross^T
    blocks = hess.reshape(kx, ky, kx, ky)  # [i, j, k, l] = hess[(i, j), (k, l)]
    blocks[np.arange(kx), :, np.arange(kx), :] += left
    blocks[:, np.arange(ky), :, np.arange(ky)] += right
    hess.flat[::kx * ky + 1] += laplacian_weight * mask.ravel()
    return hess


def effective_descriptor_count(*coefficients: np.ndarray) -> float:
    """``p_eff = (tr G)^2 / ||G||_F^2`` with ``G = F_{1:}^T F_{1:}``, averaged over shapes.

    Parameters
    ----------
    *coefficients : (k, p) float
        Spectral coefficients of the descriptors; the first row (constant mode) is left
        out. ``p_eff`` is ``p`` for orthogonal descriptors of equal energy and 1 for
        ``p`` copies of one descriptor.
    """
    values = []
    for F in coefficients:
        gram = F[1:].T @ F[1:]
        denom = float(np.sum(gram ** 2))
        values.append(float(np.trace(gram)) ** 2 / denom if denom > 0 else 1.0)
    return float(np.mean(values)) if values else 1.0


def canonical_scales(coeffs_source: np.ndarray, coeffs_target: np.ndarray, mask: np.ndarray,
                     operators: Sequence[tuple[np.ndarray, np.ndarray]] = (),
                     skew_operators: Sequence[int] = ()) -> tuple[float, ...]:
    """Canonical scale of each term (module notes): descriptors, laplacian, then one per
    family of ``operators``; 0 for a degenerate term (left unscaled by the solver)."""
    A, B = coeffs_source, coeffs_target
    kx, ky = A.shape[0], B.shape[0]
    n, m = kx * ky, min(kx, ky)
    p_eff = max(effective_descriptor_count(A, B), 1e-12)
    scales = [m * float(np.sum(B[1:] ** 2)) / ky / p_eff, m * float(np.sum(mask)) / n]
    for t, (ops_x, ops_y) in enumerate(operators):
        positive = ky * float(np.sum(ops_x ** 2)) + kx * float(np.sum(ops_y ** 2))
        cross = 0.0 if t in skew_operators else 2.0 * float(
            np.sum(np.trace(ops_x, axis1=1, axis2=2) * np.trace(ops_y, axis1=1, axis2=2)))
        total = positive - cross
        scales.append(m * total / n / p_eff if total > 1e-12 * positive else 0.0)
    return tuple(scales)


def solve_fmap(coeffs_source: np.ndarray, coeffs_target: np.ndarray, mask: np.ndarray,
               operators: Sequence[tuple[np.ndarray, np.ndarray]] = (),
               weights: Sequence[float] = (1.0,), laplacian_weight: float = 1e-1,
               skew_operators: Sequence[int] | None = None) -> np.ndarray:
    """Exact minimiser ``C`` ``(k_x, k_y)`` of the functional-map energy (module notes).

    Parameters
    ----------
    coeffs_source : (k_x, p) float
        ``A``, the source descriptors' coefficients.
    coeffs_target : (k_y, p) float
        ``B``.
    mask : (k_x, k_y) float
        Laplacian-commutativity penalty (:func:`laplacian_mask`).
    operators : sequence of ((p_t, k_x, k_x), (p_t, k_y, k_y)) pairs
        Operators ``C`` must commute with, one family per term (multiplication,
        orientation), each with its weight in ``weights``.
    weights : sequence of float
        ``weights[0]`` for the descriptor term, then one per family of ``operators``.
    laplacian_weight : float
    skew_operators : sequence of int, optional
        Indices into ``operators`` of the skew-symmetric families (orientation): their
        canonical scale leaves out the cross term (module notes).

    Returns
    -------
    (k_x, k_y) float64
    """
    A = np.asarray(coeffs_source, dtype=np.float64)
    B = np.asarray(coeffs_target, dtype=np.float64)
    kx, ky = A.shape[0], B.shape[0]
    if mask.shape != (kx, ky):
        raise ValueError(f"mask is {mask.shape}, expected {(kx, ky)}")
    if len(weights) != 1 + len(operators):
        raise ValueError(f"{len(weights)} weights for {1 + len(operators)} terms")
    scales = canonical_scales(A, B, mask, operators, skew_operators or ())

    def factor(weight: float, tau: float) -> float:  # a term's weight over its scale
        return weight / tau if tau > 0 else weight

    families = [(factor(w, tau), np.asarray(ops_x, dtype=np.float64),
                 np.asarray(ops_y, dtype=np.float64))
                for w, (ops_x, ops_y), tau in zip(weights[1:], operators, scales[2:], strict=True)
                if w]
    hess = _hessian(B, mask, factor(weights[0], scales[0]),
                    factor(laplacian_weight, scales[1]), families)
    rhs = factor(weights[0], scales[0]) * (A @ B.T).ravel()
    try:
        c = scipy.linalg.solve(hess, rhs, assume_a="pos")
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
        logger.warning("functional-map system is singular; using a least-squares solve")
        c = scipy.linalg.lstsq(hess, rhs)[0]
    return c.reshape(kx, ky)


def fmap_energy(C: np.ndarray, coeffs_source: np.ndarray, coeffs_target: np.ndarray,
                mask: np.ndarray, operators: Sequence[tuple[np.ndarray, np.ndarray]] = ()
                ) -> dict[str, float]:
    """The unweighted terms of the energy at ``C`` (for tests and diagnostics)."""
    out = {"descriptors": float(np.sum((C @ coeffs_target - coeffs_source) ** 2)),
           "laplacian": float(np.sum(mask * C ** 2))}
    for t, (ops_x, ops_y) in enumerate(operators):
        out[f"operators{t}"] = float(sum(np.sum((C @ gy - gx @ C) ** 2)
                                         for gx, gy in zip(ops_x, ops_y, strict=True)))
    return out


def fmap_from_descriptors(spectrum_source, spectrum_target, descriptors_source: np.ndarray,
                          descriptors_target: np.ndarray, k: int = 30,
                          k_target: int | None = None, descriptor_weight: float = 1.0,
                          laplacian_weight: float = 1e-1, commutativity_weight: float = 1.0,
                          orientation_weight: float = 1.0, laplacian: str = "resolvent",
                          descriptor_step: int = 1, shape_source=None, shape_target=None,
                          orientation_reversing: bool = False) -> np.ndarray:
    """Functional map ``(k, k_target)`` from descriptors (module notes for the energy).

    Parameters
    ----------
    spectrum_source, spectrum_target : shapebench.geometry.spectrum.Spectrum
        At least ``k`` (``k_target``) eigenpairs each.
    descriptors_source : (n_source, d) float
    descriptors_target : (n_target, d) float
    k, k_target : int
        Basis sizes (``k_target`` defaults to ``k``).
    descriptor_weight, laplacian_weight, commutativity_weight, orientation_weight : float
        Term weights (only their ratios matter). The defaults are those of pyFM's
        standard pipeline (``w_descr=1, w_lap=0.1, w_dcomm=1, w_orient=1``).
    laplacian : {"resolvent", "squared"}
        Laplacian-commutativity mask.
    descriptor_step : int
        Use every ``descriptor_step``-th descriptor column.
    shape_source, shape_target : Shape, optional
        Needed for the orientation term (its operators use face normals and gradients);
        the term is skipped without them or with ``orientation_weight = 0``.
    orientation_reversing : bool
        Look for an orientation-reversing map instead.
    """
    k_target = k if k_target is None else int(k_target)
    for spec, kk, name in ((spectrum_source, k, "source"), (spectrum_target, k_target, "target")):
        if not 1 <= kk <= spec.evecs.shape[1]:
            raise ValueError(f"{name}: asked for {kk} eigenvectors, {spec.evecs.shape[1]} available")
    ex, ey = spectrum_source.evecs[:, :k], spectrum_target.evecs[:, :k_target]
    mx, my = np.asarray(spectrum_source.mass), np.asarray(spectrum_target.mass)
    fx = prepare_descriptors(descriptors_source, mx, descriptor_step)
    fy = prepare_descriptors(descriptors_target, my, descriptor_step)
    if fx.shape[1] != fy.shape[1]:
        raise ValueError(f"descriptor dimensions differ: {fx.shape[1]} vs {fy.shape[1]}")
    if fx.shape[0] != ex.shape[0] or fy.shape[0] != ey.shape[0]:
        raise ValueError("descriptors and eigenvectors have different numbers of vertices")
    A = spectral_coefficients(ex, mx, fx)
    B = spectral_coefficients(ey, my, fy)
    mask = laplacian_mask(spectrum_source.evals[:k] * mx.sum(),
                          spectrum_target.evals[:k_target] * my.sum(), laplacian)
    operators, weights, skew = [], [descriptor_weight], []
    digest = memo_digest()  # the two terms of a shape share its basis, mass and descriptors
    if commutativity_weight:
        operators.append((
            cached_operators("multiplication", multiplication_operators, ex, mx, fx, digest=digest),
            cached_operators("multiplication", multiplication_operators, ey, my, fy, digest=digest)))
        weights.append(commutativity_weight)
    if orientation_weight and shape_source is not None and shape_target is not None:
        ox = cached_operators("orientation", orientation_operators, shape_source.vertices,
                              shape_source.faces, ex, mx, fx, reversing=orientation_reversing,
                              digest=digest)
        oy = cached_operators("orientation", orientation_operators, shape_target.vertices,
                              shape_target.faces, ey, my, fy, digest=digest)
        operators.append((ox, oy))
        weights.append(orientation_weight)
        skew.append(len(operators) - 1)
    elif orientation_weight:
        logger.debug("orientation term skipped: no shapes given")
    return solve_fmap(A, B, mask, operators, weights, laplacian_weight, skew)
