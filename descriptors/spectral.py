"""Hand-crafted spectral descriptors: HKS, WKS (with named sampling recipes) and GPS.

All three are functions of the Laplace-Beltrami eigenpairs ``L phi_k = lambda_k M phi_k``
(:func:`shapebench.geometry.spectrum.compute_spectrum`, computed once per mesh and
parameter set and served from the disk cache), so computing them is a matrix product.

Shape scale
-----------
Eigenvalues scale as ``1 / area`` and squared (M-normalised) eigenfunctions as
``1 / area``. A time or energy given in absolute units therefore means different things
on shapes of different sizes. Each recipe states the scale it was designed for, and the
descriptor rescales the spectrum to it before sampling (``scale=`` overrides):

``"none"``
    The mesh as it is.
``"area"``
    Unit surface area: ``lambda_k -> A lambda_k`` and ``phi_k^2 -> A phi_k^2`` with
    ``A`` the total (lumped) mass.
``"lambda300"``
    Scaled so that the 300th eigenvalue (``evals[299]``, counting the zero mode as the
    first) equals 0.12, the normalisation the OSD benchmark recipe assumes (this is the
    scale of TOSCA-like meshes, bounding boxes of ~200 units). Needs ``k >= 300``.

In both non-trivial cases eigenvalues and squared eigenfunctions are multiplied by the
same factor (a uniform scaling by ``c`` divides both by ``c**2``).

HKS recipes (:data:`HKS_RECIPES`)
---------------------------------
``"chen2018"``
    The seed paper's recipe (Chen, Wang & Qin 2018, section 5.1, the HKS of Sun,
    Ovsjanikov & Guibas 2009 sampled as they state): 200 eigenpairs, "time scale [1, 10]
    with an interval of 0.1, log time base 2, the first 32 samples". We read this as
    ``t_j = 2 ** (1 + 0.1 j)``, ``j = 0..31`` (so ``t`` in ``[2, 17.1]``), absolute times
    on the mesh as given (``scale="none"``), raw (unscaled) HKS. The paper scales every
    shape to unit geodesic diameter first; load datasets with
    ``normalize="geodesic_diameter"`` to reproduce that. These times only
    probe the shape at a useful range of scales when its area is of the order of a few
    hundred units; on FAUST_r (area ~0.55) every ``exp(-t lambda_1)`` is below
    ``1e-6`` and the descriptor is nearly constant. It is here to reproduce the paper.
``"sun2009_range"`` (default)
    The range of Sun et al.'s own code: 100 times log-spaced between
    ``4 ln 10 / lambda_max`` and ``4 ln 10 / lambda_1`` (first non-zero eigenvalue),
    200 eigenpairs, on unit-area shapes, each time column divided by the heat trace
    ``sum_k exp(-t lambda_k)`` (the paper's "scaled HKS", which weighs all time scales
    alike). Because the times follow the eigenvalues this recipe is scale-robust.
``"osd_benchmark"``
    The HKS of Litman & Bronstein's OSD benchmark: ``t = 2 ** linspace(8, 14, 16)`` on
    shapes scaled to ``lambda_300 = 0.12`` (300 eigenpairs), each time column divided by
    the heat trace ("t-scaled"), each vertex's 16-vector L2-normalised.
``"bronstein2010_si"``
    Scale-invariant HKS (Bronstein & Kokkinos 2010): ``t = 2 ** tau`` for ``tau`` from
    1 to 25 in steps of 1/16; the descriptor is ``|DFT(d/dtau log HKS(x, 2**tau))|``,
    of which the first 20 frequencies are kept (our choice of count). A scaling of the
    shape shifts ``log HKS`` along ``tau``, which the DFT magnitude discards; this holds
    only when the ``tau`` window covers the whole decay of the heat kernel, so the
    spectrum is first put at the OSD benchmark's scale (``lambda300``, 300 eigenpairs)
    where ``2**1 .. 2**25`` does.

Every HKS recipe sums over all computed eigenpairs, the zero mode included (the
definition ``HKS(x, t) = sum_k exp(-t lambda_k) phi_k(x)^2``).

WKS recipes (:data:`WKS_RECIPES`)
---------------------------------
``"aubry2011"`` (default)
    Aubry, Schlickewei & Cremers 2011 (their published code): log-energies
    ``e = linspace(log lambda_1, log lambda_max / 1.02, 100)``, ``sigma = 6 (e_1 - e_0)``
    (``wks_variance = 6``), on unit-area shapes (the ``/ 1.02`` assumes
    ``lambda_max > 1``), 200 eigenpairs, each energy column divided by
    ``C(e) = sum_k exp(-(e - log lambda_k)^2 / (2 sigma^2))``.
``"pyfm"``
    The WKS of pyFM's standard pipeline (``FunctionalMapping.preprocess(n_descr=100,
    descr_type="WKS")``, which runs ``auto_WKS`` on its first ``k_descr = 128``
    eigenpairs): ``sigma = 7 (log lambda_max - log lambda_1) / N`` and ``N = 100``
    energies evenly spaced from ``log lambda_1 + 2 sigma`` to ``log lambda_max - 2 sigma``,
    columns divided by ``C(e)``, on unit-area shapes, 128 eigenpairs. (pyFM then scales
    each column to unit ``L2(M)`` norm; the functional-map matcher does that itself.)

Both sum over the non-zero modes only (``log 0`` is undefined); eigenvalues below
``1e-8 lambda_max`` count as zero.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import Spectrum, compute_spectrum

logger = logging.getLogger(__name__)

SCALES = ("none", "area", "lambda300")
LAMBDA300_TARGET = 0.12
_ZERO_EIGENVALUE = 1e-8  # relative to lambda_max


# -- shared helpers ---------------------------------------------------------------------
def scale_factor(spectrum: Spectrum, scale: str) -> float:
    """The factor that multiplies eigenvalues and squared eigenfunctions for ``scale``.

    Parameters
    ----------
    spectrum : Spectrum
    scale : {"none", "area", "lambda300"}

    Returns
    -------
    float
    """
    if scale == "none":
        return 1.0
    if scale == "area":
        return float(spectrum.mass.sum())
    if scale == "lambda300":
        if spectrum.k < 300:
            raise ValueError(f"scale='lambda300' needs at least 300 eigenpairs, the spectrum "
                             f"has {spectrum.k}")
        return LAMBDA300_TARGET / float(spectrum.evals[299])
    raise ValueError(f"unknown scale {scale!r}; choose one of {SCALES}")


def rescaled_spectrum(spectrum: Spectrum, scale: str) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and squared eigenfunctions at the scale a recipe assumes.

    Returns
    -------
    evals : (k,) float64
        Non-negative (round-off negatives clipped to 0), ascending.
    evecs_sq : (n_vertices, k) float64
        ``phi_k(x)^2``, times the same factor.
    """
    factor = scale_factor(spectrum, scale)
    evals = np.clip(spectrum.evals, 0.0, None) * factor
    return evals, np.square(spectrum.evecs) * factor


def nonzero_modes(evals: np.ndarray) -> np.ndarray:
    """Boolean mask of the eigenvalues that are not numerically zero, ``(k,) bool``."""
    return evals > _ZERO_EIGENVALUE * max(float(evals.max()), 1e-300)


def first_nonzero(evals: np.ndarray) -> float:
    """``lambda_1``: the smallest eigenvalue that is not numerically zero."""
    keep = nonzero_modes(evals)
    if not keep.any():
        raise ValueError("the spectrum has no non-zero eigenvalue")
    return float(evals[keep][0])


def heat_kernel_signature(evals: np.ndarray, evecs_sq: np.ndarray, times: np.ndarray,
                          heat_trace_scaling: bool = False) -> np.ndarray:
    """``HKS(x, t) = sum_k exp(-t lambda_k) phi_k(x)^2``.

    Parameters
    ----------
    evals : (k,) float64
    evecs_sq : (n_vertices, k) float64
        Squared eigenfunctions.
    times : (n_times,) float64
    heat_trace_scaling : bool
        Divide each column by the heat trace ``sum_k exp(-t lambda_k)``.

    Returns
    -------
    (n_vertices, n_times) float64
    """
    coefs = np.exp(-np.outer(evals, times))  # (k, n_times)
    hks = evecs_sq @ coefs
    if heat_trace_scaling:
        hks /= coefs.sum(axis=0)[None, :]
    return hks


def wave_kernel_signature(evals: np.ndarray, evecs_sq: np.ndarray, log_energies: np.ndarray,
                          sigma: float) -> np.ndarray:
    """``WKS(x, e) = sum_k phi_k(x)^2 G(e - log lambda_k) / sum_k G(e - log lambda_k)``.

    ``G(u) = exp(-u^2 / (2 sigma^2))``; the sums run over the non-zero modes.

    Parameters
    ----------
    evals : (k,) float64
    evecs_sq : (n_vertices, k) float64
    log_energies : (n_energies,) float64
    sigma : float

    Returns
    -------
    (n_vertices, n_energies) float64
    """
    if not sigma > 0:
        raise ValueError(f"WKS sigma must be positive, got {sigma}")
    keep = nonzero_modes(evals)
    log_evals = np.log(evals[keep])
    coefs = np.exp(-np.square(log_energies[None, :] - log_evals[:, None]) / (2.0 * sigma ** 2))
    return (evecs_sq[:, keep] @ coefs) / coefs.sum(axis=0)[None, :]


def _check_k(k: int, spectrum: Spectrum, name: str) -> Spectrum:
    if spectrum.k > k:
        return spectrum.truncated(k)
    if spectrum.k < k:
        logger.warning("%s asked for %d eigenpairs; the mesh gives only %d", name, k, spectrum.k)
    return spectrum


# -- HKS ----------------------------------------------------------------------------------
class _RecipeDescriptor(Descriptor):
    """Shared parts of HKS and WKS: a named recipe, its eigenpair count and its scale.

    Subclasses set ``_recipes`` (name -> recipe with ``k`` and ``scale``) and ``_kind``.
    """

    _recipes: dict = {}
    _kind = ""

    def __init__(self, recipe: str, k: int | None = None, scale: str | None = None,
                 laplacian_kind: str = "cotan") -> None:
        self.recipe = recipe
        self.k = k
        self.scale = scale
        self.laplacian_kind = laplacian_kind

    def _recipe(self):
        if self.recipe not in self._recipes:
            raise ValueError(f"unknown {self._kind} recipe {self.recipe!r}; choose one of "
                             f"{sorted(self._recipes)}")
        return self._recipes[self.recipe]

    def n_eigenpairs(self) -> int:
        """The number of eigenpairs used (``k``, or the recipe's)."""
        return int(self.k if self.k is not None else self._recipe().k)

    def resolved_scale(self) -> str:
        """The scale used (``scale``, or the recipe's)."""
        return self.scale if self.scale is not None else self._recipe().scale

    def spectrum(self, shape: Shape) -> Spectrum:
        """The (cached) spectrum this descriptor reads, truncated to its ``k``."""
        k = self.n_eigenpairs()
        return _check_k(k, compute_spectrum(shape, k=k, laplacian_kind=self.laplacian_kind),
                        self._kind)


@dataclass(frozen=True)
class HKSRecipe:
    """How an HKS recipe samples time (see the module docstring)."""

    name: str
    k: int
    scale: str
    times: Callable[[np.ndarray], np.ndarray]  # rescaled evals -> times
    heat_trace_scaling: bool = False
    l2_normalize: bool = False
    scale_invariant_freqs: int = 0  # > 0: Bronstein-Kokkinos SI-HKS with this many freqs
    log2_step: float = 0.0  # SI-HKS: step of tau (t = 2 ** tau)
    source: str = ""


def _sun_paper_times(evals: np.ndarray) -> np.ndarray:
    return 2.0 ** (1.0 + 0.1 * np.arange(32))


def _sun_range_times(evals: np.ndarray) -> np.ndarray:
    lam1, lam_max = first_nonzero(evals), float(evals.max())
    return np.geomspace(4.0 * np.log(10.0) / lam_max, 4.0 * np.log(10.0) / lam1, 100)


def _osd_benchmark_times(evals: np.ndarray) -> np.ndarray:
    return 2.0 ** np.linspace(8.0, 14.0, 16)


def _si_hks_times(evals: np.ndarray) -> np.ndarray:
    return 2.0 ** (1.0 + np.arange(24 * 16 + 1) / 16.0)


HKS_RECIPES: dict[str, HKSRecipe] = {
    "chen2018": HKSRecipe(
        "chen2018", 200, "none", _sun_paper_times,
        source="Chen, Wang, Qin 2018, sec. 5.1: t = 2^(1 + 0.1 j), j = 0..31"),
    "sun2009_range": HKSRecipe(
        "sun2009_range", 200, "area", _sun_range_times, heat_trace_scaling=True,
        source="Sun et al. 2009 code: 100 log-spaced t in [4 ln10/lambda_max, 4 ln10/lambda_1]"),
    "osd_benchmark": HKSRecipe(
        "osd_benchmark", 300, "lambda300", _osd_benchmark_times, heat_trace_scaling=True,
        l2_normalize=True,
        source="Litman & Bronstein 2014 benchmark: t = 2^linspace(8, 14, 16), lambda_300 = 0.12"),
    "bronstein2010_si": HKSRecipe(
        "bronstein2010_si", 300, "lambda300", _si_hks_times, scale_invariant_freqs=20,
        log2_step=1.0 / 16.0,
        source="Bronstein & Kokkinos 2010: t = 2^tau, tau = 1:1/16:25, |DFT d/dtau log h|"),
}


def _row_normalize(X: np.ndarray) -> np.ndarray:
    norms = np.linalg.norm(X, axis=1, keepdims=True)
    return X / np.maximum(norms, 1e-300)


class HKS(_RecipeDescriptor):
    """Heat kernel signature (Sun, Ovsjanikov & Guibas 2009).

    Parameters
    ----------
    recipe : str
        One of :data:`HKS_RECIPES` (see the module docstring): ``"sun2009_range"``
        (default), ``"chen2018"``, ``"osd_benchmark"``, ``"bronstein2010_si"``.
    k : int or None
        Number of eigenpairs; ``None`` takes the recipe's (200, or 300 for the
        ``lambda300`` recipes).
    scale : {"none", "area", "lambda300"} or None
        Rescale the spectrum to this scale before sampling; ``None`` takes the recipe's.
    laplacian_kind : {"cotan", "robust"}

    Notes
    -----
    Output: ``(n_vertices, n_times) float32``, or ``(n_vertices, 20)`` for the
    scale-invariant recipe. :meth:`samples` gives the times used on a shape.
    """

    info = DescriptorInfo(
        name="hks", version="1", learned=False, kind="spectral",
        invariances=("rigid", "isometry"),
        citation="J. Sun, M. Ovsjanikov, L. Guibas. A concise and provably informative "
                 "multi-scale signature based on heat diffusion. SGP 2009. (SI-HKS: M. "
                 "Bronstein, I. Kokkinos. Scale-invariant heat kernel signatures for non-rigid "
                 "shape recognition. CVPR 2010.)",
        summary="Heat kernel signature sum_k exp(-t lambda_k) phi_k(x)^2 at a recipe's times",
        extra={"recipes": tuple(HKS_RECIPES)},
    )

    _kind = "HKS"
    _recipes = HKS_RECIPES

    def __init__(self, recipe: str = "sun2009_range", k: int | None = None,
                 scale: str | None = None, laplacian_kind: str = "cotan") -> None:
        super().__init__(recipe, k, scale, laplacian_kind)

    def samples(self, spectrum: Spectrum | Shape) -> np.ndarray:
        """The diffusion times used, in the units of the rescaled shape.

        Parameters
        ----------
        spectrum : Spectrum or Shape
            A spectrum with at least the descriptor's ``k`` eigenpairs (truncated to it),
            or a shape (its cached spectrum is used).

        Returns
        -------
        (n_times,) float64
        """
        spectrum = self._as_spectrum(spectrum)
        evals, _ = rescaled_spectrum(spectrum, self.resolved_scale())
        return np.asarray(self._recipe().times(evals), dtype=np.float64)

    def _as_spectrum(self, spectrum: Spectrum | Shape) -> Spectrum:
        if isinstance(spectrum, Shape):
            return self.spectrum(spectrum)
        return _check_k(self.n_eigenpairs(), spectrum, "HKS")

    # -- computing ------------------------------------------------------------------------
    def compute_from_spectrum(self, spectrum: Spectrum) -> np.ndarray:
        """The descriptor from given eigenpairs, ``(n_vertices, d) float64``."""
        spectrum = self._as_spectrum(spectrum)
        recipe = self._recipe()
        evals, evecs_sq = rescaled_spectrum(spectrum, self.resolved_scale())
        times = recipe.times(evals)
        if recipe.scale_invariant_freqs:
            hks = heat_kernel_signature(evals, evecs_sq, times)
            log_h = np.log(np.maximum(hks, 1e-300))
            derivative = np.diff(log_h, axis=1) / recipe.log2_step
            spectrum_mag = np.abs(np.fft.fft(derivative, axis=1))
            return spectrum_mag[:, :recipe.scale_invariant_freqs]
        hks = heat_kernel_signature(evals, evecs_sq, times, recipe.heat_trace_scaling)
        return _row_normalize(hks) if recipe.l2_normalize else hks

    def _compute(self, shape: Shape) -> np.ndarray:
        return self.compute_from_spectrum(self.spectrum(shape))


# -- WKS ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class WKSRecipe:
    """How a WKS recipe samples log-energies (see the module docstring)."""

    name: str
    k: int
    scale: str
    energies: Callable[[np.ndarray], tuple[np.ndarray, float]]  # evals -> (e, sigma)
    source: str = ""


def _aubry_energies(evals: np.ndarray, n: int = 100, variance: float = 6.0
                    ) -> tuple[np.ndarray, float]:
    log_max = np.log(float(evals.max()))
    e = np.linspace(np.log(first_nonzero(evals)), log_max / 1.02, n)
    return e, float(variance * (e[1] - e[0]))


def _pyfm_energies(evals: np.ndarray, n: int = 100) -> tuple[np.ndarray, float]:
    e_min, e_max = np.log(first_nonzero(evals)), np.log(float(evals.max()))
    sigma = 7.0 * (e_max - e_min) / n
    return np.linspace(e_min + 2.0 * sigma, e_max - 2.0 * sigma, n), float(sigma)


WKS_RECIPES: dict[str, WKSRecipe] = {
    "aubry2011": WKSRecipe(
        "aubry2011", 200, "area", _aubry_energies,
        source="Aubry, Schlickewei, Cremers 2011: 100 log-energies in "
               "[log lambda_1, log lambda_max / 1.02], sigma = 6 x step, unit area"),
    "pyfm": WKSRecipe(
        "pyfm", 128, "area", _pyfm_energies,
        source="pyFM preprocess(n_descr=100, descr_type='WKS'): auto_WKS on k_descr = 128 "
               "eigenpairs, sigma = 7 (e_max - e_min) / N, energies shrunk by 2 sigma"),
}


class WKS(_RecipeDescriptor):
    """Wave kernel signature (Aubry, Schlickewei & Cremers 2011).

    Parameters
    ----------
    recipe : {"aubry2011", "pyfm"}
        Energy sampling (see the module docstring).
    k : int or None
        Number of eigenpairs; ``None`` takes the recipe's (200; ``"pyfm"``: 128).
    scale : {"none", "area", "lambda300"} or None
        Rescale the spectrum to this scale first; ``None`` takes the recipe's (unit area).
    laplacian_kind : {"cotan", "robust"}

    Notes
    -----
    Output: ``(n_vertices, 100) float32``. :meth:`samples` gives the log-energies,
    :meth:`sigma` the Gaussian width.
    """

    info = DescriptorInfo(
        name="wks", version="2", learned=False, kind="spectral",
        invariances=("rigid", "isometry"),
        citation="M. Aubry, U. Schlickewei, D. Cremers. The wave kernel signature: a quantum "
                 "mechanical approach to shape analysis. ICCV Workshops 2011.",
        summary="Wave kernel signature: squared eigenfunctions through log-normal band-pass "
                "filters at a recipe's energies",
        extra={"recipes": tuple(WKS_RECIPES)},
    )

    _kind = "WKS"
    _recipes = WKS_RECIPES

    def __init__(self, recipe: str = "aubry2011", k: int | None = None,
                 scale: str | None = None, laplacian_kind: str = "cotan") -> None:
        super().__init__(recipe, k, scale, laplacian_kind)

    def _as_spectrum(self, spectrum: Spectrum | Shape) -> Spectrum:
        if isinstance(spectrum, Shape):
            return self.spectrum(spectrum)
        return _check_k(self.n_eigenpairs(), spectrum, "WKS")

    def _energies(self, spectrum: Spectrum | Shape) -> tuple[np.ndarray, float]:
        spectrum = self._as_spectrum(spectrum)
        evals, _ = rescaled_spectrum(spectrum, self.resolved_scale())
        return self._checked_energies(evals, spectrum.evecs.shape[0])

    def _checked_energies(self, evals: np.ndarray, n_vertices: int) -> tuple[np.ndarray, float]:
        """The recipe's energies, or a clear refusal when the mesh is too small for a WKS."""
        n_modes = int(nonzero_modes(evals).sum())
        energies, sigma = (self._recipe().energies(evals) if n_modes else (None, 0.0))
        if n_modes < 2 or not sigma > 0:
            raise ValueError(
                f"WKS needs non-zero Laplace-Beltrami eigenvalues spanning a range to set its "
                f"energy scale, but this mesh ({n_vertices} vertices) gives {n_modes} non-zero "
                f"eigenvalue(s) and a {self.recipe} energy width of {sigma:.3g}; a single "
                f"triangle or a mesh this small cannot carry a WKS (use a mesh with more "
                f"vertices)")
        return energies, sigma

    def samples(self, spectrum: Spectrum | Shape) -> np.ndarray:
        """The log-energies ``e``, ``(n_energies,) float64``, at the rescaled shape's scale."""
        return self._energies(spectrum)[0]

    def sigma(self, spectrum: Spectrum | Shape) -> float:
        """The Gaussian width (in log-energy) used on this spectrum."""
        return self._energies(spectrum)[1]

    def compute_from_spectrum(self, spectrum: Spectrum) -> np.ndarray:
        """The descriptor from given eigenpairs, ``(n_vertices, n_energies) float64``."""
        spectrum = self._as_spectrum(spectrum)
        evals, evecs_sq = rescaled_spectrum(spectrum, self.resolved_scale())
        energies, sigma = self._checked_energies(evals, evecs_sq.shape[0])
        return wave_kernel_signature(evals, evecs_sq, energies, sigma)

    def _compute(self, shape: Shape) -> np.ndarray:
        return self.compute_from_spectrum(self.spectrum(shape))


# -- GPS ----------------------------------------------------------------------------------
class GPS(Descriptor):
    """Global point signature (Rustamov 2007): ``(phi_1 / sqrt(lambda_1), ..., phi_d / sqrt(lambda_d))``.

    The zero mode is skipped. GPS is unchanged by a uniform scaling of the shape
    (``phi / sqrt(lambda)`` is scale-free), but each coordinate flips with the sign of
    its eigenfunction and mixes within repeated eigenvalues, so it is invariant to
    isometries only up to those ambiguities (signs here follow
    :func:`~shapebench.geometry.spectrum.compute_spectrum`'s deterministic rule).

    Parameters
    ----------
    n_components : int
        ``d``, the number of non-zero modes used.
    k : int
        Eigenpairs requested from the spectrum cache (at least ``n_components + 1``;
        200 shares the cache entry with HKS/WKS).
    laplacian_kind : {"cotan", "robust"}
    """

    info = DescriptorInfo(
        name="gps", version="1", learned=False, kind="spectral",
        invariances=("rigid", "scale"),
        citation="R. M. Rustamov. Laplace-Beltrami eigenfunctions for deformation invariant "
                 "shape representation. SGP 2007.",
        summary="Global point signature phi_k(x) / sqrt(lambda_k), k = 1..d (sign-ambiguous)",
    )

    def __init__(self, n_components: int = 20, k: int = 200, laplacian_kind: str = "cotan"
                 ) -> None:
        self.n_components = n_components
        self.k = k
        self.laplacian_kind = laplacian_kind

    def compute_from_spectrum(self, spectrum: Spectrum) -> np.ndarray:
        """``(n_vertices, n_components) float64`` from given eigenpairs."""
        evals = np.clip(spectrum.evals, 0.0, None)
        keep = np.flatnonzero(nonzero_modes(evals))[: int(self.n_components)]
        if keep.size < self.n_components:
            raise ValueError(f"GPS needs {self.n_components} non-zero modes, the spectrum has "
                             f"{keep.size}")
        return spectrum.evecs[:, keep] / np.sqrt(evals[keep])[None, :]

    def _compute(self, shape: Shape) -> np.ndarray:
        k = max(int(self.k), int(self.n_components) + 1)
        return self.compute_from_spectrum(compute_spectrum(shape, k=k,
                                                           laplacian_kind=self.laplacian_kind))
