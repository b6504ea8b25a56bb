"""Multi-scale point features of section 4.1: four local-region matrices tiled into 64 x 64.

For a vertex ``i`` and a local region ``R`` around it (a biharmonic-distance ball):

- ``M_his`` (32 x 32): for each of the 32 signature samples ``q`` (HKS time samples in
  the paper), a 32-bin histogram of the values at the vertices of ``R``, as a probability
  distribution. Stored as ``M_his[b, q]``: **column** ``q`` is the histogram of sample
  ``q`` and sums to 1. Bin edges are fixed per sample (from the training set's values:
  see :func:`fit_normalisation`), so that features are comparable across shapes.
  Values outside the edges fall into the first or last bin.
- ``M_cov`` (32 x 32): the covariance (eq. 1, with the ``1 / (t - 1)`` normalisation) of
  the signature vectors of the vertices of ``R``; zero for a region of one vertex.
- ``M_loc = lambda * M_his + (1 - lambda) * c * M_cov`` (eq. 2, lambda = 0.5). The two
  live on very different scales (probabilities around 1/32 against covariances of HKS
  values), so ``M_cov`` is multiplied by a constant ``c`` fitted on the training set:
  ``c = rms(M_his) / rms(M_cov)`` over a sample of training points and all regions (the
  root-mean-square of all entries). After that the two halves of eq. 2 weigh alike.

The four regions (radii ``r_1 < ... < r_4``) are tiled in a fixed order into
``M = [[M_loc(r_1), M_loc(r_2)], [M_loc(r_3), M_loc(r_4)]]`` (64 x 64). Finally the image
is normalised with training statistics (one global RMS for the ``paper`` recipe, a
per-pixel z-score for ``improved``).

Computation is vectorised over points: biharmonic distances are produced for a block
of rows at a time (:func:`shapebench.geometry.biharmonic.biharmonic_distances`), the
ball masks of a block multiply one per-vertex matrix (the one-hot bin indicators and the
first and second moments of the signature), so histograms and covariances of a whole
block come out of matrix products. The counts are exact (int8 products with int32
sums); the moments are summed in float32 on standardised values (see
:func:`region_statistics`). No ``(n, n)`` array is formed unless a block is the whole
mesh.

Recipes (:data:`RECIPES`)
-------------------------
``paper``
    The paper as written, with one reading documented here. Signature: HKS at the
    32 times of :data:`shapebench.descriptors.spectral.HKS_RECIPES` ``["chen2018"]``
    (``t_j = 2 ** (1 + 0.1 j)``, ``j = 0..31``, 200 eigenpairs). On shapes at unit
    geodesic diameter (what the paper says it uses) these absolute times give
    ``exp(-t lambda_1) < 1e-10`` on FAUST and a constant HKS, so we read the paper's
    "time scale [1, 10] on a log2 base" as the range of Sun et al.'s code,
    ``[4 ln 10 / lambda_max, 4 ln 10 / lambda_1]`` (which spans ~2**9 on FAUST, as
    ``2**1 .. 2**10`` does): the spectrum is rescaled so that ``4 ln 10 / lambda_max = 2``
    and the first 32 samples of that scale are used. Raw HKS values; bin edges uniform
    between the training minimum and maximum of each sample; radii 0.125, 0.25, 0.375,
    0.5 x the shape's maximum biharmonic distance.
``improved``
    Same construction, chosen on the FAUST_r validation split (see docs/triplet_cnn.md):
    16 heat-trace-scaled HKS samples and 16 WKS samples (log, z-scored with training
    statistics), quantile bin edges with soft (linear) binning, radii adapted to the
    surface (balls holding 0, 0.4%, 1.6% and 6.4% of the area: the first is the point
    itself), the covariance taken about zero (it keeps the region's mean signature),
    histograms and covariances as two channels of a 2 x 64 x 64 image instead of their
    sum, per-pixel z-scored input. Trained with ring negatives across shapes and a
    cosine learning-rate decay from 0.02 (``TRAINING_DEFAULTS`` of the descriptor).
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from shapebench.geometry.biharmonic import biharmonic_distances, max_biharmonic_distance
from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import Spectrum, compute_spectrum

logger = logging.getLogger(__name__)

FEATURES_VERSION = 1
SIGNATURE_KINDS = ("hks_paper", "hks_range", "wks")
RADIUS_MODES = ("max_biharmonic", "area")
COV_CENTERS = ("region", "zero")
LAYOUTS = ("sum", "channels")
BIN_EDGE_MODES = ("uniform", "quantile")
INPUT_NORMS = ("global", "pixel")
IMAGE_SIZE = 64


@dataclass(frozen=True)
class FeatureRecipe:
    """Everything that defines the multi-scale feature (see the module docstring).

    Attributes
    ----------
    name : str
    signature : tuple of (kind, n) pairs
        Per-vertex signature channels, concatenated: ``"hks_paper"`` (the paper's 32
        times, first ``n``), ``"hks_range"`` (Sun et al.'s 100 log-spaced heat-trace-
        scaled times, ``n`` of them evenly subsampled), ``"wks"`` (the ``aubry2011``
        WKS, ``n`` of its 100 energies evenly subsampled). Total must be ``n_bins``.
    log_signature : bool
        Take ``log`` of the (positive) signature values first.
    standardize : bool
        z-score each signature sample with training mean and standard deviation.
    n_bins : int
        Histogram bins (32: ``N_B = N_Q``).
    radii : tuple of 4 floats
        Region sizes: fractions of the maximum biharmonic distance
        (``radius_mode="max_biharmonic"``), or fractions of the total area each ball
        must hold (``radius_mode="area"``, an adaptive radius per point).
    radius_mode : {"max_biharmonic", "area"}
    bin_edges : {"uniform", "quantile"}
        Uniform between the training minimum and maximum, or training quantiles.
    soft_bins : bool
        Split each value between the two nearest bin centres by linear interpolation
        (weights in 1/64 steps, summing to one), instead of counting it in one bin; the
        histogram is still a probability distribution, but it no longer forgets where
        in its bin a value lies.
    cov_center : {"region", "zero"}
        ``"region"``: eq. 1, the covariance about the region's mean (which it discards).
        ``"zero"``: the second moment ``sum_j s_j s_j^T / t`` about the zero of the
        standardised signature (the training mean), i.e. the biased covariance plus
        ``mean mean^T``: it keeps the region's mean signature, which for a small region
        is the point's own.
    his_weight : float
        ``lambda`` of eq. 2 (``layout="sum"``).
    layout : {"sum", "channels"}
        ``"sum"``: eq. 2, one 64 x 64 image. ``"channels"``: no sum; a 2 x 64 x 64
        image whose channel 0 tiles the four ``M_his`` and channel 1 the four
        ``c M_cov`` (the CNN's first layer then has two input channels).
    input_norm : {"global", "pixel"}
        Divide the image by one training RMS, or z-score every pixel.
    orientation : int
        0 (the paper's, and ``improved``), or ``n_bins``: that many orientation-aware
        samples (:func:`orientation_signature`: ``N . (grad f_a x grad f_b)`` of pairs of
        log-WKS channels, which change sign under a reflection), whose histograms in the
        four balls tile a third channel (``layout="channels"`` only). Every function of
        HKS/WKS values is blind to the left-right symmetry of a body; this is not.
    k_eigs : int
        Eigenpairs of the Laplace-Beltrami operator.
    laplacian : str
    """

    name: str = "paper"
    signature: tuple[tuple[str, int], ...] = (("hks_paper", 32),)
    log_signature: bool = False
    standardize: bool = False
    n_bins: int = 32
    radii: tuple[float, ...] = (0.125, 0.25, 0.375, 0.5)
    radius_mode: str = "max_biharmonic"
    bin_edges: str = "uniform"
    soft_bins: bool = False
    cov_center: str = "region"
    his_weight: float = 0.5
    layout: str = "sum"
    input_norm: str = "global"
    k_eigs: int = 200
    laplacian: str = "cotan"
    orientation: int = 0

    def __post_init__(self) -> None:
        for kind, count in self.signature:
            if kind not in SIGNATURE_KINDS or count < 1:
                raise ValueError(f"bad signature channel {(kind, count)!r}; kinds: "
                                 f"{SIGNATURE_KINDS}")
        if self.n_signature != self.n_bins:
            raise ValueError(f"the signature has {self.n_signature} samples and the histogram "
                             f"{self.n_bins} bins: 64 x 64 tiling needs both equal")
        if len(self.radii) != 4 or list(self.radii) != sorted(self.radii):
            raise ValueError(f"radii must be 4 increasing numbers, got {self.radii}")
        if 2 * self.n_bins != IMAGE_SIZE:
            raise ValueError(f"n_bins must be {IMAGE_SIZE // 2}")
        for value, allowed, what in ((self.radius_mode, RADIUS_MODES, "radius_mode"),
                                     (self.bin_edges, BIN_EDGE_MODES, "bin_edges"),
                                     (self.input_norm, INPUT_NORMS, "input_norm"),
                                     (self.cov_center, COV_CENTERS, "cov_center"),
                                     (self.layout, LAYOUTS, "layout")):
            if value not in allowed:
                raise ValueError(f"{what} must be one of {allowed}, got {value!r}")
        if self.orientation not in (0, self.n_bins):
            raise ValueError(f"orientation must be 0 or n_bins ({self.n_bins}) samples, got "
                             f"{self.orientation}")
        if self.orientation and self.layout != "channels":
            raise ValueError("orientation needs layout='channels' (it is a third channel)")

    @property
    def n_channels(self) -> int:
        """Input channels of the CNN: 1 (eq. 2), 2 (``layout="channels"``), 3 (with
        ``orientation``)."""
        if self.layout != "channels":
            return 1
        return 3 if self.orientation else 2

    @property
    def image_shape(self) -> tuple[int, ...]:
        if self.n_channels == 1:
            return (IMAGE_SIZE, IMAGE_SIZE)
        return (self.n_channels, IMAGE_SIZE, IMAGE_SIZE)

    @property
    def n_signature(self) -> int:
        return int(sum(count for _, count in self.signature))

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["signature"] = [list(pair) for pair in self.signature]
        d["radii"] = list(self.radii)
        if not self.orientation:
            del d["orientation"]  # recipes without it keep their cache keys and fit ids
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FeatureRecipe:
        d = dict(d)
        d["signature"] = tuple((str(k), int(n)) for k, n in d["signature"])
        d["radii"] = tuple(float(r) for r in d["radii"])
        return cls(**d)


RECIPES: dict[str, FeatureRecipe] = {
    "paper": FeatureRecipe(),
    "improved": FeatureRecipe(
        name="improved",
        signature=(("hks_range", 16), ("wks", 16)),
        log_signature=True,
        standardize=True,
        radii=(0.0, 0.004, 0.016, 0.064),
        radius_mode="area",
        bin_edges="quantile",
        soft_bins=True,
        cov_center="zero",
        layout="channels",
        input_norm="pixel",
    ),
}
#: ``improved`` plus the orientation-aware third channel (``FeatureRecipe.orientation``).
RECIPES["oriented"] = replace(RECIPES["improved"], name="oriented", orientation=32)


def get_recipe(recipe: str | FeatureRecipe | dict) -> FeatureRecipe:
    """A recipe by name (:data:`RECIPES`), or as given."""
    if isinstance(recipe, FeatureRecipe):
        return recipe
    if isinstance(recipe, dict):
        return FeatureRecipe.from_dict(recipe)
    if recipe not in RECIPES:
        raise ValueError(f"unknown triplet_cnn recipe {recipe!r}; choose one of {sorted(RECIPES)}")
    return RECIPES[recipe]


# -- fitted normalisation ------------------------------------------------------------------
@dataclass
class FeatureNormalisation:
    """Training-set statistics the features depend on (stored with the model).

    Attributes
    ----------
    shift, scale : (n_signature,) float64
        Signature standardisation ``(s - shift) / scale`` (0 and 1 when not used).
    bin_edges : (n_signature, n_bins + 1) float64
        Histogram edges per sample (of the standardised signature).
    cov_scale : float
        ``c`` of the scale matching of eq. 2.
    pixel_mean, pixel_std : (64, 64) or (C, 64, 64) float32
        Image normalisation ``(M - mean) / std``.
    orientation_scale : (n_orientation,) float64
        The orientation samples are divided by it (their training RMS; no shift, so that
        a reflection still flips their sign). Empty without ``orientation``.
    orientation_edges : (n_orientation, n_bins + 1) float64
        Their histogram edges (of the scaled values).
    """

    shift: np.ndarray
    scale: np.ndarray
    bin_edges: np.ndarray
    cov_scale: float = 1.0
    pixel_mean: np.ndarray = field(default_factory=lambda: np.zeros((64, 64), np.float32))
    pixel_std: np.ndarray = field(default_factory=lambda: np.ones((64, 64), np.float32))
    orientation_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    orientation_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"norm.shift": np.asarray(self.shift, np.float64),
                  "norm.scale": np.asarray(self.scale, np.float64),
                  "norm.bin_edges": np.asarray(self.bin_edges, np.float64),
                  "norm.cov_scale": np.asarray([self.cov_scale], np.float64),
                  "norm.pixel_mean": np.asarray(self.pixel_mean, np.float32),
                  "norm.pixel_std": np.asarray(self.pixel_std, np.float32)}
        if np.size(self.orientation_scale):  # absent otherwise: older hashes stay valid
            arrays["norm.orientation_scale"] = np.asarray(self.orientation_scale, np.float64)
            arrays["norm.orientation_edges"] = np.asarray(self.orientation_edges, np.float64)
        return arrays

    @classmethod
    def from_arrays(cls, arrays: dict[str, Any]) -> FeatureNormalisation:
        get = lambda name: np.asarray(arrays[f"norm.{name}"])  # noqa: E731
        return cls(shift=get("shift").astype(np.float64), scale=get("scale").astype(np.float64),
                   bin_edges=get("bin_edges").astype(np.float64),
                   cov_scale=float(get("cov_scale").reshape(-1)[0]),
                   pixel_mean=get("pixel_mean").astype(np.float32),
                   pixel_std=get("pixel_std").astype(np.float32),
                   **({"orientation_scale": get("orientation_scale").astype(np.float64),
                       "orientation_edges": get("orientation_edges").astype(np.float64)}
                      if "norm.orientation_scale" in arrays else {}))

    def hash(self) -> str:
        digest = hashlib.sha1()
        for name, value in sorted(self.to_arrays().items()):
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(value).tobytes())
        return digest.hexdigest()


# -- per-vertex signatures -----------------------------------------------------------------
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


# -- region statistics ---------------------------------------------------------------------
def _area_radii(D: np.ndarray, recipe: FeatureRecipe, mass: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radii of the area balls of a block of distance rows, from a partial sort.

    Only the nearest vertices can decide a radius: any ``m`` nearest vertices that
    together hold at least the largest fraction of the area (whatever the vertex areas)
    contain every ball's radius among their distances, so sorting just those (after a
    linear-time partition) gives the same radii as sorting whole rows.

    Returns
    -------
    order : (b, m) int64
        Each row's ``m`` nearest vertices, by increasing distance (ties in any order).
    sorted_d : (b, m)
        Their distances.
    radii : (b, 4)
        Ball ``r`` of row ``i`` is every vertex ``v`` with ``D[i, v] <= radii[i, r]``.
    """
    total = float(mass.sum())
    nearest = int(np.searchsorted(np.cumsum(np.sort(mass)), max(recipe.radii) * total) + 1)
    if nearest < D.shape[1]:
        part = np.argpartition(D, nearest - 1, axis=1)[:, :nearest]
        order = np.take_along_axis(part, np.argsort(np.take_along_axis(D, part, axis=1),
                                                    axis=1), axis=1)
    else:
        order = np.argsort(D, axis=1)
    sorted_d = np.take_along_axis(D, order, axis=1)
    cum = np.cumsum(mass[order], axis=1)
    rows = np.arange(D.shape[0])
    radii = np.stack([sorted_d[rows, np.argmax(cum >= fraction * total, axis=1)]
                      for fraction in recipe.radii], axis=1)  # first index reaching it
    return order, sorted_d, radii


def _ball_masks(D: np.ndarray, recipe: FeatureRecipe, dmax: float, mass: np.ndarray
                ) -> list[np.ndarray]:
    """Boolean ``(b, n)`` masks of the four regions for a block of distance rows."""
    if recipe.radius_mode == "max_biharmonic":
        return [D <= r * dmax for r in recipe.radii]
    radii = _area_radii(D, recipe, mass)[2]
    # ties do not matter: the masks compare D with the radius
    return [D <= radii[:, r, None] for r in range(radii.shape[1])]


def _shells_csr(order: np.ndarray, bounds: np.ndarray, n: int) -> list:
    """Shell ``r`` of row ``i`` = vertices ``order[i, bounds[i, r]:bounds[i, r + 1]]``,
    as ``(b, n)`` float32 CSR 0/1 matrices with sorted column indices (so that sparse
    products sum in the same order as from a dense mask)."""
    import scipy.sparse as sp

    b, m = order.shape
    position = np.arange(m)[None, :]
    shells = []
    for r in range(bounds.shape[1] - 1):
        lo, hi = bounds[:, r], bounds[:, r + 1]
        rows, cols = np.nonzero((position >= lo[:, None]) & (position < hi[:, None]))
        indptr = np.concatenate([[0], np.cumsum(hi - lo)])
        shell = sp.csr_matrix((np.ones(rows.size, np.float32), order[rows, cols], indptr),
                              shape=(b, n))
        shell.sort_indices()
        shells.append(shell)
    return shells


def _area_shells(D: np.ndarray, recipe: FeatureRecipe, mass: np.ndarray) -> list | None:
    """The shells of the nested area balls (:func:`_shell_sums`), straight from the
    partial sort of :func:`_area_radii`, without forming dense ``(b, n)`` masks: the
    same vertices as the masks of :func:`_ball_masks`. ``None`` when a ball might reach
    past the sorted vertices (a tie at the partition's cut; the caller uses the masks)."""
    order, sorted_d, radii = _area_radii(D, recipe, mass)
    sizes = (sorted_d[:, :, None] <= radii[:, None, :]).sum(axis=1)  # (b, 4), nested
    if order.shape[1] < D.shape[1] and np.any(sizes[:, -1] == order.shape[1]):
        return None
    bounds = np.concatenate([np.zeros((D.shape[0], 1), np.int64), sizes], axis=1)
    return _shells_csr(order, bounds, D.shape[1])


def _mask_shells(masks: list[np.ndarray]) -> list | None:
    """The shells ``ball_r minus ball_(r-1)`` of nested masks as CSR matrices, or
    ``None`` when the masks are not nested."""
    import scipy.sparse as sp

    if any(np.any(inner & ~outer) for inner, outer in zip(masks[:-1], masks[1:], strict=True)):
        return None
    previous = np.zeros_like(masks[0])
    shells = []
    for mask in masks:
        shells.append(sp.csr_matrix(mask & ~previous, dtype=np.float32))
        previous = mask
    return shells


def _count_matmul(mask: np.ndarray, onehot_t) -> np.ndarray:
    """``mask (b, n) bool @ onehot (n, c) 0/1`` as exact integer counts, ``(b, c) int64``.

    float32 (exact for counts below 2**24) unless the one-time probe of this machine
    (:func:`shapebench.descriptors.kernels.int8_counts_probe`) found torch's int8 x int8 ->
    int32 product (``torch._int_mm``) faster: it is with AMX/VNNI, and 50-300x slower
    without (measured on AVX-512 and AVX2 CPUs, docs/triplet_cnn.md).
    ``onehot_t`` is ``(int8 tensor padded for _int_mm or None, float32 array)``.
    """
    if onehot_t[0] is None:
        return np.rint(mask.astype(np.float32) @ onehot_t[1]).astype(np.int64)
    import torch

    b, n = mask.shape
    pad_rows = max(0, 17 - b)  # the int8 kernel wants more than 16 rows
    m = torch.from_numpy(np.ascontiguousarray(mask)).to(torch.int8)
    k_pad = onehot_t[0].shape[0] - n
    if pad_rows or k_pad:
        m = torch.nn.functional.pad(m, (0, k_pad, 0, pad_rows))
    try:
        out = torch._int_mm(m, onehot_t[0])
    except RuntimeError:  # no int8 kernel for this build or shape
        return np.rint(mask.astype(np.float32) @ onehot_t[1]).astype(np.int64)
    return out[:b].numpy().astype(np.int64)


#: Largest fraction of the vertices in the outermost ball for which the sparse shell sums
#: (:func:`_shell_sums`) beat dense float32 products (measured: docs/triplet_cnn.md).
SPARSE_BALL_DENSITY = 0.15


def _sparse_enough(shells: list | None) -> bool:
    """Whether the outermost ball (all shells) holds at most ``SPARSE_BALL_DENSITY`` of
    the vertices on average (else dense BLAS products are faster)."""
    if shells is None:
        return False
    b, n = shells[0].shape
    return sum(s.nnz for s in shells) <= SPARSE_BALL_DENSITY * b * n


def _shell_sums(shells: list, rhs: np.ndarray, n_counts: int
                ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Counts and moment sums of nested balls through sparse products over their shells.

    Ball ``r`` is the union of the disjoint shells ``0..r``, so each vertex of the
    outermost ball enters one sparse product, and the ball sums are running sums of the
    shell sums (float64). Counts stay exact (float32 sums of small integers below 2**24).

    Parameters
    ----------
    shells : list of (b, n) CSR 0/1 matrices
    rhs : (n, n_counts + p) float32
        The one-hot bin weights, then the moments.
    n_counts : int

    Returns
    -------
    list, per ball, of ``(counts (b, n_counts) int64, sums (b, p) float64,
    size (b,) float64)``.
    """
    total = np.zeros((shells[0].shape[0], rhs.shape[1]))
    size = np.zeros(shells[0].shape[0])
    out = []
    for shell in shells:
        total = total + np.asarray(shell @ rhs, dtype=np.float64)
        size = size + np.diff(shell.indptr)
        out.append((np.rint(total[:, :n_counts]).astype(np.int64), total[:, n_counts:].copy(),
                    size.copy()))
    return out


def use_int8_counts() -> bool:
    """Whether the histogram counts use ``torch._int_mm`` here (the cached probe's verdict)."""
    from shapebench.descriptors.kernels import int8_counts_probe

    return bool(int8_counts_probe()["use"])


def region_statistics(signature: np.ndarray, spectrum: Spectrum, recipe: FeatureRecipe,
                      bin_edges: np.ndarray, rows: np.ndarray | None = None,
                      block_size: int = 512, dmax: float | None = None,
                      orientation: np.ndarray | None = None,
                      orientation_edges: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Histograms and covariances of the signature in the four regions of each row.

    Parameters
    ----------
    signature : (n_vertices, Q) float64
        Standardised signature (what is binned and whose covariance is taken).
    spectrum : Spectrum
        For the biharmonic distances.
    recipe : FeatureRecipe
    bin_edges : (Q, B + 1) float64
    rows : (m,) int, optional
        Vertices to describe (default all).
    block_size : int
        Rows per block (working memory ~ ``block_size * n_vertices * 30`` bytes).
    dmax : float, optional
        Maximum biharmonic distance (computed when not given).
    orientation, orientation_edges : (n_vertices, Q) and (Q, B + 1) float64, optional
        Scaled orientation samples (:func:`scaled_orientation`) and their bin edges:
        histogrammed like the signature (in the same products), no covariance.

    Returns
    -------
    dict with
        ``his`` (m, 4, B, Q) float32, probability per column;
        ``cov`` (m, 4, Q, Q) float32, eq. 1;
        ``count`` (m, 4) int64, vertices per region;
        ``his_orientation`` (m, 4, B, Q) float32, with ``orientation``.

    Notes
    -----
    Counts are exact integers. The covariance comes from first and second moments
    summed in float32 after centring each sample on its mean over the shape and
    dividing it by its standard deviation (undone afterwards); its relative error is
    about ``1e-7 * sqrt(t) * (mean^2 + var) / var`` of the region, which stays below
    1e-4 of the region's largest entry on FAUST_r (checked against float64 in the
    tests).
    """
    import torch

    n, Q = signature.shape
    B = bin_edges.shape[1] - 1
    binned, binned_edges = signature, bin_edges  # what is histogrammed
    if orientation is not None:
        if orientation_edges is None or orientation.shape[0] != n:
            raise ValueError("orientation needs one row per vertex and its bin edges")
        binned = np.concatenate([signature, orientation], axis=1)
        binned_edges = np.concatenate([bin_edges, orientation_edges], axis=0)
    Qh = binned.shape[1]
    rows = np.arange(n) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
    if dmax is None and recipe.radius_mode == "max_biharmonic":
        dmax = max_biharmonic_distance(spectrum)
    mass = np.asarray(spectrum.mass, dtype=np.float64)
    n_pad = -(-n // 8) * 8  # int8 kernel: inner dimension a multiple of 8
    onehot8 = torch.zeros((n_pad, Qh * B), dtype=torch.int8)
    rows_idx = torch.arange(n)[:, None]
    column0 = np.arange(Qh)[None, :] * B
    if recipe.soft_bins:
        lower, weight = soft_bin_weights(binned, binned_edges)
        unit = SOFT_UNITS
        onehot8[rows_idx, torch.from_numpy(column0 + lower)] = torch.from_numpy(weight).to(
            torch.int8)
        onehot8[rows_idx, torch.from_numpy(column0 + lower + 1)] = torch.from_numpy(
            unit - weight).to(torch.int8)
    else:
        unit = 1
        onehot8[rows_idx, torch.from_numpy(column0 + bin_indices(binned, binned_edges))] = 1
    onehot_t = (onehot8 if use_int8_counts() else None, onehot8[:n].numpy().astype(np.float32))
    mu = signature.mean(axis=0)
    sd = np.maximum(signature.std(axis=0), 1e-300)
    z = (signature - mu) / sd
    iu0, iu1 = np.triu_indices(Q)
    moments = np.concatenate([z, z[:, iu0] * z[:, iu1]], axis=1).astype(np.float32)
    onehot_t = (*onehot_t, np.concatenate([onehot_t[1], moments], axis=1))  # shell sums
    unscale = sd[iu0] * sd[iu1]
    symmetric = np.empty((Q, Q), dtype=np.int64)  # entry (i, j) of the upper triangle list
    symmetric[iu0, iu1] = np.arange(iu0.size)
    symmetric[iu1, iu0] = np.arange(iu0.size)
    symmetric = symmetric.reshape(-1)
    m = rows.size
    his = np.empty((m, 4, B, Q), dtype=np.float32)
    his_o = None if orientation is None else np.empty((m, 4, B, Qh - Q), dtype=np.float32)
    cov = np.empty((m, 4, Q, Q), dtype=np.float32)
    count = np.empty((m, 4), dtype=np.int64)
    for start in range(0, m, block_size):
        block = rows[start:start + block_size]
        sl = slice(start, start + block.size)
        D = biharmonic_distances(spectrum, block, block_size=block.size)
        masks = (None if recipe.radius_mode == "area"
                 else _ball_masks(D, recipe, float(dmax or 0.0), mass))
        shells = None
        if onehot_t[0] is None:  # float32 counts: sparse shell sums where the balls are small
            shells = _area_shells(D, recipe, mass) if masks is None else _mask_shells(masks)
        if _sparse_enough(shells):
            ball_sums = _shell_sums(shells, onehot_t[2], onehot_t[1].shape[1])
        else:
            ball_sums = None
            if masks is None:
                masks = _ball_masks(D, recipe, float(dmax or 0.0), mass)
        for r in range(len(recipe.radii)):
            if ball_sums is not None:
                counts, sums, t = ball_sums[r]
            else:
                mask = masks[r]
                counts = _count_matmul(mask, onehot_t)  # (b, Qh * B), in units of 1 / unit
                sums = (mask.astype(np.float32) @ moments).astype(np.float64)
                t = mask.sum(axis=1).astype(np.float64)  # >= 1: the point itself
            per_sample = counts.reshape(-1, Qh, B) / (unit * t[:, None, None])
            his[sl, r] = per_sample[:, :Q].transpose(0, 2, 1)
            if his_o is not None:
                his_o[sl, r] = per_sample[:, Q:].transpose(0, 2, 1)
            mean = sums[:, :Q] / t[:, None]
            second = sums[:, Q:] - t[:, None] * mean[:, iu0] * mean[:, iu1]
            if recipe.cov_center == "region":
                upper = second / np.maximum(t - 1.0, 1.0)[:, None] * unscale
            else:  # about zero: biased covariance + mean mean^T, in signature units
                mean_s = mu + mean * sd  # (b, Q)
                upper = second / t[:, None] * unscale + mean_s[:, iu0] * mean_s[:, iu1]
            cov[sl, r] = upper[:, symmetric].reshape(-1, Q, Q)
            count[sl, r] = t.astype(np.int64)
    if his_o is None:
        return {"his": his, "cov": cov, "count": count}
    return {"his": his, "cov": cov, "count": count, "his_orientation": his_o}


def _tile(loc: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``(m, 4, 32, 32) -> (m, 64, 64)`` in the order ``[[r_1, r_2], [r_3, r_4]]``
    (written into ``out`` when given)."""
    m, _, h, w = loc.shape
    if out is None:
        out = np.empty((m, 2 * h, 2 * w), dtype=loc.dtype)
    out[:, :h, :w] = loc[:, 0]
    out[:, :h, w:] = loc[:, 1]
    out[:, h:, :w] = loc[:, 2]
    out[:, h:, w:] = loc[:, 3]
    return out


def assemble_images(his: np.ndarray, cov: np.ndarray, cov_scale: float, his_weight: float = 0.5,
                    layout: str = "sum", his_orientation: np.ndarray | None = None) -> np.ndarray:
    """Eq. 2 per region and the 2 x 2 tiling.

    Returns
    -------
    (m, 64, 64) float32 for ``layout="sum"``; (m, 2, 64, 64) float32 for ``"channels"``
    (channel 0 the histograms, channel 1 the scaled covariances; with ``his_orientation``
    (m, 3, 64, 64), channel 2 the orientation samples' histograms). Tile order:
    ``[[r_1, r_2], [r_3, r_4]]``.
    """
    if layout == "channels":
        m, _, h, w = his.shape
        n_channels = 2 if his_orientation is None else 3
        image = np.empty((m, n_channels, 2 * h, 2 * w), dtype=np.float32)
        _tile(his, image[:, 0])
        _tile(cov, image[:, 1])
        image[:, 1] *= np.float32(cov_scale)
        if his_orientation is not None:
            _tile(his_orientation, image[:, 2])
        return image
    if his_orientation is not None:
        raise ValueError("orientation histograms need layout='channels'")
    loc = his_weight * his + (1.0 - his_weight) * cov_scale * cov  # (m, 4, 32, 32)
    return _tile(loc).astype(np.float32)


# -- fitting -------------------------------------------------------------------------------
def _edges_from(values: np.ndarray, n_bins: int, mode: str) -> np.ndarray:
    Q = values.shape[1]
    edges = np.empty((Q, n_bins + 1))
    for q in range(Q):
        col = values[:, q]
        if mode == "uniform":
            edges[q] = np.linspace(col.min(), col.max(), n_bins + 1)
        else:
            edges[q] = np.quantile(col, np.linspace(0.0, 1.0, n_bins + 1))
        span = max(abs(edges[q, -1] - edges[q, 0]), 1e-12)
        # strictly increasing (repeated quantiles, constant columns)
        edges[q] = np.maximum.accumulate(edges[q] + np.arange(n_bins + 1) * 1e-9 * span)
    return edges


def fit_normalisation(spectra: list[Spectrum], recipe: FeatureRecipe, n_points: int = 200,
                      seed: int = 0, block_size: int = 512,
                      shapes: list[Shape] | None = None) -> FeatureNormalisation:
    """Training statistics of the features: standardisation, bin edges, scale matching.

    Parameters
    ----------
    spectra : list of Spectrum
        The training shapes' spectra.
    recipe : FeatureRecipe
    n_points : int
        Random points per shape used for the scale matching and the image statistics.
    seed : int
    shapes : list of Shape, optional
        The meshes of ``spectra`` (needed by a recipe with ``orientation``).
    """
    rng = np.random.default_rng(seed)
    sigs = [signature_matrix(s, recipe) for s in spectra]
    orients: list[np.ndarray | None] = [None] * len(spectra)
    if recipe.orientation:
        if shapes is None or len(shapes) != len(spectra):
            raise ValueError(f"recipe {recipe.name!r} has orientation samples: pass the "
                             "training meshes (shapes=...) with their spectra")
        orients = [orientation_signature(sh, sp, recipe.orientation)
                   for sh, sp in zip(shapes, spectra, strict=True)]
    allsig = np.concatenate(sigs, axis=0)
    Q = allsig.shape[1]
    if recipe.standardize:
        shift = allsig.mean(axis=0)
        scale = np.maximum(allsig.std(axis=0), 1e-12)
    else:
        shift, scale = np.zeros(Q), np.ones(Q)
    edges = _edges_from((allsig - shift) / scale, recipe.n_bins, recipe.bin_edges)
    norm = FeatureNormalisation(shift=shift, scale=scale, bin_edges=edges)
    if recipe.orientation:
        allori = np.concatenate(orients, axis=0)
        norm.orientation_scale = np.maximum(np.sqrt(np.mean(np.square(allori), axis=0)), 1e-300)
        norm.orientation_edges = _edges_from(allori / norm.orientation_scale, recipe.n_bins,
                                             recipe.bin_edges)
    his_all, cov_all, ori_all = [], [], []
    for spectrum, sig, ori in zip(spectra, sigs, orients, strict=True):
        n = sig.shape[0]
        rows = np.sort(rng.choice(n, size=min(n_points, n), replace=False))
        stats = region_statistics(
            (sig - shift) / scale, spectrum, recipe, edges, rows, block_size,
            orientation=None if ori is None else ori / norm.orientation_scale,
            orientation_edges=norm.orientation_edges if recipe.orientation else None)
        his_all.append(stats["his"])
        cov_all.append(stats["cov"])
        ori_all.append(stats.get("his_orientation"))
    his = np.concatenate(his_all)
    cov = np.concatenate(cov_all)
    his_ori = np.concatenate(ori_all) if recipe.orientation else None
    rms_his = float(np.sqrt(np.mean(np.square(his, dtype=np.float64))))
    rms_cov = float(np.sqrt(np.mean(np.square(cov, dtype=np.float64))))
    norm.cov_scale = rms_his / rms_cov if rms_cov > 0 else 1.0
    images = assemble_images(his, cov, norm.cov_scale, recipe.his_weight,
                             recipe.layout, his_ori).astype(np.float64)
    if recipe.input_norm == "global":
        rms = float(np.sqrt(np.mean(np.square(images))))
        norm.pixel_mean = np.zeros(recipe.image_shape, np.float32)
        norm.pixel_std = np.full(recipe.image_shape, max(rms, 1e-12), np.float32)
    else:
        std = images.std(axis=0)
        norm.pixel_mean = images.mean(axis=0).astype(np.float32)
        norm.pixel_std = np.maximum(std, 1e-3 * max(float(std.max()), 1e-12)).astype(np.float32)
    logger.info("features %s: cov_scale=%.4g, his rms=%.4g, cov rms=%.4g", recipe.name,
                norm.cov_scale, rms_his, rms_cov)
    return norm


# -- the feature of a shape ----------------------------------------------------------------
def shape_spectrum(shape: Shape, recipe: FeatureRecipe,
                   cache: Cache | str | None | bool = None) -> Spectrum:
    """The (cached) Laplace-Beltrami spectrum a recipe reads."""
    return compute_spectrum(shape, k=recipe.k_eigs, laplacian_kind=recipe.laplacian, cache=cache)


def features_from_spectrum(spectrum: Spectrum, recipe: FeatureRecipe, norm: FeatureNormalisation,
                           rows: np.ndarray | None = None, block_size: int = 512,
                           parts: bool = False, shape: Shape | None = None
                           ) -> np.ndarray | dict[str, np.ndarray]:
    """Normalised 64 x 64 multi-scale features of some vertices.

    Parameters
    ----------
    spectrum : Spectrum
    recipe : FeatureRecipe
    norm : FeatureNormalisation
    rows : (m,) int, optional
        Vertices (default all).
    block_size : int
    parts : bool
        Also return the raw ``his``/``cov`` of :func:`region_statistics` (for ablations).
    shape : Shape, optional
        The mesh of ``spectrum``; needed by a recipe with ``orientation``.

    Returns
    -------
    (m, 64, 64) float32 (``(m, C, 64, 64)`` for ``layout="channels"``), or a dict with
    ``image`` and the region statistics.
    """
    sig = standardized_signature(spectrum, recipe, norm)
    orientation = scaled_orientation(shape, spectrum, recipe, norm)
    stats = region_statistics(sig, spectrum, recipe, norm.bin_edges, rows, block_size,
                              orientation=orientation,
                              orientation_edges=norm.orientation_edges if recipe.orientation
                              else None)
    image = assemble_images(stats["his"], stats["cov"], norm.cov_scale, recipe.his_weight,
                            recipe.layout, stats.get("his_orientation"))
    image = image.astype(np.float32, copy=False)
    image -= norm.pixel_mean  # in place: the same float32 arithmetic, no temporaries
    image /= norm.pixel_std
    if parts:
        return {"image": image, **stats}
    return image


def multiscale_features(shape: Shape, recipe: str | FeatureRecipe, norm: FeatureNormalisation,
                        rows: np.ndarray | None = None, cache: Cache | str | None | bool = None,
                        block_size: int = 512, store: bool = False) -> np.ndarray:
    """The features of a shape's vertices, ``(m, 64, 64) float32``.

    With ``store=True`` the result is kept in the disk cache (as float16) under the
    shape hash, recipe, normalisation hash and rows; training uses this so that
    experiments do not recompute features.
    """
    recipe = get_recipe(recipe)
    rows_arr = None if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)

    def compute() -> dict[str, np.ndarray]:
        spectrum = shape_spectrum(shape, recipe, cache)
        return {"features": features_from_spectrum(spectrum, recipe, norm, rows_arr,
                                                   block_size, shape=shape).astype(np.float16)}

    if not store:
        spectrum = shape_spectrum(shape, recipe, cache)
        return features_from_spectrum(spectrum, recipe, norm, rows_arr, block_size, shape=shape)
    params = {"recipe": recipe.to_dict(), "norm": norm.hash(),
              "rows": rows_arr if rows_arr is not None else "all"}
    arrays = resolve_cache(cache).get_or_compute("triplet_cnn/features", shape.hash, params,
                                                 FEATURES_VERSION, compute, required=("features",))
    return np.asarray(arrays["features"], dtype=np.float32)


def recipe_summary(recipe: FeatureRecipe) -> str:
    """One-line JSON of a recipe (for metadata)."""
    return json.dumps(recipe.to_dict(), sort_keys=True)


def with_overrides(recipe: str | FeatureRecipe, **overrides: Any) -> FeatureRecipe:
    """A copy of a recipe with some fields changed (for ablations)."""
    return replace(get_recipe(recipe), **overrides)
