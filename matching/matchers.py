"""The built-in matchers, registered by name in :mod:`shapebench.matching.registry`.

``nn``, ``mutual_nn``
    Nearest neighbours in descriptor space (:func:`~shapebench.matching.nn.nearest_neighbor_match`).
``spectral``
    Spectral matching of descriptor candidates (Leordeanu & Hebert 2005; the paper's
    sparse matcher, :func:`~shapebench.matching.spectral.spectral_match`).
``fmap``
    Functional map from descriptors (:mod:`shapebench.matching.fmap`) turned into a
    point map at its basis size.
``zoomout``
    ZoomOut (Melzi et al. 2019). Alone it starts from ``fmap`` at ``k_start``; as a
    refiner (``"nn+zoomout"``) it starts from the previous matcher's point map, dense or
    sparse (a sparse map is first upsampled by a least-squares functional map on the
    matched points, with a basis small enough for them).
"""

from __future__ import annotations

import numpy as np

from shapebench.core.schema import Key
from shapebench.geometry.sampling import farthest_points, sample_partition_of_unity
from shapebench.matching.base import Matcher, MatcherInfo, MatchInput
from shapebench.matching.fmap import cached_operators
from shapebench.matching.nn import METRICS, Correspondence, nearest_neighbor_match
from shapebench.matching.nn_kernels import DEVICES, KERNELS, nearest_indices

FMAP_CITATION = ("M. Ovsjanikov et al. Functional maps: a flexible representation of maps between "
                 "shapes. SIGGRAPH 2012; D. Nogneng, M. Ovsjanikov. Informative descriptor "
                 "preservation via commutativity for shape matching. Eurographics 2017; J. Ren, "
                 "A. Poulenard, P. Wonka, M. Ovsjanikov. Continuous and orientation-preserving "
                 "correspondences via functional maps. SIGGRAPH Asia 2018")


SAMPLINGS = ("uniform", "fps", "fps_source", "fps_regions", "fps_smooth")
#: The samplings on farthest points
FPS_SAMPLINGS = tuple(s for s in SAMPLINGS if s.startswith("fps"))


def _all_vertices(corr_target: np.ndarray) -> np.ndarray:
    return np.arange(corr_target.size, dtype=np.int64)


def _nearest_samples(side: MatchInput, samples: np.ndarray) -> np.ndarray:
    """Each vertex's nearest sample (Euclidean, ties to the lowest; an index into
    ``samples``), ``(n,) int64``; memoised in this process, as the samples are."""
    points = np.asarray(side.shape.vertices, dtype=np.float64)
    return cached_operators("nearest samples", lambda p, s: nearest_indices(p, p[s]), points,
                            np.asarray(samples, dtype=np.int64))


def _sample_partition(side: MatchInput, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's nearest samples and their smooth weights
    (:func:`shapebench.geometry.sampling.sample_partition_of_unity`): ``(n, p) int64``
    indices into ``samples`` and ``(n, p) float64`` weights; memoised in this process."""
    points = np.asarray(side.shape.vertices, dtype=np.float64)
    return cached_operators("sample partition", sample_partition_of_unity, points,
                            np.asarray(samples, dtype=np.int64))


def _farthest_order(points: np.ndarray, n: int, first: int) -> np.ndarray:
    """``n`` Euclidean farthest points of ``points`` from ``first``, in the order picked
    (each prefix is itself a farthest-point sampling), ``(n,) int64``."""
    norms = np.einsum("ij,ij->i", points, points)

    def squared_distances(v: int) -> np.ndarray:  # the same order as distances, cheaper
        return np.maximum(norms - 2.0 * (points @ points[v]) + norms[v], 0.0)

    return farthest_points(squared_distances, n, first=first).astype(np.int64)


def _fps_order(side: MatchInput, n: int, seed: int) -> np.ndarray:
    """``min(n, n_vertices)`` farthest-point samples of a shape's vertices (Euclidean,
    seeded first point), in the order picked. Memoised in this process by the vertices'
    contents (each shape of a cell is in many of its pairs; 2,000 samples of a
    5,000-vertex shape cost about 0.04 s): :func:`shapebench.matching.fmap.cached_operators`."""
    if n >= side.n_vertices:
        return np.arange(side.n_vertices, dtype=np.int64)
    points = np.asarray(side.shape.vertices, dtype=np.float64)
    first = int(np.random.default_rng(seed).integers(side.n_vertices))
    return cached_operators("farthest points", _farthest_order, points, n=int(n), first=first)


def _fps_samples(side: MatchInput, n: int, seed: int) -> np.ndarray:
    """The samples of :func:`_fps_order`, sorted."""
    return np.sort(_fps_order(side, n, seed))


def _sample_counts(sizes: list[int], n_samples: int, samples_per_k: float | None) -> list[int]:
    """The samples of each basis size: ``n_samples``, or with ``samples_per_k`` the
    ``samples_per_k * k`` rounded up to an eighth of ``n_samples`` (at most 8 levels, from
    an eighth to all of ``n_samples``)."""
    if samples_per_k is None:
        return [n_samples] * len(sizes)
    grain = -(-n_samples // 8)
    return [min(n_samples, grain * max(1, int(np.ceil(samples_per_k * k / grain)))) for k in sizes]


class NearestNeighbor(Matcher):
    """Each source vertex (each query) to its nearest target vertex in descriptor space.

    Parameters
    ----------
    metric : {"euclidean", "sqeuclidean", "cosine"}
    mutual : bool
        Keep only mutual nearest neighbours (the others get target ``-1``).
    """

    info = MatcherInfo(name="nn", summary="nearest neighbour in descriptor space",
                       needs=("descriptors",))

    param_schema = {"metric": Key("str", choices=METRICS), "mutual": Key("bool")}

    def __init__(self, metric: str = "euclidean", mutual: bool = False) -> None:
        self.metric = metric
        self.mutual = mutual

    def uses_seed(self) -> bool:
        return False

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        dx = source.require_descriptors(self.name)
        dy = target.require_descriptors(self.name)
        if self.mutual or queries is None:
            corr = nearest_neighbor_match(dx, dy, self.metric, self.mutual)
        else:
            q = np.asarray(queries, dtype=np.int64)
            corr = nearest_neighbor_match(dx[q], dy, self.metric)
            corr = Correspondence(q, corr.target, corr.confidence, corr.matcher, corr.params)
        return Correspondence(corr.source, corr.target, corr.confidence, self.name, self.get_params())


class MutualNearestNeighbor(NearestNeighbor):
    """Mutual nearest neighbours only (``i -> j`` and ``j -> i``); others get ``-1``."""

    info = MatcherInfo(name="mutual_nn", summary="mutual nearest neighbours in descriptor space",
                       needs=("descriptors",))

    def __init__(self, metric: str = "euclidean", mutual: bool = True) -> None:
        super().__init__(metric, mutual)


class Spectral(Matcher):
    """Spectral matching of ``n_points`` source points (Euclidean FPS among the queries).

    Parameters are those of :func:`~shapebench.matching.spectral.spectral_match` plus
    ``n_points`` (the paper: 100).
    """

    info = MatcherInfo(
        name="spectral", needs=("descriptors", "geodesics"),
        citation="M. Leordeanu, M. Hebert. A spectral technique for correspondence problems "
                 "using pairwise constraints. ICCV 2005",
        summary="sparse: leading eigenvector of the pairwise geodesic-consistency matrix")

    def __init__(self, n_points: int = 100, k: int = 10, sigma: float | None = None,
                 relative_sigma: float = 0.05, diagonal: str = "zero",
                 metric: str = "euclidean") -> None:
        self.n_points = n_points
        self.k = k
        self.sigma = sigma
        self.relative_sigma = relative_sigma
        self.diagonal = diagonal
        self.metric = metric

    def source_points(self, source: MatchInput, queries: np.ndarray | None, seed: int) -> np.ndarray:
        pool = np.arange(source.n_vertices) if queries is None else np.unique(queries)
        if pool.size <= self.n_points:
            return pool
        first = int(np.random.default_rng(seed).integers(pool.size))
        picked = farthest_points(source.shape.vertices[pool], int(self.n_points), first=first)
        return np.sort(pool[picked])

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        from shapebench.matching.spectral import spectral_match

        points = self.source_points(source, queries, seed)
        src_geo = source.geodesics(points)[:, points]
        corr = spectral_match(source.require_descriptors(self.name),
                              target.require_descriptors(self.name), points, src_geo,
                              target.geodesics, k=self.k, sigma=self.sigma,
                              relative_sigma=self.relative_sigma, diagonal=self.diagonal,
                              metric=self.metric)
        return Correspondence(corr.source, corr.target, corr.confidence, self.name,
                              {**self.get_params(), **corr.params})


class FunctionalMap(Matcher):
    """Functional map from descriptors (:func:`shapebench.matching.fmap.fmap_from_descriptors`).

    The point map is the standard conversion at basis size ``k``. Defaults are pyFM's
    standard pipeline: ``k = 30``, weights ``descriptors 1, laplacian 0.1, commutativity 1,
    orientation 1``, resolvent Laplacian mask.
    """

    info = MatcherInfo(name="fmap", needs=("descriptors", "spectra"), dense=True,
                       citation=FMAP_CITATION,
                       summary="functional map: descriptor preservation + Laplacian, descriptor "
                               "and orientation commutativity, exact quadratic solve")

    param_schema = {"nn_kernel": Key("str", choices=KERNELS), "device": Key("str", choices=DEVICES)}

    def __init__(self, k: int = 30, descriptor_weight: float = 1.0, laplacian_weight: float = 0.1,
                 commutativity_weight: float = 1.0, orientation_weight: float = 1.0,
                 laplacian: str = "resolvent", descriptor_step: int = 1,
                 nn_kernel: str = "fused", device: str = "cpu") -> None:
        self.k = k
        self.descriptor_weight = descriptor_weight
        self.laplacian_weight = laplacian_weight
        self.commutativity_weight = commutativity_weight
        self.orientation_weight = orientation_weight
        self.laplacian = laplacian
        self.descriptor_step = descriptor_step
        self.nn_kernel = nn_kernel
        self.device = device

    def fmap(self, source: MatchInput, target: MatchInput) -> np.ndarray:
        """The functional map ``(k, k)`` (pull-back from target to source coefficients)."""
        from shapebench.matching.fmap import fmap_from_descriptors

        k = int(self.k)
        return fmap_from_descriptors(
            source.spectrum(k), target.spectrum(k), source.require_descriptors(self.name),
            target.require_descriptors(self.name), k,
            descriptor_weight=self.descriptor_weight, laplacian_weight=self.laplacian_weight,
            commutativity_weight=self.commutativity_weight,
            orientation_weight=self.orientation_weight, laplacian=self.laplacian,
            descriptor_step=int(self.descriptor_step), shape_source=source.shape,
            shape_target=target.shape)

    def uses_seed(self) -> bool:
        return False

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        from shapebench.matching.zoomout import correspondence_from_fmap

        C = self.fmap(source, target)
        return correspondence_from_fmap(C, source.spectrum(C.shape[0]).evecs,
                                        target.spectrum(C.shape[1]).evecs, self.name,
                                        self.get_params(), nn_kernel=self.nn_kernel,
                                        device=self.device)


class ZoomOut(Matcher):
    """ZoomOut refinement (Melzi et al. 2019): ``k_start -> k_end`` by ``step``.

    Parameters
    ----------
    k_start, k_end, step : int
        Basis schedule, default 30 -> 140 by 5. pyFM's standard pipeline stops at 100
        (``fit(K=30)`` then ``zoomout_refine(nit=14, step=5)``); the larger final basis
        lowered the mean error on FAUST_r test pairs by about 4 % (tests/matching/
        test_pyfm_reference.py gives both).
    n_samples : int or None
        Run the iterations on this many sampled vertices (seeded), by ``sampling``.
    sampling : {"uniform", "fps", "fps_source", "fps_regions", "fps_smooth"}
        ``"uniform"``: a uniform sample of source vertices mapped onto all target vertices.
        ``"fps"``: the sampled ZoomOut of Melzi et al. (farthest-point samples on both
        shapes, iterations from samples to samples, one full point-map step at the end);
        ``"fps_source"``: farthest-point source samples onto all target vertices;
        ``"fps_regions"``: as ``"fps"``, each functional map the projection of the map
        extended from every source sample to the vertices nearest to it
        (:func:`shapebench.matching.zoomout.zoomout`'s ``sample_regions``) instead of the
        least squares on the samples; ``"fps_smooth"``: as ``"fps_regions"``, each
        vertex's mass shared among its 4 nearest samples by smooth weights that sum to 1
        (:func:`shapebench.geometry.sampling.sample_partition_of_unity`; the map extended
        smoothly from the samples rather than piecewise constant; on FAUST_r less
        accurate than ``"fps_regions"`` at every sample count measured).
        docs/matching_core.md gives the cost and accuracy of each.
    samples_per_k : float or None
        With a farthest-point ``sampling``: grow the samples with the basis, basis size
        ``k`` fitted on the first ``samples_per_k * k`` farthest points of each shape
        (rounded up to an eighth of ``n_samples``, at most ``n_samples``); ``None``, the
        default: ``n_samples`` at every size. A step costs the square of its samples, and
        the large sizes cost the most (docs/matching_core.md gives the measured effect).
    nn_kernel : {"cells", "fused", "blocks", "ivf"}
        Nearest-neighbour kernel of the point-map steps
        (:mod:`shapebench.matching.nn_kernels`): ``"cells"`` (the default) is the fused
        kernel's exact answer with the work pruned by cells of each shape's largest basis
        (from the first of a run's several steps); ``"fused"`` ranks every target at every step;
        ``"blocks"`` is the general distance blocks, kept for side-by-side benchmarks.
    device : {"cpu", "cuda", "auto"}
        Where the point-map steps run (torch on CUDA for ``"cuda"``; ``"auto"`` picks CUDA
        when torch sees a device).
    fmap_params : dict or None
        Parameters of the initial ``fmap`` when ZoomOut is used alone.
    bijective : bool
        Bidirectional iterations (:func:`shapebench.matching.zoomout.zoomout`); off by
        default, as in pyFM's standard pipeline.
    descriptor_weight : float
        Weight of a descriptor term in every point-map step
        (:func:`shapebench.matching.zoomout.pointmap_from_fmap_and_descriptors`): 0, the
        default, is the standard ZoomOut; > 0 needs descriptors and keeps more of their
        detail than a spectral basis of ``k_end`` functions can carry (for learned
        descriptors; docs/diffusionnet.md gives the measured effect and how it was chosen).
    """

    info = MatcherInfo(
        name="zoomout", needs=("descriptors", "spectra"), refiner=True, dense=True,
        citation="S. Melzi, J. Ren, E. Rodola, A. Sharma, P. Wonka, M. Ovsjanikov. ZoomOut: "
                 "spectral upsampling for efficient shape correspondence. SIGGRAPH Asia 2019",
        summary="alternate point map and functional map while growing the basis; alone, "
                "starts from fmap")

    param_schema = {"k_start": Key("int", low=1), "k_end": Key("int", low=1),
                    "step": Key("int", low=1), "n_samples": Key("int", low=1, none=True),
                    "bijective": Key("bool"), "descriptor_weight": Key("float", low=0.0),
                    "sampling": Key("str", choices=SAMPLINGS),
                    "nn_kernel": Key("str", choices=KERNELS), "device": Key("str", choices=DEVICES),
                    "samples_per_k": Key("float", low=0.0, none=True)}

    def __init__(self, k_start: int = 30, k_end: int = 140, step: int = 5,
                 n_samples: int | None = None, fmap_params: dict | None = None,
                 bijective: bool = False, descriptor_weight: float = 0.0,
                 sampling: str = "uniform", nn_kernel: str = "cells", device: str = "cpu",
                 samples_per_k: float | None = None) -> None:
        self.k_start = k_start
        self.k_end = k_end
        self.step = step
        self.n_samples = n_samples
        self.fmap_params = fmap_params
        self.bijective = bijective
        self.descriptor_weight = descriptor_weight
        self.sampling = sampling
        self.nn_kernel = nn_kernel
        self.device = device
        self.samples_per_k = samples_per_k

    def _run(self, source: MatchInput, target: MatchInput, seed: int, **start) -> Correspondence:
        from shapebench.matching.zoomout import correspondence_from_fmap, zoomout

        sx, sy = source.spectrum(int(self.k_end)), target.spectrum(int(self.k_end))
        k0 = start.pop("k_start", int(self.k_start))
        w = float(self.descriptor_weight)
        if w < 0:
            raise ValueError(f"{self.name}: descriptor_weight must be >= 0, got {w}")
        if w > 0:
            start["descriptors_source"] = source.require_descriptors(self.name)
            start["descriptors_target"] = target.require_descriptors(self.name)
        if self.sampling not in SAMPLINGS:
            raise ValueError(f"{self.name}: sampling must be one of {SAMPLINGS}, got {self.sampling!r}")
        n_samples = self.n_samples
        if self.samples_per_k is not None and (self.sampling == "uniform" or n_samples is None):
            raise ValueError(f"{self.name}: samples_per_k needs n_samples and a farthest-point "
                             f"sampling ({', '.join(map(repr, FPS_SAMPLINGS))}), got "
                             f"sampling={self.sampling!r}, n_samples={n_samples}")
        if self.sampling in FPS_SAMPLINGS and n_samples is not None:
            start["sample_levels"] = self._sample_levels(source, target, k0, int(n_samples), seed)
            n_samples = None
        result = zoomout(sx.evecs, sy.evecs, k0, int(self.k_end), int(self.step),
                         mass_source=sx.mass, n_samples=n_samples, seed=seed,
                         progress=False, bijective=bool(self.bijective), mass_target=sy.mass,
                         descriptor_weight=w, nn_kernel=self.nn_kernel, device=self.device,
                         **start)
        return correspondence_from_fmap(result.fmap, sx.evecs, sy.evecs, self.name,
                                        self.get_params(), point_map=result.point_map)

    def _sample_levels(self, source: MatchInput, target: MatchInput, k0: int, n_samples: int,
                       seed: int) -> list:
        """The farthest-point samples of each basis size (nested prefixes of one sampling
        per shape: :func:`_sample_counts`), grouped into
        :class:`~shapebench.matching.zoomout.SampleLevel` s."""
        from shapebench.matching.zoomout import SampleLevel, zoomout_sizes

        sizes = zoomout_sizes(k0, int(self.k_end), int(self.step)) or [int(self.k_end)]
        counts = _sample_counts(sizes, n_samples, self.samples_per_k)
        order_x = _fps_order(source, n_samples, seed)
        order_y = _fps_order(target, n_samples, seed + 1) if self.sampling != "fps_source" else None
        levels = []
        for i, (k, count) in enumerate(zip(sizes, counts, strict=True)):
            if i + 1 < len(sizes) and counts[i + 1] == count:
                continue  # the level goes on to a larger size
            samples_x = np.sort(order_x[:count])
            regions = weights = None
            if self.sampling == "fps_regions":
                regions = _nearest_samples(source, samples_x)
            elif self.sampling == "fps_smooth":
                regions, weights = _sample_partition(source, samples_x)
            levels.append(SampleLevel(
                k, samples_x, None if order_y is None else np.sort(order_y[:count]), regions,
                weights))
        return levels

    def uses_seed(self) -> bool:
        """Only a sampled run draws from the seed (its samples); the initial ``fmap`` and
        the cells kernel's k-means (its own fixed seed, exact either way) do not."""
        return self.n_samples is not None

    def match(self, source: MatchInput, target: MatchInput, queries: np.ndarray | None = None,
              seed: int = 0) -> Correspondence:
        params = {"k": int(self.k_start), "nn_kernel": self.nn_kernel, "device": self.device,
                  **(self.fmap_params or {})}
        C = FunctionalMap(**params).fmap(source, target)
        return self._run(source, target, seed, fmap=C, k_start=C.shape[0])

    def refine(self, source: MatchInput, target: MatchInput, initial: Correspondence,
               seed: int = 0) -> Correspondence:
        from shapebench.matching.zoomout import fmap_from_pointmap

        ok = initial.target >= 0
        rows, targets = initial.source[ok], initial.target[ok]
        if rows.size == 0:
            raise ValueError(f"{initial.matcher}: no matched points to refine")
        sx, sy = source.spectrum(int(self.k_end)), target.spectrum(int(self.k_end))
        if rows.size == source.n_vertices and np.array_equal(np.sort(rows), _all_vertices(rows)):
            order = np.argsort(rows)
            C0 = fmap_from_pointmap(targets[order], sx.evecs, sy.evecs, int(self.k_start),
                                    mass_source=sx.mass)
        else:
            # a sparse map: fit a basis small enough for the points (4 per coefficient)
            k0 = int(max(2, min(self.k_start, rows.size // 4)))
            C0 = fmap_from_pointmap(targets, sx.evecs, sy.evecs, k0, mass_source=sx.mass, rows=rows)
        return self._run(source, target, seed, fmap=C0, k_start=C0.shape[0])
