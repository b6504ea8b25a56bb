"""Optimal spectral descriptors (Litman & Bronstein 2014, IEEE PAMI 36(1)).

A spectral descriptor ``f(x) = sum_k tau(lambda_k) phi_k(x)^2`` is a filter ``tau`` on
the eigenvalue axis applied to the squared eigenfunctions (HKS and WKS are two fixed
choices of ``tau``). OSD learns the filters. Writing each ``tau_i`` in a basis of
``n_bases`` cubic B-splines ``beta_j`` over the eigenvalue axis gives every vertex a
*geometry vector*

    g_j(x) = sum_k beta_j(lambda_k) phi_k(x)^2,     j = 1..n_bases,

and the descriptor is linear in it: ``f(x) = A g(x)`` with ``A`` of shape
``(n_components, n_bases)``.

Learning (what is implemented)
------------------------------
With positive pairs ``(x, x+)`` (should match) and negative pairs ``(x, x-)`` (should
not) and their second-moment matrices

    C+ = E[(g(x) - g(x+)) (g(x) - g(x+))^T],   C- = E[(g(x) - g(x-)) (g(x) - g(x-))^T]

the default ``objective="difference"`` is the closed-form moment objective with the
``alpha`` trade-off (our reading of the paper; we had no access to its code)

    min_A  tr(A (C+ - alpha C-) A^T)   subject to  A A^T = I,

solved by the ``n_components`` eigenvectors of ``C+ - alpha C-`` with the smallest
eigenvalues (``alpha`` trades keeping positives close against pushing negatives apart).
``objective="ratio"`` is the metric-learning variant ``min tr(A C+ A^T)`` subject to
``A C- A^T = I``, i.e. the generalised eigenproblem ``C+ a = mu C- a`` (smallest ``mu``),
solved on the range of ``C-`` (its eigenvalues below ``regularization`` x the largest
are dropped). In our measurements the ratio variant was a little better on
the synthetic humans and worse on FAUST_r test pairs than the default.

The eigenvalue axis (where we depart from the paper's letter)
-------------------------------------------------------------
Spectra are taken at unit area (``lambda -> A lambda``, ``phi^2 -> A phi^2``), so one
axis fits every shape. ``axis="linear"`` places the bases uniformly on
``[0, lambda_max]`` as the paper describes; ``axis="log"`` (default) places them
uniformly on ``[log lambda_min, log lambda_max]``, and ``normalize_bands=True`` (default)
divides each ``g_j`` by ``sum_k beta_j(lambda_k)`` as the WKS divides by its ``C(e)``.
On a linear axis the low frequencies, which carry most of the shape information, fall
into the first one or two of 150 bases, and without band normalisation the high,
noisy bands (which hold most eigenvalues) dominate ``C+`` and ``C-``; with both changes
the unfitted geometry vectors and the fitted descriptor match ground truth markedly more
often (measured on FAUST_r and on the synthetic humans). ``axis="linear",
normalize_bands=False`` gives the literal construction. ``fit`` sets ``lambda_max_`` to
the smallest ``lambda_{k-1}`` over the training shapes (every basis is covered by every
training spectrum) and ``lambda_min_`` to 0.8 x the smallest ``lambda_1``; eigenvalues
outside ``[lambda_min_, lambda_max_]`` fall outside every basis and are ignored.

Training pairs (as in the paper)
--------------------------------
For ordered pairs of training shapes ``(S, T)`` and template points ``p`` present in both,
the anchor is ``x = S[p]``; the positive is a random vertex of ``T`` within geodesic
distance ``positive_radius * sqrt(area_T)`` of the ground-truth point ``T[p]``; the
negative a random vertex of ``T`` beyond ``negative_radius * sqrt(area_T)``. Positives
and negatives therefore always come from another shape than the anchor
(:func:`sample_triplets`). Geodesics: :class:`shapebench.geometry.geodesics.GeodesicSolver`
(heat method by default).

Saved weights: ``.npz`` (no pickle) holding ``weights_``, ``(lambda_min_, lambda_max_)``
and the parameters; :meth:`OSD.weights_hash` is the SHA-1 of those arrays' bytes.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
from scipy.interpolate import BSpline

from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.descriptors.spectral import first_nonzero, rescaled_spectrum
from shapebench.geometry.bars import bar
from shapebench.geometry.geodesics import GeodesicSolver
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import Spectrum, compute_spectrum

logger = logging.getLogger(__name__)

OBJECTIVES = ("difference", "ratio")
LAMBDA_MIN_MARGIN = 0.8  # lambda_min_ = 0.8 x the smallest training lambda_1
_FORMAT = "shapebench-osd-1"


def bspline_basis(evals: np.ndarray, n_bases: int, lambda_max: float) -> np.ndarray:
    """Cubic B-spline bases on uniform clamped knots over ``[0, lambda_max]``.

    Parameters
    ----------
    evals : (k,) float64
        Where to evaluate the bases.
    n_bases : int
        Number of bases (at least 4).
    lambda_max : float

    Returns
    -------
    (k, n_bases) float64
        ``B[i, j] = beta_j(evals[i])``; rows sum to 1 inside the interval, 0 outside.
    """
    degree = 3
    if n_bases < degree + 1:
        raise ValueError(f"need at least {degree + 1} cubic B-spline bases, got {n_bases}")
    if not lambda_max > 0:
        raise ValueError(f"lambda_max must be positive, got {lambda_max}")
    interior = np.linspace(0.0, lambda_max, n_bases - degree + 1)
    knots = np.concatenate([[0.0] * degree, interior, [lambda_max] * degree])
    x = np.asarray(evals, dtype=np.float64)
    inside = (x >= 0.0) & (x <= lambda_max)
    out = np.zeros((x.size, n_bases))
    if inside.any():
        design = BSpline.design_matrix(x[inside], knots, degree, extrapolate=False)
        out[inside] = design.toarray()
    return out


AXES = ("log", "linear")


def band_basis(evals: np.ndarray, n_bases: int, lambda_min: float, lambda_max: float,
               axis: str = "log") -> np.ndarray:
    """The B-spline bases evaluated at each eigenvalue, on the chosen axis.

    ``axis="linear"``: uniform knots over ``[0, lambda_max]``. ``axis="log"``: uniform
    knots over ``[log lambda_min, log lambda_max]``; zero eigenvalues fall outside.

    Returns
    -------
    (k, n_bases) float64
    """
    evals = np.asarray(evals, dtype=np.float64)
    if axis == "linear":
        return bspline_basis(evals, n_bases, lambda_max)
    if axis == "log":
        if not 0 < lambda_min < lambda_max:
            raise ValueError(f"the log axis needs 0 < lambda_min < lambda_max, got "
                             f"{lambda_min}, {lambda_max}")
        x = np.full(evals.shape, -1.0)
        positive = evals > 0
        x[positive] = np.log(evals[positive] / lambda_min)
        return bspline_basis(x, n_bases, float(np.log(lambda_max / lambda_min)))
    raise ValueError(f"unknown OSD axis {axis!r}; choose one of {AXES}")


def geometry_vectors(spectrum: Spectrum, n_bases: int, lambda_min: float, lambda_max: float,
                     axis: str = "log", normalize_bands: bool = True) -> np.ndarray:
    """``g_j(x) = sum_k beta_j(lambda_k) phi_k(x)^2`` on the unit-area spectrum.

    Parameters
    ----------
    spectrum : Spectrum
    n_bases : int
    lambda_min, lambda_max : float
        Ends of the eigenvalue axis, in unit-area units (``lambda_min`` is used by the
        log axis only).
    axis : {"log", "linear"}
    normalize_bands : bool
        Divide ``g_j`` by ``sum_k beta_j(lambda_k)`` (as the WKS divides by ``C(e)``), so
        that each band is an average of squared eigenfunctions rather than a sum that
        grows with the number of eigenvalues in it. Bands with no eigenvalue are 0.

    Returns
    -------
    (n_vertices, n_bases) float64
    """
    evals, evecs_sq = rescaled_spectrum(spectrum, "area")
    basis = band_basis(evals, n_bases, lambda_min, lambda_max, axis)
    g = evecs_sq @ basis
    if normalize_bands:
        weight = basis.sum(axis=0)
        g = np.divide(g, weight[None, :], out=np.zeros_like(g), where=weight[None, :] > 1e-12)
    return g


def _smallest_eigvecs(C_pos: np.ndarray, C_neg: np.ndarray, alpha: float, objective: str,
                      n_components: int, regularization: float) -> np.ndarray:
    """Rows of ``A``: the closed-form minimisers of the two objectives."""
    if objective == "difference":
        _, vecs = scipy.linalg.eigh(C_pos - alpha * C_neg, subset_by_index=[0, n_components - 1])
    elif objective == "ratio":
        # Solve on the range of C- only: directions where C- vanishes (bands that no
        # spectrum reaches) would give 0/0 and be picked as "perfect" (constant) filters.
        w, U = np.linalg.eigh(C_neg)
        keep = w > regularization * max(float(w.max()), 1e-300)
        if keep.sum() < n_components:
            raise ValueError(f"C- has rank {int(keep.sum())} < n_components={n_components}")
        P = U[:, keep] / np.sqrt(w[keep])
        _, V = np.linalg.eigh(P.T @ C_pos @ P)
        vecs = P @ V[:, :n_components]
    else:
        raise ValueError(f"unknown OSD objective {objective!r}; choose one of {OBJECTIVES}")
    vecs = vecs.T
    # Deterministic signs: the entry of largest magnitude of each row is positive.
    idx = np.argmax(np.abs(vecs), axis=1)
    signs = np.sign(vecs[np.arange(vecs.shape[0]), idx])
    signs[signs == 0] = 1.0
    return vecs * signs[:, None]


@dataclass(frozen=True)
class Triplets:
    """Training triplets: anchor ``(anchor_shape, anchor)``, positive and negative vertices
    of ``other_shape``. All arrays ``(n_triplets,) int64``."""

    anchor_shape: np.ndarray
    anchor: np.ndarray
    other_shape: np.ndarray
    positive: np.ndarray
    negative: np.ndarray

    def __len__(self) -> int:
        return int(self.anchor.size)


def sample_triplets(shapes: Sequence[Shape], correspondences: Sequence[np.ndarray],
                    n_anchors: int, positive_radius: float, negative_radius: float,
                    max_pairs: int | None, geodesic_method: str, rng: np.random.Generator
                    ) -> Triplets:
    """Positive and negative pairs for OSD, sampled as Litman & Bronstein do.

    For ordered pairs ``(S, T)`` of different shapes (at most ``max_pairs``, drawn with
    ``rng``) and ``n_anchors`` template points ``p`` drawn per target shape ``T``: the
    anchor is ``S[p]``, the positive a random vertex of ``T`` within geodesic distance
    ``positive_radius * sqrt(area_T)`` of ``T[p]`` (``T[p]`` itself included), the
    negative a random vertex of ``T`` beyond ``negative_radius * sqrt(area_T)``.

    Parameters
    ----------
    shapes : sequence of Shape
        At least two.
    correspondences : sequence of (n_template,) int64
        ``template_to_vertex`` per shape, ``-1`` where absent.
    n_anchors : int
    positive_radius, negative_radius : float
        Fractions of ``sqrt(area)``; ``negative_radius`` must exceed ``positive_radius``.
    max_pairs : int or None
    geodesic_method : str
        A :class:`~shapebench.geometry.geodesics.GeodesicSolver` method.
    rng : numpy.random.Generator

    Returns
    -------
    Triplets
    """
    if len(shapes) < 2:
        raise ValueError("OSD needs at least two training shapes with ground truth")
    if len(shapes) != len(correspondences):
        raise ValueError(f"got {len(shapes)} shapes and {len(correspondences)} correspondence "
                         "arrays")
    if not 0 <= positive_radius < negative_radius:
        raise ValueError(f"need 0 <= positive_radius < negative_radius, got {positive_radius}, "
                         f"{negative_radius}")
    t2v = [np.asarray(c, dtype=np.int64) for c in correspondences]
    sizes = {c.size for c in t2v}
    if len(sizes) != 1:
        raise ValueError(f"correspondences have different template sizes {sorted(sizes)}")
    pairs = [(i, j) for i in range(len(shapes)) for j in range(len(shapes)) if i != j]
    if max_pairs is not None and len(pairs) > int(max_pairs):
        keep = np.sort(rng.choice(len(pairs), size=int(max_pairs), replace=False))
        pairs = [pairs[p] for p in keep]

    # Per target shape T: template points p and distances from T[p] to every vertex.
    sampled: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for j in bar(sorted({j for _, j in pairs}), desc="osd: geodesics", leave=False):
        valid = np.flatnonzero(t2v[j] >= 0)
        points = rng.choice(valid, size=min(int(n_anchors), valid.size), replace=False)
        solver = GeodesicSolver(shapes[j], geodesic_method)
        sampled[j] = (points, solver.distances(t2v[j][points]).distances)

    parts: list[tuple[np.ndarray, ...]] = []
    for i, j in pairs:
        points, dist = sampled[j]
        ok = t2v[i][points] >= 0
        rows = dist[ok]
        unit = np.sqrt(shapes[j].area)
        positives = _pick(rows <= positive_radius * unit, rng)
        negatives = _pick(rows > negative_radius * unit, rng)
        has = (positives >= 0) & (negatives >= 0)
        n = int(has.sum())
        parts.append((np.full(n, i), t2v[i][points[ok]][has], np.full(n, j), positives[has],
                      negatives[has]))
    if not parts:
        return Triplets(*(np.zeros(0, dtype=np.int64) for _ in range(5)))
    return Triplets(*(np.concatenate([p[c] for p in parts]).astype(np.int64) for c in range(5)))


class OSD(Descriptor):
    """Optimal spectral descriptors: learned linear filters of B-spline geometry vectors.

    Parameters
    ----------
    n_components : int
        Output dimension (the paper reports 16 and 64).
    n_bases : int
        Cubic B-spline bases over the eigenvalue axis (the paper: 150).
    axis : {"log", "linear"}
        Knot spacing over the eigenvalue axis (module docstring; the paper: linear).
    normalize_bands : bool
        Divide each geometry-vector entry by its basis' total weight on the spectrum.
    k : int
        Eigenpairs (shared spectrum cache entry with HKS/WKS at 200).
    laplacian_kind : {"cotan", "robust"}
    objective : {"difference", "ratio"}
        ``"difference"``: the paper's closed form, smallest eigenvectors of
        ``C+ - alpha C-`` with ``A A^T = I``. ``"ratio"``: the metric-learning variant
        ``min tr(A C+ A^T)`` s.t. ``A C- A^T = I``.
    alpha : float
        Weight of the negatives in ``"difference"``.
    n_anchors : int
        Template points sampled per training shape (each yields a positive and a
        negative in every other training shape).
    max_pairs : int or None
        Use at most this many ordered training pairs (sampled with ``seed``).
    positive_radius, negative_radius : float
        Geodesic radii, as fractions of ``sqrt(area)`` of the shape sampled on.
    geodesic_method : {"heat", "fmm", "dijkstra", "exact"}
    regularization : float
        ``"ratio"`` only: relative eigenvalue cut-off that defines the range of ``C-``.
    seed : int
        Seed of the triplet sampling.

    Attributes
    ----------
    weights_ : (n_components, n_bases) float64
        The learned ``A``.
    lambda_min_, lambda_max_ : float
        Ends of the eigenvalue axis (unit-area units).
    fit_stats_ : dict
        Number of triplets and pairs used (after ``fit``; not saved).
    """

    info = DescriptorInfo(
        name="osd", version="1", learned=True, kind="spectral",
        invariances=("rigid", "isometry", "scale"),
        citation="R. Litman, A. M. Bronstein. Learning spectral descriptors for deformable "
                 "shape correspondence. IEEE TPAMI 36(1), 2014.",
        summary="Learned spectral filters: a linear map of cubic B-spline geometry vectors "
                "fitted on positive/negative pairs (closed-form moment objective)",
    )

    def __init__(self, n_components: int = 16, n_bases: int = 150, axis: str = "log",
                 normalize_bands: bool = True, k: int = 200,
                 laplacian_kind: str = "cotan", objective: str = "difference",
                 alpha: float = 0.5, n_anchors: int = 300, max_pairs: int | None = 200,
                 positive_radius: float = 0.02, negative_radius: float = 0.1,
                 geodesic_method: str = "heat", regularization: float = 1e-3,
                 seed: int = 0) -> None:
        self.n_components = n_components
        self.n_bases = n_bases
        self.axis = axis
        self.normalize_bands = normalize_bands
        self.k = k
        self.laplacian_kind = laplacian_kind
        self.objective = objective
        self.alpha = alpha
        self.n_anchors = n_anchors
        self.max_pairs = max_pairs
        self.positive_radius = positive_radius
        self.negative_radius = negative_radius
        self.geodesic_method = geodesic_method
        self.regularization = regularization
        self.seed = seed

    @classmethod
    def conformance_params(cls) -> dict[str, Any]:
        """A small triplet budget for the conformance suite."""
        return {"n_anchors": 100, "max_pairs": 20}

    # -- features -------------------------------------------------------------------------
    def spectrum(self, shape: Shape) -> Spectrum:
        """The (cached) spectrum used, truncated to ``k``."""
        spectrum = compute_spectrum(shape, k=int(self.k), laplacian_kind=self.laplacian_kind)
        return spectrum.truncated(min(int(self.k), spectrum.k))

    def geometry_vectors(self, shape: Shape, lambda_range: tuple[float, float] | None = None
                         ) -> np.ndarray:
        """The unfitted features ``g``, ``(n_vertices, n_bases) float64``.

        ``lambda_range`` (``(lambda_min, lambda_max)``, unit-area units) defaults to the
        fitted ``(lambda_min_, lambda_max_)``.
        """
        if lambda_range is None:
            if not hasattr(self, "lambda_max_"):
                raise ValueError("pass lambda_range, or fit/load the descriptor first")
            lambda_range = (self.lambda_min_, self.lambda_max_)
        lambda_min, lambda_max = lambda_range
        return geometry_vectors(self.spectrum(shape), int(self.n_bases), float(lambda_min),
                                float(lambda_max), self.axis, bool(self.normalize_bands))

    # -- learning -------------------------------------------------------------------------
    def fit(self, shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None = None,
            **fit_params: Any) -> OSD:
        """Learn ``A`` from training shapes with ground truth.

        Parameters
        ----------
        shapes : sequence of Shape
            At least two.
        correspondences : sequence of (n_template,) int64
            ``template_to_vertex`` of each shape (``-1`` where absent).

        Returns
        -------
        self
        """
        if correspondences is None:
            raise ValueError("OSD.fit needs correspondences (template_to_vertex per shape)")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown OSD objective {self.objective!r}; choose one of "
                             f"{OBJECTIVES}")
        rng = np.random.default_rng(int(self.seed))
        triplets = sample_triplets(shapes, correspondences, self.n_anchors, self.positive_radius,
                                   self.negative_radius, self.max_pairs, self.geodesic_method,
                                   rng)
        spectra = [self.spectrum(s) for s in bar(shapes, desc="osd: spectra", leave=False)]
        scaled = [rescaled_spectrum(sp, "area")[0] for sp in spectra]
        lambda_max = float(min(ev[-1] for ev in scaled))
        lambda_min = LAMBDA_MIN_MARGIN * float(min(first_nonzero(ev) for ev in scaled))
        feats = [geometry_vectors(sp, int(self.n_bases), lambda_min, lambda_max, self.axis,
                                  bool(self.normalize_bands)) for sp in spectra]
        if len(triplets) < 2:
            raise ValueError("OSD.fit found no usable training triplets")
        n_feats = feats[0].shape[1]
        anchors, pos, neg = (np.empty((len(triplets), n_feats)) for _ in range(3))
        for s, g in enumerate(feats):
            rows = triplets.anchor_shape == s
            anchors[rows] = g[triplets.anchor[rows]]
            rows = triplets.other_shape == s
            pos[rows] = g[triplets.positive[rows]]
            neg[rows] = g[triplets.negative[rows]]
        diff_pos, diff_neg = anchors - pos, anchors - neg
        C_pos = diff_pos.T @ diff_pos / diff_pos.shape[0]
        C_neg = diff_neg.T @ diff_neg / diff_neg.shape[0]

        self.weights_ = _smallest_eigvecs(C_pos, C_neg, float(self.alpha), self.objective,
                                          int(self.n_components), float(self.regularization))
        self.lambda_min_ = lambda_min
        self.lambda_max_ = lambda_max
        self.fit_stats_ = {"n_triplets": len(triplets), "n_shapes": len(shapes),
                           "n_pairs": len(set(zip(triplets.anchor_shape.tolist(),
                                                  triplets.other_shape.tolist(), strict=True)))}
        logger.info("OSD fitted on %d shapes, %d pairs, %d triplets (lambda range %.4g-%.4g)",
                    len(shapes), self.fit_stats_["n_pairs"], len(triplets), lambda_min,
                    lambda_max)
        return self

    # -- computing ------------------------------------------------------------------------
    def _compute(self, shape: Shape) -> np.ndarray:
        return self.geometry_vectors(shape) @ self.weights_.T

    # -- persistence ----------------------------------------------------------------------
    def _state_arrays(self) -> dict[str, np.ndarray]:
        return {"weights": np.asarray(self.weights_, dtype=np.float64),
                "lambda_range": np.asarray([self.lambda_min_, self.lambda_max_],
                                           dtype=np.float64)}

    def weights_hash(self) -> str | None:
        """SHA-1 of the learned arrays (``None`` before fit/load)."""
        if not hasattr(self, "weights_"):
            return None
        digest = hashlib.sha1()
        for name, array in sorted(self._state_arrays().items()):
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    def save(self, path: str | Path) -> Path:
        """Write the learned state and parameters to an ``.npz`` file (no pickle)."""
        if not hasattr(self, "weights_"):
            raise ValueError("nothing to save: fit or load the OSD descriptor first")
        path = Path(path)
        meta = {"format": _FORMAT, "params": self.get_params()}
        np.savez(path, **self._state_arrays(),
                 meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    def load(self, path: str | Path) -> OSD:
        """Read weights written by :meth:`save`; parameters are restored from the file."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(bytes(data["meta"]).decode())
                weights = np.array(data["weights"], dtype=np.float64)
                lambda_min, lambda_max = (float(v) for v in data["lambda_range"])
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{path}: not an OSD weights file ({exc})") from exc
        if meta.get("format") != _FORMAT:
            raise ValueError(f"{path}: unknown OSD weights format {meta.get('format')!r}")
        self.set_params(**meta["params"])
        if weights.shape != (int(self.n_components), int(self.n_bases)):
            raise ValueError(f"{path}: weights have shape {weights.shape}, expected "
                             f"({self.n_components}, {self.n_bases})")
        self.weights_ = weights
        self.lambda_min_ = lambda_min
        self.lambda_max_ = lambda_max
        return self


def _pick(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One random ``True`` column per row of ``mask`` (``-1`` for rows without any)."""
    counts = mask.sum(axis=1)
    out = np.full(mask.shape[0], -1, dtype=np.int64)
    rows = np.flatnonzero(counts > 0)
    if rows.size:
        choice = np.floor(rng.random(rows.size) * counts[rows]).astype(np.int64)
        cums = np.cumsum(mask[rows], axis=1)
        out[rows] = np.argmax(cums > choice[:, None], axis=1)
    return out
