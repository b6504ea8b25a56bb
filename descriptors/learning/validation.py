"""A validation metric that still discriminates late in a training: the geodesic error of
the validation pairs' nearest-neighbour maps.

Hit rates at rank 50 saturate early (0.96 after 100 DiffusionNet steps on FAUST_r); the
geodesic error of the maps keeps falling as the descriptor sharpens. For every ordered
pair (A, B) of validation shapes, ``n_points`` template points with ground truth on every
validation shape are mapped from A to B by nearest neighbour in descriptor space
(:func:`shapebench.matching.nn_kernels.nearest_indices`), and the error of each is the
geodesic distance on B between the mapped vertex and the true one, divided by
``sqrt(area(B))`` (the field's normalisation). The distances from the true vertices are
computed once, when the metric is built (``GeodesicSolver``, heat method by default).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from shapebench.geometry.geodesics import GeodesicSolver
from shapebench.geometry.shape import Shape

#: The history field of :class:`GeodesicValidation` (x1: multiply by 100 for the tables).
METRIC = "val_geo_error"


class GeodesicValidation:
    """Mean geodesic error of nearest-neighbour maps between validation shapes.

    Parameters
    ----------
    shapes : sequence of Shape
        The validation shapes (at least two).
    template_to_vertex : sequence of (n_template,) int arrays
        Ground truth of each shape (``-1``: no vertex for that template point).
    n_points : int
        Template points evaluated per pair (drawn with ``seed`` among those every shape
        has; all of them when fewer).
    seed : int
    method : str
        Geodesic method (``"heat"``, ``"fmm"``, ``"dijkstra"``).

    Attributes
    ----------
    points_ : (n_points,) int64
        The template points used.
    solver_ : str
        The geodesic solver that produced the distances.
    """

    def __init__(self, shapes: Sequence[Shape], template_to_vertex: Sequence[np.ndarray],
                 n_points: int = 500, seed: int = 0, method: str = "heat") -> None:
        shapes = list(shapes)
        if len(shapes) < 2 or len(template_to_vertex) != len(shapes):
            raise ValueError("GeodesicValidation needs two or more shapes, each with its "
                             "ground truth")
        t2v = [np.asarray(t, dtype=np.int64) for t in template_to_vertex]
        n_template = min(t.size for t in t2v)
        common = np.flatnonzero(np.all([t[:n_template] >= 0 for t in t2v], axis=0))
        if common.size == 0:
            raise ValueError("the validation shapes share no ground-truth template point")
        rng = np.random.default_rng([seed, 0x6e0])
        if common.size > n_points:
            common = np.sort(rng.choice(common, n_points, replace=False))
        self.points_ = common
        self._vertices = [t[common] for t in t2v]  # (n_points,) vertex of each point
        self._distances = []  # (n_points, n_vertices) float32 per shape, / sqrt(area)
        solver = ""
        for shape, verts in zip(shapes, self._vertices, strict=True):
            geo = GeodesicSolver(shape, method=method)
            result = geo.distances(verts)
            area = float(shape.area)
            self._distances.append((result.distances / np.sqrt(area)).astype(np.float32))
            solver = result.solver
        self.solver_ = solver

    @property
    def n_shapes(self) -> int:
        return len(self._vertices)

    def __call__(self, descriptors: Sequence[np.ndarray]) -> dict[str, float]:
        """``{"val_geo_error": mean error}`` over all ordered pairs.

        Parameters
        ----------
        descriptors : sequence of (n_vertices_i, d) float32
            One array per validation shape, in the order given at construction.
        """
        from shapebench.matching.nn_kernels import nearest_indices

        if len(descriptors) != self.n_shapes:
            raise ValueError(f"expected descriptors of {self.n_shapes} shapes, got "
                             f"{len(descriptors)}")
        errors = []
        rows = np.arange(self.points_.size)
        for a, desc_a in enumerate(descriptors):
            queries = np.asarray(desc_a, dtype=np.float32)[self._vertices[a]]
            for b, desc_b in enumerate(descriptors):
                if a == b:
                    continue
                mapped = nearest_indices(queries, np.asarray(desc_b, dtype=np.float32))
                errors.append(self._distances[b][rows, mapped])
        return {METRIC: float(np.mean(np.concatenate(errors)))}

