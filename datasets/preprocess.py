"""Optional preprocessing, as the paper does: decimate, then rescale; cached on disk.

:func:`decimate` reduces a mesh to at most ``max_vertices`` vertices (10,000 in the
paper) with pymeshlab's quadric edge collapse. Collapsed edges end on one of their two
original vertices (``optimalplacement=False``), so every decimated vertex *is* an
original vertex; ground truth is carried along by :func:`carry_ground_truth`: each
original vertex maps to the decimated vertex at its position if it survived, else to
the nearest decimated vertex (Euclidean), and ``template_to_vertex`` (and
``symmetric_to_vertex``) are composed with that map.

:func:`preprocess_record` then optionally rescales to unit area or unit geodesic
diameter (:mod:`shapebench.geometry.normalize`). The result (vertices, faces, vertex
map, scale) is cached by the original shape's content hash and the parameters
(:mod:`shapebench.geometry.cache`, kind ``"datasets/preprocess"``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from shapebench.datasets.base import Dataset, MeshRecord
from shapebench.geometry.bars import bar
from shapebench.geometry.cache import resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

PREPROCESS_VERSION = 1
#: The paper's vertex budget (``max_vertices=PAPER_MAX_VERTICES``).
PAPER_MAX_VERTICES = 10_000
NORMALIZATIONS = ("area", "geodesic_diameter")
#: pymeshlab quadric edge collapse settings (recorded in the cache key).
DECIMATION_PARAMS = {"qualitythr": 0.3, "preserveboundary": True, "preservenormal": True,
                     "preservetopology": True, "optimalplacement": False,
                     "planarquadric": True, "autoclean": True}
_MAX_ROUNDS = 6


@dataclass(frozen=True)
class Decimated:
    """A decimated shape and where each original vertex went.

    Attributes
    ----------
    shape : Shape
    vertex_map : (n_original_vertices,) int64
        The decimated vertex each original vertex maps to (itself where it survived,
        else the nearest).
    """

    shape: Shape
    vertex_map: np.ndarray


def decimate(shape: Shape, max_vertices: int) -> Decimated:
    """Quadric-edge-collapse decimation to at most ``max_vertices`` vertices.

    A shape that already has ``max_vertices`` vertices or fewer is returned unchanged
    (identity map). Otherwise the target face count starts at the shape's face/vertex
    ratio times ``max_vertices`` and is lowered until the vertex count fits (at most a
    few rounds; the result usually lands within 1% below ``max_vertices``).

    Returns
    -------
    Decimated
    """
    if max_vertices < 4:
        raise ValueError(f"max_vertices must be at least 4, got {max_vertices}")
    n = shape.n_vertices
    if n <= max_vertices:
        return Decimated(shape, np.arange(n, dtype=np.int64))
    import pymeshlab
    from scipy.spatial import cKDTree

    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(shape.vertices, shape.faces))
    target_faces = int(shape.n_faces * max_vertices / n)
    for _ in range(_MAX_ROUNDS):
        meshes.meshing_decimation_quadric_edge_collapse(targetfacenum=max(target_faces, 4),
                                                        **DECIMATION_PARAMS)
        meshes.meshing_remove_unreferenced_vertices()
        current = meshes.current_mesh().vertex_number()
        if current <= max_vertices:
            break
        target_faces = int(meshes.current_mesh().face_number() * max_vertices / current * 0.995)
    else:
        raise RuntimeError(f"decimation of {shape.name!r} did not reach {max_vertices} vertices "
                           f"(stopped at {current})")
    mesh = meshes.current_mesh()
    vertices = np.array(mesh.vertex_matrix(), dtype=np.float64)
    faces = np.array(mesh.face_matrix(), dtype=np.int64).reshape(-1, 3)
    _, vertex_map = cKDTree(vertices).query(shape.vertices)
    decimated = Shape(vertices, faces, shape.name, shape.source)
    logger.debug("decimated %s: %d -> %d vertices", shape.name, n, decimated.n_vertices)
    return Decimated(decimated, np.asarray(vertex_map, dtype=np.int64))


def carry_ground_truth(template_to_vertex: np.ndarray | None,
                       vertex_map: np.ndarray) -> np.ndarray | None:
    """Compose ``(n_template,)`` ground truth with a vertex map (``-1`` stays ``-1``)."""
    if template_to_vertex is None:
        return None
    t2v = np.asarray(template_to_vertex, dtype=np.int64)
    return np.where(t2v >= 0, vertex_map[np.maximum(t2v, 0)], -1)


def _check_normalize(normalize: str | None) -> None:
    if normalize is not None and normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be None or one of {NORMALIZATIONS}, got {normalize!r}")


def _scale(shape: Shape, normalize: str | None, geodesic_method: str) -> float:
    if normalize is None:
        return 1.0
    if normalize == "area":
        from shapebench.geometry.normalize import normalize_area

        return normalize_area(shape).scale
    from shapebench.geometry.normalize import normalize_geodesic_diameter

    return normalize_geodesic_diameter(shape, method=geodesic_method).scale


def preprocess_record(record: MeshRecord, max_vertices: int | None = None,
                      normalize: str | None = None, geodesic_method: str = "fmm",
                      cache: Any = None) -> MeshRecord:
    """Decimate and/or rescale one record, carrying its ground truth (cached).

    Parameters
    ----------
    record : MeshRecord
    max_vertices : int, optional
        Decimate to at most this many vertices (see :func:`decimate`).
    normalize : {None, "area", "geodesic_diameter"}
        Rescale (after decimation) to unit area or unit geodesic diameter.
    geodesic_method : str
        Geodesic method for ``"geodesic_diameter"``
        (:func:`shapebench.geometry.geodesics.geodesic_diameter`, estimate).
    cache : Cache, path, bool or None
        See :func:`shapebench.geometry.cache.resolve_cache`.

    Returns
    -------
    MeshRecord
        Same name, group and metadata (plus ``original_vertices`` and ``scale``).
    """
    _check_normalize(normalize)
    if max_vertices is None and normalize is None:
        return record
    shape = record.shape
    params = {"max_vertices": max_vertices, "normalize": normalize,
              "geodesic_method": geodesic_method if normalize == "geodesic_diameter" else None,
              "decimation": DECIMATION_PARAMS if max_vertices is not None else None}

    def compute() -> dict[str, np.ndarray]:
        if max_vertices is not None:
            result = decimate(shape, max_vertices)
        else:
            result = Decimated(shape, np.arange(shape.n_vertices, dtype=np.int64))
        scale = _scale(result.shape, normalize, geodesic_method)
        return {"vertices": result.shape.vertices, "faces": result.shape.faces,
                "vertex_map": result.vertex_map, "scale": np.float64(scale)}

    arrays = resolve_cache(cache).get_or_compute(
        "datasets/preprocess", shape.hash, params, PREPROCESS_VERSION, compute,
        required=("vertices", "faces", "vertex_map", "scale"), meta={"name": record.name})
    scale = float(arrays["scale"])
    new_shape = Shape(arrays["vertices"] * scale, arrays["faces"], shape.name, shape.source)
    vertex_map = arrays["vertex_map"]
    metadata = {**record.metadata, "original_vertices": shape.n_vertices, "scale": scale}
    return MeshRecord(record.name, new_shape,
                      carry_ground_truth(record.template_to_vertex, vertex_map),
                      carry_ground_truth(record.symmetric_to_vertex, vertex_map),
                      record.group, metadata, record.template)


def preprocess_dataset(dataset: Dataset, max_vertices: int | None = None,
                       normalize: str | None = None, geodesic_method: str = "fmm",
                       cache: Any = None, progress: bool = True) -> Dataset:
    """:func:`preprocess_record` on every record; the parameters go into ``info``."""
    _check_normalize(normalize)
    if max_vertices is None and normalize is None:
        return dataset
    iterator = bar(dataset.records, desc=f"preprocessing {dataset.name}", unit="shape",
                   enabled=progress, leave=False)
    records = [preprocess_record(r, max_vertices, normalize, geodesic_method, cache)
               for r in iterator]
    info = {**dataset.info, "preprocess": {"max_vertices": max_vertices, "normalize": normalize,
                                           "geodesic_method": geodesic_method,
                                           "version": PREPROCESS_VERSION}}
    return Dataset(dataset.name, tuple(records), dataset.splits, dataset.test_pairs,
                   dataset.root, info, template_links=dataset.template_links,
                   pair_scope=dataset.pair_scope)
