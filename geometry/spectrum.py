"""Laplace-Beltrami eigenpairs ``L phi = lambda M phi``, computed once and cached.

The default solver is ARPACK's shift-invert mode (``scipy.sparse.linalg.eigsh`` with a
small negative shift ``sigma``), which factorises ``L - sigma M`` once. If that fails
(singular factorisation, no convergence), the fallbacks are, in order: a retry with a
larger shift, LOBPCG preconditioned by an incomplete factorisation, and (for meshes of
at most 4,000 vertices) a dense generalised eigensolver. The solver actually used is
recorded in :attr:`Spectrum.solver`.

Eigenvectors are M-orthonormal (``Phi^T M Phi = I``) and their signs are fixed
deterministically (the entry of largest magnitude is positive).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.laplacian import laplacian
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

SPECTRUM_VERSION = 1
#: Largest mesh for which the last-resort fallback is a dense ``scipy.linalg.eigh``
#: (above it: LOBPCG). A module constant so that tests can reach both fallbacks.
DENSE_FALLBACK_MAX_VERTICES = 4000


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Eigenpairs of one shape.

    Attributes
    ----------
    evals : (k,) float64
        Eigenvalues in ascending order (the first is ~0 on a closed connected mesh).
    evecs : (n_vertices, k) float64
        M-orthonormal eigenvectors, one per column.
    mass : (n_vertices,) float64
        Diagonal of the lumped mass matrix.
    laplacian : str
        ``"cotan"`` or ``"robust"``.
    solver : str
        Which eigensolver produced the result.
    shape_hash : str
        Content hash of the shape it belongs to.
    """

    evals: np.ndarray
    evecs: np.ndarray
    mass: np.ndarray
    laplacian: str
    solver: str
    shape_hash: str

    @property
    def k(self) -> int:
        return int(self.evals.shape[0])

    def truncated(self, k: int) -> Spectrum:
        """The first ``k`` eigenpairs."""
        if k > self.k:
            raise ValueError(f"asked for {k} eigenpairs, spectrum has {self.k}")
        return Spectrum(self.evals[:k], self.evecs[:, :k], self.mass, self.laplacian,
                        self.solver, self.shape_hash)


def _fix_signs(evecs: np.ndarray) -> np.ndarray:
    idx = np.argmax(np.abs(evecs), axis=0)
    signs = np.sign(evecs[idx, np.arange(evecs.shape[1])])
    signs[signs == 0] = 1.0
    return evecs * signs


def _m_orthonormalize(evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """Re-orthonormalise in the M inner product (Cholesky of the Gram matrix)."""
    gram = evecs.T @ (mass[:, None] * evecs)
    chol = np.linalg.cholesky(0.5 * (gram + gram.T))
    return scipy.linalg.solve_triangular(chol, evecs.T, lower=True).T


def solve_eigenproblem(L: sp.spmatrix, M: sp.spmatrix, k: int, sigma: float = -0.01
                       ) -> tuple[np.ndarray, np.ndarray, str]:
    """Smallest ``k`` eigenpairs of ``L phi = lambda M phi``.

    Parameters
    ----------
    L, M : (n, n) sparse
        Stiffness (PSD) and diagonal mass (positive) matrices.
    k : int
        Number of eigenpairs; must be below ``n``.
    sigma : float
        Shift for shift-invert mode (negative, so that ``L - sigma M`` is definite).

    Returns
    -------
    evals : (k,) float64, evecs : (n, k) float64, solver : str
    """
    n = L.shape[0]
    if k >= n:
        raise ValueError(f"cannot compute {k} eigenpairs of a {n}-vertex mesh (k must be < n)")
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    attempts: list[str] = []
    # A seeded start vector: ARPACK's own random start makes reruns differ in the last bits.
    v0 = np.random.default_rng(0).standard_normal(n)
    for shift in (sigma, 10.0 * sigma if sigma != 0 else -0.1):
        try:
            evals, evecs = sla.eigsh(L, k=k, M=M, sigma=shift, which="LM", v0=v0)
            solver = f"arpack-shift-invert(sigma={shift:g})"
            break
        except (RuntimeError, sla.ArpackNoConvergence, ValueError) as exc:
            attempts.append(f"shift-invert sigma={shift:g}: {exc}")
            logger.warning("eigsh failed (%s); trying a fallback", exc)
    else:
        if n <= DENSE_FALLBACK_MAX_VERTICES:
            evals, evecs = scipy.linalg.eigh(L.toarray(), np.diag(mass), subset_by_index=[0, k - 1])
            solver = "dense-eigh"
        else:
            # LOBPCG on the definite pencil (L + s M, M), s = |sigma|, then shift back:
            # on the singular L itself its Rayleigh-Ritz step can fail outright.
            shift = abs(sigma) if sigma else 0.01
            rng = np.random.default_rng(0)
            x0 = rng.standard_normal((n, k))
            shifted = (L + shift * M).tocsc()
            ilu = sla.spilu(shifted, drop_tol=1e-5)
            prec = sla.LinearOperator((n, n), matvec=ilu.solve)
            evals, evecs = sla.lobpcg(shifted, x0, B=M, M=prec, largest=False, tol=1e-8,
                                      maxiter=500)
            evals = evals - shift
            solver = "lobpcg-ilu"
        logger.warning("eigenpairs computed by fallback %s after: %s", solver, "; ".join(attempts))
    order = np.argsort(evals)
    evals = np.asarray(evals[order], dtype=np.float64)
    evecs = np.asarray(evecs[:, order], dtype=np.float64)
    evecs = _fix_signs(_m_orthonormalize(evecs, mass))
    return evals, evecs, solver


def compute_spectrum(shape: Shape, k: int = 200, laplacian_kind: str = "cotan",
                     sigma: float = -0.01, cache: Cache | str | None | bool = None) -> Spectrum:
    """Eigenpairs of ``shape``, served from the disk cache when available.

    Parameters
    ----------
    shape : Shape
    k : int
        Number of eigenpairs (default 200, the paper's choice). Capped at
        ``n_vertices - 1``.
    laplacian_kind : {"cotan", "robust"}
    sigma : float
        Shift for shift-invert ``eigsh``.
    cache : Cache, path, bool or None
        ``None``/``True``: the default cache; ``False``: no caching.

    Returns
    -------
    Spectrum
    """
    k = int(min(k, shape.n_vertices - 1))
    store = resolve_cache(cache)
    solver_box: dict[str, str] = {}

    def compute() -> dict[str, np.ndarray]:
        L, M = laplacian(shape.vertices, shape.faces, laplacian_kind)
        evals, evecs, solver = solve_eigenproblem(L, M, k, sigma)
        solver_box["solver"] = solver
        return {"evals": evals, "evecs": evecs, "mass": np.asarray(M.diagonal()),
                "solver": np.frombuffer(solver.encode(), dtype=np.uint8)}

    arrays = store.get_or_compute(
        "spectrum", shape.hash, {"k": k, "laplacian": laplacian_kind, "sigma": sigma},
        SPECTRUM_VERSION, compute,
        required={"evals": ((None,), "f"), "evecs": ((shape.n_vertices, None), "f"),
                  "mass": ((shape.n_vertices,), "f"), "solver": ((None,), np.uint8)})
    solver = bytes(arrays["solver"]).decode()
    return Spectrum(arrays["evals"], arrays["evecs"], arrays["mass"], laplacian_kind, solver,
                    shape.hash)
