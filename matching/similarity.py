"""Similarity maps: descriptor distance from one reference point to every vertex.

The paper's Fig. 5 colours each vertex of the reference shape and of other shapes by
its descriptor distance to a reference vertex: a good descriptor is small only near the
reference point and at its true correspondents. :func:`similarity_maps` returns the raw
distances (kept for the report) and a normalised copy on a *common* scale for all the
shapes (:func:`common_scale`), so colours compare across shapes:

``"max"``
    divide by the largest distance over all shapes (values in ``[0, 1]``);
``"percentile"``
    divide by the ``percentile``-th percentile (default 99) over all shapes and clip at
    1 (robust to a few outlying vertices; the report's Fig. 5 uses the 20th);
``"none"``
    the raw distances.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shapebench.matching.nn import as_descriptors, paired_distances

SIMILARITY_NORMALIZATIONS = ("max", "percentile", "none")


@dataclass(frozen=True)
class SimilarityMaps:
    """Distances from a reference descriptor to every vertex of several shapes.

    Attributes
    ----------
    distances : list of (n_i,) float64
        Raw descriptor distances, one array per shape (computed from differences, so
        the reference vertex itself gets exactly 0).
    normalized : list of (n_i,) float64
        ``distances / scale`` (clipped at 1 for ``"percentile"``).
    scale : float
        The common divisor.
    normalization : str
    metric : str
    """

    distances: list[np.ndarray]
    normalized: list[np.ndarray]
    scale: float
    normalization: str
    metric: str


def common_scale(distances: Sequence[np.ndarray], normalization: str = "max",
                 percentile: float = 99.0) -> float:
    """The divisor that puts several shapes' similarity maps on one colour scale.

    The one normalisation of similarity maps in the package (the report's figures and
    viewer use it too).

    Parameters
    ----------
    distances : sequence of arrays
        Descriptor distances, one array per shape; non-finite values are ignored.
    normalization : {"max", "percentile", "none"}
        The largest distance, the ``percentile``-th percentile, or 1.
    percentile : float
        For ``"percentile"``, in ``[0, 100]``.

    Returns
    -------
    float > 0
        When the chosen statistic is not positive (e.g. a low percentile of mostly zero
        distances) the largest distance, and 1 when every distance is 0 (or none is finite).
    """
    if normalization not in SIMILARITY_NORMALIZATIONS:
        raise ValueError(f"unknown normalization {normalization!r}; "
                         f"choose from {SIMILARITY_NORMALIZATIONS}")
    if normalization == "none":
        return 1.0
    pooled = np.concatenate([np.asarray(d, dtype=np.float64).ravel() for d in distances]) \
        if len(distances) else np.zeros(0)
    pooled = pooled[np.isfinite(pooled)]
    if pooled.size == 0:
        return 1.0
    top = float(pooled.max())
    scale = top if normalization == "max" else float(np.percentile(pooled, percentile))
    if scale > 0:
        return scale
    return top if top > 0 else 1.0  # every distance is 0: nothing to normalise


def similarity_maps(reference: np.ndarray, descriptors: Sequence[np.ndarray],
                    metric: str = "euclidean", normalization: str = "max",
                    percentile: float = 99.0) -> SimilarityMaps:
    """Distance maps from a reference descriptor to every vertex of each shape.

    Parameters
    ----------
    reference : (d,) array
        The reference vertex's descriptor.
    descriptors : sequence of (n_i, d) arrays
        Descriptors of the shapes to colour (usually the reference shape first).
    metric : {"euclidean", "sqeuclidean", "cosine"}
    normalization : {"max", "percentile", "none"}
        See the module notes.
    percentile : float
        For ``"percentile"``.
    """
    if normalization not in SIMILARITY_NORMALIZATIONS:
        raise ValueError(f"unknown normalization {normalization!r}; "
                         f"choose from {SIMILARITY_NORMALIZATIONS}")
    if len(descriptors) == 0:
        raise ValueError("no descriptor arrays given")
    ref = as_descriptors(np.asarray(reference).reshape(1, -1), "reference descriptor")
    dists = []
    for n, desc in enumerate(descriptors):
        desc = as_descriptors(desc, f"descriptors[{n}]")
        pairs = np.stack([np.zeros(desc.shape[0], np.int64), np.arange(desc.shape[0])], axis=1)
        dists.append(paired_distances(ref, desc, pairs, metric))
    scale = common_scale(dists, normalization, percentile)
    normalized = [d / scale for d in dists]
    if normalization == "percentile":
        normalized = [np.minimum(n, 1.0) for n in normalized]
    return SimilarityMaps(dists, normalized, scale, normalization, metric)


def similarity_maps_from_vertex(descriptors: Sequence[np.ndarray], shape_index: int,
                                vertex: int, metric: str = "euclidean",
                                normalization: str = "max",
                                percentile: float = 99.0) -> SimilarityMaps:
    """:func:`similarity_maps` with ``descriptors[shape_index][vertex]`` as reference."""
    ref = np.asarray(descriptors[shape_index])[int(vertex)]
    return similarity_maps(ref, descriptors, metric, normalization, percentile)
