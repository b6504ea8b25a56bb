"""The four regions (biharmonic balls) of a block of vertices, and sums over them.

For a block of rows of the biharmonic distance matrix: the balls as boolean masks
(:func:`_ball_masks`: radii as fractions of the maximum distance, or adaptive radii that
hold fractions of the area, :func:`_area_radii`), or, when they are small, as sparse
shells (ball ``r`` minus ball ``r - 1``, :func:`_area_shells`, :func:`_mask_shells`)
whose products give every ball's sums at the cost of the outermost one
(:func:`_shell_sums`). :func:`shapebench.descriptors.triplet_cnn.features.region_statistics`
turns those sums into histograms and covariances.
"""

from __future__ import annotations

import numpy as np

from shapebench.descriptors.triplet_cnn.recipe import FeatureRecipe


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
