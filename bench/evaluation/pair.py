"""The inputs of one evaluated pair, computed lazily and cached: the bottom of ``bench/``.

A :class:`Pair` is what the protocol hands to matchers and to every
:class:`~shapebench.evaluation.metrics.Metric`: the two dataset records, their ground truth, the
query points, and accessors for the expensive inputs (descriptors, spectra, geodesic
rows, normalisers), each computed on first use, timed as its own stage and cached on
disk by shape hash + parameters (:class:`~shapebench.geometry.cache.Cache`), so that
other cells and metrics reuse them.

This module also loads datasets (one per process and spec) for the layers above it.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shapebench.datasets.base import ground_truth_pairs, template_pairs
from shapebench.datasets.registry import load_dataset
from shapebench.evaluation.config import DatasetSpec
from shapebench.evaluation.timings import Timings
from shapebench.geometry.cache import Cache
from shapebench.geometry.geodesics import GeodesicSolver, geodesic_diameter
from shapebench.geometry.sampling import farthest_points
from shapebench.geometry.spectrum import compute_spectrum


# -- datasets -----------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _load_dataset_cached(spec_json: str):
    spec = json.loads(spec_json)
    return load_dataset(spec["name"], root=spec["root"], **spec["options"])


def load_dataset_spec(spec: DatasetSpec):
    """The :class:`~shapebench.datasets.base.Dataset` a spec names (cached per process)."""
    return _load_dataset_cached(json.dumps({"name": spec.name, "root": spec.root,
                                            "options": spec.options}, sort_keys=True))


def clear_dataset_cache() -> None:
    """Forget the datasets loaded by this process (their files may have changed)."""
    _load_dataset_cached.cache_clear()


# -- geodesics ------------------------------------------------------------------------
#: What replaces fast marching on a mesh it cannot handle (the pair's rows name it).
GEODESIC_FALLBACK = "heat"


def _rows_request(shape, sources: np.ndarray, method: str) -> tuple:
    """The cache request of :func:`geodesic_rows`: ``get_or_compute``'s positional
    arguments (``kind, hash, params, version, compute``)."""
    sources = np.asarray(sources, dtype=np.int64)

    def compute():
        result = GeodesicSolver(shape, method=method, fallback=GEODESIC_FALLBACK).distances(sources)
        return {"distances": result.distances.astype(np.float32),
                "solver": np.frombuffer(result.solver.encode(), dtype=np.uint8)}

    params = {"method": method, "sources": sources, "fallback": GEODESIC_FALLBACK}
    return "geodesic_rows", shape.hash, params, 1, compute


ROWS_REQUIRED = ("distances", "solver")


def geodesic_rows(shape, sources: np.ndarray, method: str) -> tuple[np.ndarray, str]:
    """Geodesic distances ``(len(sources), n_vertices) float32`` from ``sources``, cached.

    Returns the distances and the solver that produced them: with ``method="fmm"`` on a
    mesh fast marching cannot handle, the :data:`GEODESIC_FALLBACK` method (with a
    warning), named ``"heat:... [fallback from fmm]"``.
    """
    arrays = Cache.default().get_or_compute(*_rows_request(shape, sources, method),
                                            required=ROWS_REQUIRED)
    return arrays["distances"], bytes(arrays["solver"]).decode()


def ensure_geodesic_rows(shape, sources: np.ndarray, method: str) -> bool:
    """:func:`geodesic_rows` computed into the disk cache if they are not there, not read
    if they are (:meth:`~shapebench.geometry.cache.Cache.ensure`); whether they were
    computed."""
    return Cache.default().ensure(*_rows_request(shape, sources, method),
                                  required=ROWS_REQUIRED)


@functools.lru_cache(maxsize=64)
def _diameter(shape_hash: str, method: str, shape_ref: Any) -> float:
    """The geodesic diameter estimate of a shape (up to 6 solves), memoised in the process
    and cached on disk: a map shard computes it for its targets, and the cell that scores
    the maps reads it rather than solving again on its one core."""
    def compute():
        value = geodesic_diameter(shape_ref.shape, method=method, fallback=GEODESIC_FALLBACK)
        return {"diameter": np.array([value], dtype=np.float64)}

    params = {"method": method, "fallback": GEODESIC_FALLBACK, "estimate": "farthest sweeps"}
    arrays = Cache.default().get_or_compute("geodesic_diameter", shape_hash, params, 1, compute,
                                            required={"diameter": ((1,), "float64")})
    return float(arrays["diameter"][0])


class _ShapeRef:
    """Hashable wrapper so a Shape can key an lru_cache by its content hash."""

    def __init__(self, shape) -> None:
        self.shape = shape

    def __hash__(self) -> int:
        return hash(self.shape.hash)

    def __eq__(self, other) -> bool:
        return isinstance(other, _ShapeRef) and other.shape.hash == self.shape.hash


def normalisers(shape, method: str) -> dict[str, float]:
    """Geodesic-error normalisers of a target shape: ``sqrt_area`` and ``geodesic_diameter``."""
    return {"sqrt_area": float(np.sqrt(shape.area)),
            "geodesic_diameter": _diameter(shape.hash, method, _ShapeRef(shape))}


#: Query points already drawn in this process, by their inputs' contents (a source shape
#: is in many pairs of a cell, with the same ground-truth vertices and seed).
_QUERIES: dict[tuple, np.ndarray] = {}
_QUERIES_MAX = 4096


def query_points(source_vertices: np.ndarray, shape, max_queries: int, seed: int) -> np.ndarray:
    """Indices into ``source_vertices``: a Euclidean farthest-point subset of at most ``max_queries``.

    The first point is drawn with ``seed``; the result is sorted. Memoised in the process
    by the shape's hash and the contents of ``source_vertices``.
    """
    n = len(source_vertices)
    if n <= max_queries:
        return np.arange(n)
    source_vertices = np.ascontiguousarray(source_vertices, dtype=np.int64)
    key = (shape.hash, int(max_queries), int(seed),
           hashlib.sha1(source_vertices.tobytes()).hexdigest())
    if key not in _QUERIES:
        first = int(np.random.default_rng(seed).integers(n))
        picked = farthest_points(shape.vertices[source_vertices], max_queries, first=first)
        if len(_QUERIES) >= _QUERIES_MAX:
            _QUERIES.pop(next(iter(_QUERIES)))  # the oldest
        _QUERIES[key] = np.sort(picked)
    return _QUERIES[key].copy()


def aligned_ground_truth(a, b, link: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray | None]:
    """Ground-truth pairs ``(n, 2)`` and, row-aligned, B's symmetric targets ``(n,)`` or None.

    Uses the template points present in A, B (and B's symmetric map, when it has one);
    records of two templates use the dataset's ``link`` between them
    (:attr:`~shapebench.datasets.base.Dataset.template_links`; no symmetric targets).
    """
    if link is not None and a.template != b.template:
        return ground_truth_pairs(a, b, link=link), None
    if b.symmetric_to_vertex is None or a.template_to_vertex.shape != b.symmetric_to_vertex.shape:
        return ground_truth_pairs(a, b), None
    ground_truth_pairs(a, b)  # raises the dataset's error for pairs without shared ground truth
    pairs = template_pairs(a.template_to_vertex, b.template_to_vertex, b.symmetric_to_vertex)
    return pairs[:, :2], pairs[:, 2]


# -- one pair -------------------------------------------------------------------------
@dataclass
class Pair:
    """One ordered pair ``(source, target)`` of dataset records and its lazy inputs.

    Attributes
    ----------
    source, target : MeshRecord
    ground_truth : (n, 2) int64
        Source and target vertices of the template points present in both.
    symmetric_targets : (n,) int64 or None
        Row-aligned targets of the left-right flipped ground truth, where the dataset has
        a symmetric map.
    queries : (q,) int64
        Rows of ``ground_truth`` the pair is scored at: at most ``max_queries``,
        farthest-point sampled with ``seed``.
    geodesic_method : str
        The solver asked for (rows name the one that produced them).
    descriptor : Descriptor or None
        The cell's descriptor (``None`` in method cells).
    """

    source: Any
    target: Any
    geodesic_method: str
    timings: Timings
    max_queries: int = 1000
    seed: int = 0
    descriptor: Any = None
    cuda: bool = False
    link: np.ndarray | None = None  # the dataset's template link, for records of two templates
    ground_truth: np.ndarray = field(init=False)
    symmetric_targets: np.ndarray | None = field(init=False)
    queries: np.ndarray = field(init=False)
    _descriptors: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.ground_truth, self.symmetric_targets = aligned_ground_truth(self.source, self.target,
                                                                         self.link)
        if len(self.ground_truth) == 0:
            raise ValueError(f"{self.source.name} and {self.target.name} share no ground-truth points")
        self.queries = query_points(self.ground_truth[:, 0], self.source.shape, self.max_queries,
                                    self.seed)

    @property
    def names(self) -> tuple[str, str]:
        return self.source.name, self.target.name

    def descriptors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(n_source, d)`` and ``(n_target, d)`` descriptors of the cell's descriptor."""
        if self._descriptors is None:
            if self.descriptor is None:
                raise ValueError("this cell has no descriptor (an end-to-end method cell)")
            if self.descriptor.info.kind in ("spectral", "learned"):
                self.spectra()
            with self.timings.stage("descriptor_compute", cuda=self.cuda):
                self._descriptors = (self.descriptor.compute_cached(self.source.shape),
                                     self.descriptor.compute_cached(self.target.shape))
        return self._descriptors

    def spectra(self):
        """Laplace-Beltrami spectra of both shapes (cached on disk)."""
        with self.timings.stage("spectrum"):
            return compute_spectrum(self.source.shape), compute_spectrum(self.target.shape)

    def geodesic_rows(self, sources: np.ndarray, on: str = "target") -> tuple[np.ndarray, str]:
        """Geodesic rows ``(len(sources), n_vertices)`` on one shape, and the solver's name."""
        shape = self.target.shape if on == "target" else self.source.shape
        with self.timings.stage("geodesics"):
            return geodesic_rows(shape, sources, self.geodesic_method)

    def ensure_geodesic_rows(self, sources: np.ndarray, on: str = "target") -> bool:
        """The rows of :meth:`geodesic_rows` into the disk cache, without reading them
        where they are already there (a metric's :meth:`~shapebench.evaluation.metrics.Metric.warm`)."""
        shape = self.target.shape if on == "target" else self.source.shape
        with self.timings.stage("geodesics"):
            return ensure_geodesic_rows(shape, sources, self.geodesic_method)

    def normalisers(self) -> dict[str, float]:
        """The target's geodesic-error normalisers (``sqrt_area``, ``geodesic_diameter``)."""
        with self.timings.stage("geodesics"):
            return normalisers(self.target.shape, self.geodesic_method)


@dataclass
class PairCorrespondence:
    """Predicted matches of one pair at (some of) its query points.

    ``rows`` indexes :attr:`Pair.ground_truth` (the query points the method matched: a
    sparse matcher leaves some out); ``predicted`` holds the target vertex of each.
    """

    rows: np.ndarray
    predicted: np.ndarray
    coverage: float = 1.0
