"""Per-vertex signatures of a triplet-CNN recipe, and their histogram bins.

The signature of a vertex is what its regions' histograms and covariances are taken of
(:mod:`shapebench.descriptors.triplet_cnn.features`): the paper's HKS, heat-trace-scaled
HKS and WKS samples (:func:`signature_matrix`), standardised with training statistics,
and the orientation-aware samples of the ``oriented`` recipe
(:func:`orientation_signature`). :func:`bin_indices` and :func:`soft_bin_weights` place
values in the bins of fixed edges.
"""

from __future__ import annotations

import numpy as np

from shapebench.descriptors.triplet_cnn.recipe import FeatureNormalisation, FeatureRecipe
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import Spectrum


def _even_subsample(n_total: int, n: int) -> np.ndarray:
    if n > n_total:
        raise ValueError(f"asked for {n} of {n_total} samples")
    return np.unique(np.round(np.linspace(0, n_total - 1, n)).astype(np.int64))


def paper_hks_times() -> np.ndarray:
    """The paper's 32 HKS times ``2 ** (1 + 0.1 j)`` (shared with ``hks`` ``chen2018``)."""
    from shapebench.descriptors.spectral import HKS_RECIPES

    return np.asarray(HKS_RECIPES["chen2018"].times(np.ones(1)), dtype=np.float64)


def paper_hks(spectrum: Spectrum, n: int = 32) -> np.ndarray:
    """HKS at the paper's times on the spectrum scaled so that ``4 ln 10 / lambda_max = 2``.

    Returns
    -------
    (n_vertices, n) float64
    """
    from shapebench.descriptors.spectral import heat_kernel_signature

    evals = np.clip(np.asarray(spectrum.evals, np.float64), 0.0, None)
    factor = 2.0 * np.log(10.0) / float(evals.max())  # makes 4 ln10 / lambda_max equal 2
    times = paper_hks_times()[:n]
    return heat_kernel_signature(evals * factor, np.square(spectrum.evecs) * factor, times)


def signature_matrix(spectrum: Spectrum, recipe: FeatureRecipe) -> np.ndarray:
    """The per-vertex signature of a recipe, before standardisation.

    Returns
    -------
    (n_vertices, n_signature) float64
    """
    from shapebench.descriptors.spectral import HKS, WKS

    parts = []
    for kind, count in recipe.signature:
        if kind == "hks_paper":
            parts.append(paper_hks(spectrum, count))
        elif kind == "hks_range":
            full = HKS(recipe="sun2009_range", k=recipe.k_eigs).compute_from_spectrum(spectrum)
            parts.append(full[:, _even_subsample(full.shape[1], count)])
        elif kind == "wks":
            full = WKS(recipe="aubry2011", k=recipe.k_eigs).compute_from_spectrum(spectrum)
            parts.append(full[:, _even_subsample(full.shape[1], count)])
    sig = np.concatenate(parts, axis=1)
    if recipe.log_signature:
        sig = np.log(np.maximum(sig, 1e-300))
    return sig


def standardized_signature(spectrum: Spectrum, recipe: FeatureRecipe,
                           norm: FeatureNormalisation) -> np.ndarray:
    """``(signature - shift) / scale``, ``(n_vertices, n_signature) float64``."""
    return (signature_matrix(spectrum, recipe) - norm.shift) / norm.scale


#: log-WKS channels (of the 100 ``aubry2011`` energies) whose gradient pairs give the
#: orientation samples: 9 evenly spaced energies, 36 pairs, 32 of them evenly kept.
ORIENTATION_ENERGIES = 9


def orientation_signature(shape: Shape, spectrum: Spectrum, n: int) -> np.ndarray:
    """Orientation-aware per-vertex samples: ``N . (grad w_a x grad w_b) * area``.

    ``w`` are log-WKS channels (:data:`ORIENTATION_ENERGIES` evenly spaced energies of the
    ``aubry2011`` recipe); for ``n`` of their pairs (evenly chosen among all pairs ``a <
    b``) the pseudo-scalar of :func:`shapebench.geometry.differential.gradient_cross`
    with outward normals. Intrinsic, scale-invariant, and its sign flips under a
    reflection of the surface, so a left and a right hand get different values.

    How much they add, raw and trained, on FAUST_r validation shapes: docs/triplet_cnn.md
    ("The oriented recipe").

    Returns
    -------
    (n_vertices, n) float64
    """
    import itertools

    from shapebench.descriptors.spectral import WKS
    from shapebench.geometry.differential import gradient_cross

    if int(shape.n_vertices) != spectrum.evecs.shape[0]:
        raise ValueError(f"shape has {shape.n_vertices} vertices, its spectrum "
                         f"{spectrum.evecs.shape[0]}")
    wks = WKS(recipe="aubry2011", k=spectrum.k).compute_from_spectrum(spectrum)
    fields = np.log(np.maximum(wks[:, _even_subsample(wks.shape[1], ORIENTATION_ENERGIES)],
                               1e-300))
    pairs = list(itertools.combinations(range(fields.shape[1]), 2))
    pairs = [pairs[i] for i in _even_subsample(len(pairs), n)]
    return gradient_cross(shape.vertices, shape.faces, fields, pairs)


def scaled_orientation(shape: Shape | None, spectrum: Spectrum, recipe: FeatureRecipe,
                       norm: FeatureNormalisation) -> np.ndarray | None:
    """:func:`orientation_signature` divided by the training scale (None without it)."""
    if not recipe.orientation:
        return None
    if shape is None:
        raise ValueError(f"recipe {recipe.name!r} has orientation samples: they need the mesh "
                         "(pass shape=...), not only its spectrum")
    return orientation_signature(shape, spectrum, recipe.orientation) / norm.orientation_scale


def bin_indices(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Histogram bin of each value, per column; outside values go to the end bins.

    Parameters
    ----------
    values : (n, Q) float64
    edges : (Q, B + 1) float64, increasing along each row

    Returns
    -------
    (n, Q) int64 in ``[0, B)``
    """
    n_bins = edges.shape[1] - 1
    out = np.empty(values.shape, dtype=np.int64)
    for q in range(values.shape[1]):  # Q = 32 columns, each a vectorised search
        out[:, q] = np.searchsorted(edges[q, 1:-1], values[:, q], side="right")
    return np.clip(out, 0, n_bins - 1)


SOFT_UNITS = 64  # soft-bin weights are multiples of 1/64 (exact int8 arithmetic)


def soft_bin_weights(values: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear-interpolation binning: each value split between its two nearest bin centres.

    Parameters
    ----------
    values : (n, Q) float64
    edges : (Q, B + 1) float64

    Returns
    -------
    lower : (n, Q) int64 in ``[0, B - 1)``
        The bin below the value (its weight goes there, the rest to ``lower + 1``).
    weight : (n, Q) int64 in ``[0, 64]``
        Weight of ``lower``, in units of 1/64; ``64 - weight`` goes to ``lower + 1``.
        Values beyond the first or last centre go wholly to the end bin.
    """
    n_bins = edges.shape[1] - 1
    lower = np.empty(values.shape, dtype=np.int64)
    weight = np.empty(values.shape, dtype=np.int64)
    for q in range(values.shape[1]):
        centres = 0.5 * (edges[q, 1:] + edges[q, :-1])
        u = np.interp(values[:, q], centres, np.arange(n_bins, dtype=np.float64))
        lo = np.minimum(np.floor(u).astype(np.int64), n_bins - 2)
        lower[:, q] = lo
        weight[:, q] = np.rint((1.0 - (u - lo)) * SOFT_UNITS).astype(np.int64)
    return lower, weight
