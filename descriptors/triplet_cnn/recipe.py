"""What defines a triplet-CNN feature: the recipe (chosen) and its normalisation (fitted).

:class:`FeatureRecipe` holds every choice of the multi-scale feature of section 4.1
(:mod:`shapebench.descriptors.triplet_cnn.features`): the per-vertex signature, the
histogram bins, the four region sizes, how histograms and covariances are combined and
normalised. :class:`FeatureNormalisation` holds the training-set statistics a fitted
model's features depend on (stored in its checkpoint). Data only: nothing here computes
a feature.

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
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

SIGNATURE_KINDS = ("hks_paper", "hks_range", "wks")
RADIUS_MODES = ("max_biharmonic", "area")
COV_CENTERS = ("region", "zero")
LAYOUTS = ("sum", "channels")
BIN_EDGE_MODES = ("uniform", "quantile")
INPUT_NORMS = ("global", "pixel")
IMAGE_SIZE = 64


@dataclass(frozen=True)
class FeatureRecipe:
    """Everything that defines the multi-scale feature (:mod:`.features` explains it).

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


def recipe_summary(recipe: FeatureRecipe) -> str:
    """One-line JSON of a recipe (for metadata)."""
    return json.dumps(recipe.to_dict(), sort_keys=True)


def with_overrides(recipe: str | FeatureRecipe, **overrides: Any) -> FeatureRecipe:
    """A copy of a recipe with some fields changed (for ablations)."""
    return replace(get_recipe(recipe), **overrides)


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
