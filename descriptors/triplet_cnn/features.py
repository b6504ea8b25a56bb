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

The pieces, by layer: :mod:`.recipe` (what defines the feature: :class:`FeatureRecipe`,
the named :data:`RECIPES`, the fitted :class:`FeatureNormalisation`), :mod:`.signatures`
(per-vertex signatures and their bins), :mod:`.regions` (the balls and sums over them),
and this module: the region statistics, the images, the normalisation fitted on training
shapes and the features of a shape. Every name of those modules used before the split
is importable from here.
"""

from __future__ import annotations

import logging

import numpy as np

from shapebench.descriptors.triplet_cnn.recipe import (  # noqa: F401 - re-exported
    BIN_EDGE_MODES,
    COV_CENTERS,
    IMAGE_SIZE,
    INPUT_NORMS,
    LAYOUTS,
    RADIUS_MODES,
    RECIPES,
    SIGNATURE_KINDS,
    FeatureNormalisation,
    FeatureRecipe,
    get_recipe,
    recipe_summary,
    with_overrides,
)
from shapebench.descriptors.triplet_cnn.regions import (  # noqa: F401 - re-exported
    SPARSE_BALL_DENSITY,
    _area_radii,
    _area_shells,
    _ball_masks,
    _mask_shells,
    _shell_sums,
    _shells_csr,
    _sparse_enough,
)
from shapebench.descriptors.triplet_cnn.signatures import (  # noqa: F401 - re-exported
    ORIENTATION_ENERGIES,
    SOFT_UNITS,
    _even_subsample,
    bin_indices,
    orientation_signature,
    paper_hks,
    paper_hks_times,
    scaled_orientation,
    signature_matrix,
    soft_bin_weights,
    standardized_signature,
)
from shapebench.geometry.biharmonic import biharmonic_distances, max_biharmonic_distance
from shapebench.geometry.cache import Cache, resolve_cache
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import Spectrum, compute_spectrum

logger = logging.getLogger(__name__)

FEATURES_VERSION = 1  # of the features cached by multiscale_features(store=True)


# -- region statistics ---------------------------------------------------------------------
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


# -- images --------------------------------------------------------------------------------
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
