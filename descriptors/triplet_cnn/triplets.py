"""Training triplets (sections 4.4 and 5.1): the paper's two strategies, seeded.

Every shape gets ``n_feature_points`` farthest-point samples (2,000 in the paper), its
*feature points*. A triplet is ``(anchor, positive, negative)``, each a
``(shape index, vertex)``.

1. **Across shapes** (:func:`across_shape_triplets`): draw two training shapes A and B;
   for each feature point ``a`` of A with ground truth on B, the positive is its
   ground-truth vertex on B and the negative a uniformly random other vertex of B.
   Pairs are drawn until the budget is spent (the last pair contributes only part of
   its feature points). ``across_negatives="ring"`` (not in the paper; used by the
   ``improved`` recipe) draws the negative instead among the vertices of B whose 3-D
   distance from the positive lies in ``(R, 4R]`` (``R = r_neg * D_B``); since a
   geodesic is never shorter than the straight segment, such a negative is more than
   ``R`` from the positive along the surface too, as strategy 2 demands. ``"mixed"``:
   half ring, half random.
2. **Within a shape** (:func:`within_shape_triplets`): for an anchor (a feature point),
   ``n_pos`` positives from the geodesic ball of radius ``r = r_pos * D`` (``D`` the
   shape's maximum geodesic distance; the anchor itself is excluded unless the ball holds
   nothing else), and ``n_neg`` negatives, half from the ring ``R < d <= 4R`` and half
   beyond ``4R``, ``R = r_neg * D`` (2% and 4% in the paper). Positive ``k`` is paired
   with negative ``k``: ``max(n_pos, n_neg)`` triplets per anchor (50). Points are drawn
   without replacement when the ball or ring is large enough, else with replacement
   (counted in the info).

``n_triplets`` (the paper: 143K on SCAPE, 181K on FAUST) is split between the two by
``across_fraction``; within-shape anchors are spread evenly over the shapes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from shapebench.geometry.bars import bar as progress_bar
from shapebench.geometry.geodesics import GeodesicSolver, geodesic_diameter
from shapebench.geometry.sampling import farthest_point_sampling
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

ACROSS, WITHIN = 0, 1
ACROSS_NEGATIVES = ("random", "ring", "mixed")


@dataclass(frozen=True)
class TripletConfig:
    """How many triplets, and the radius rules (defaults: the paper's)."""

    n_triplets: int = 181_000
    across_fraction: float = 0.5
    n_feature_points: int = 2000
    n_pos: int = 50
    n_neg: int = 50
    r_pos: float = 0.02
    r_neg: float = 0.04
    across_negatives: str = "random"
    geodesic_method: str = "fmm"

    def __post_init__(self) -> None:
        if self.across_negatives not in ACROSS_NEGATIVES:
            raise ValueError(f"across_negatives must be one of {ACROSS_NEGATIVES}, got "
                             f"{self.across_negatives!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TripletSet:
    """Triplets as indices.

    Attributes
    ----------
    shape : (T, 3) int32
        Shape index of anchor, positive, negative.
    vertex : (T, 3) int64
        Vertex of each.
    strategy : (T,) int8
        ``ACROSS`` (0) or ``WITHIN`` (1).
    info : dict
        Counts actually drawn (recorded with the model).
    """

    shape: np.ndarray
    vertex: np.ndarray
    strategy: np.ndarray
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.vertex.shape[0])

    @classmethod
    def empty(cls) -> TripletSet:
        return cls(np.zeros((0, 3), np.int32), np.zeros((0, 3), np.int64), np.zeros(0, np.int8))

    @classmethod
    def concatenate(cls, parts: Sequence[TripletSet], info: dict | None = None) -> TripletSet:
        parts = [p for p in parts if len(p)]
        if not parts:
            out = cls.empty()
        else:
            out = cls(np.concatenate([p.shape for p in parts]),
                      np.concatenate([p.vertex for p in parts]),
                      np.concatenate([p.strategy for p in parts]))
        out.info = dict(info or {})
        return out


def vertex_to_template(template_to_vertex: np.ndarray, n_vertices: int) -> np.ndarray:
    """Inverse of a ``template_to_vertex`` map: ``(n_vertices,) int64``, -1 where none.

    Where several template points land on one vertex, the first is kept.
    """
    t2v = np.asarray(template_to_vertex, dtype=np.int64)
    out = np.full(n_vertices, -1, dtype=np.int64)
    valid = np.flatnonzero(t2v >= 0)
    # assign in reverse so that the first template point wins
    out[t2v[valid[::-1]]] = valid[::-1]
    return out


def ring_negatives(vertices: np.ndarray, positives: np.ndarray, inner: float, outer: float,
                   rng: np.random.Generator, chunk: int = 512) -> np.ndarray:
    """One random vertex per positive with 3-D distance in ``(inner, outer]`` from it.

    Where that ring is empty, a vertex farther than ``inner`` is taken instead.

    Parameters
    ----------
    vertices : (n, 3) float64
    positives : (m,) int64
    inner, outer : float
    rng : numpy Generator

    Returns
    -------
    (m,) int64
    """
    out = np.empty(positives.size, dtype=np.int64)
    for start in range(0, positives.size, chunk):
        p = positives[start:start + chunk]
        d = np.linalg.norm(vertices[None, :, :] - vertices[p][:, None, :], axis=2)
        ring = (d > inner) & (d <= outer)
        empty = ~ring.any(axis=1)
        ring[empty] = d[empty] > inner
        scores = rng.random(d.shape)  # a uniform choice among the allowed vertices
        scores[~ring] = -1.0
        out[start:start + p.size] = np.argmax(scores, axis=1)
    return out


def across_shape_triplets(feature_points: Sequence[np.ndarray],
                          correspondences: Sequence[np.ndarray], n_vertices: Sequence[int],
                          n_triplets: int, rng: np.random.Generator,
                          negatives: str = "random", shapes: Sequence[Shape] | None = None,
                          max_distance: Callable[[int], float] | None = None,
                          r_neg: float = 0.04) -> TripletSet:
    """Strategy 1: positives are ground-truth points on another shape.

    Parameters
    ----------
    feature_points : list of (n_fp,) int64
        Feature points of each shape.
    correspondences : list of (n_template,) int64
        ``template_to_vertex`` of each shape.
    n_vertices : list of int
    n_triplets : int
        Budget.
    rng : numpy Generator
    negatives : {"random", "ring", "mixed"}
        The paper's uniformly random negative, or one from the 3-D ring
        ``(R, 4R]`` around the positive (``R = r_neg * max_distance(b)``), or half each.
    shapes, max_distance, r_neg
        Needed for ``"ring"`` and ``"mixed"``: the shapes, and a function giving the
        maximum geodesic distance of shape ``b``.

    Returns
    -------
    TripletSet (``info``: pairs drawn)
    """
    if negatives != "random" and (shapes is None or max_distance is None):
        raise ValueError(f"negatives={negatives!r} needs the shapes and their maximum "
                         "geodesic distances")
    n_shapes = len(feature_points)
    if n_triplets <= 0:
        return TripletSet.empty()
    if n_shapes < 2:
        raise ValueError("the across-shape strategy needs at least two training shapes")
    inverse = [vertex_to_template(c, n) for c, n in zip(correspondences, n_vertices, strict=True)]
    parts: list[TripletSet] = []
    total, pairs, empty_pairs = 0, 0, 0
    while total < n_triplets:
        a, b = rng.choice(n_shapes, size=2, replace=False)
        anchors = np.asarray(feature_points[a], dtype=np.int64)
        k = inverse[a][anchors]
        ok = k >= 0
        pos = np.full(anchors.size, -1, dtype=np.int64)
        pos[ok] = np.asarray(correspondences[b], dtype=np.int64)[k[ok]]
        ok &= pos >= 0
        anchors, pos = anchors[ok], pos[ok]
        pairs += 1
        if anchors.size == 0:
            empty_pairs += 1
            if empty_pairs > 100 and total == 0:
                raise ValueError("no feature point has ground truth on another shape")
            continue
        take = min(anchors.size, n_triplets - total)
        anchors, pos = anchors[:take], pos[:take]
        nb = int(n_vertices[b])
        neg = rng.integers(0, nb - 1, size=anchors.size)
        neg += neg >= pos  # uniform over the vertices of B other than the positive
        if negatives != "random":
            ring = np.ones(anchors.size, bool) if negatives == "ring" else \
                rng.random(anchors.size) < 0.5
            R = r_neg * float(max_distance(int(b)))
            neg[ring] = ring_negatives(shapes[b].vertices, pos[ring], R, 4 * R, rng)
        parts.append(TripletSet(
            shape=np.tile(np.array([a, b, b], np.int32), (take, 1)),
            vertex=np.stack([anchors, pos, neg], axis=1),
            strategy=np.full(take, ACROSS, np.int8)))
        total += take
    return TripletSet.concatenate(parts, {"across_pairs": pairs, "across_triplets": total})


def _draw(rng: np.random.Generator, candidates: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    """``n`` of ``candidates``: without replacement if possible, else with."""
    if candidates.size >= n:
        return rng.choice(candidates, size=n, replace=False), False
    return rng.choice(candidates, size=n, replace=True), True


def within_shape_triplets(shape_index: int, anchors: np.ndarray, distances: np.ndarray,
                          max_distance: float, config: TripletConfig, rng: np.random.Generator
                          ) -> TripletSet:
    """Strategy 2 on one shape, for given anchors and their geodesic distances.

    Parameters
    ----------
    shape_index : int
    anchors : (n_a,) int64
    distances : (n_a, n_vertices) float
        Geodesic distance from each anchor to every vertex.
    max_distance : float
        The shape's maximum geodesic distance ``D``.
    config : TripletConfig
    rng : numpy Generator

    Returns
    -------
    TripletSet with ``max(n_pos, n_neg)`` triplets per anchor that has candidates
    (``info``: anchors skipped, draws with replacement).
    """
    r = config.r_pos * max_distance
    R = config.r_neg * max_distance
    per_anchor = max(config.n_pos, config.n_neg)
    n_ring = config.n_neg // 2
    n_far = config.n_neg - n_ring
    vertices, skipped, with_replacement = [], 0, 0
    for anchor, d in zip(anchors, distances, strict=True):
        ball = np.flatnonzero((d <= r) & (np.arange(d.size) != anchor))
        if ball.size == 0:
            ball = np.array([anchor])
        ring = np.flatnonzero((d > R) & (d <= 4 * R))
        far = np.flatnonzero((d > 4 * R) & np.isfinite(d))
        if ring.size == 0 and far.size == 0:
            skipped += 1
            continue
        if ring.size == 0:
            ring = far
        if far.size == 0:
            far = ring
        pos, rep_p = _draw(rng, ball, config.n_pos)
        neg_ring, rep_r = _draw(rng, ring, n_ring)
        neg_far, rep_f = _draw(rng, far, n_far)
        neg = np.concatenate([neg_ring, neg_far])
        with_replacement += int(rep_p) + int(rep_r) + int(rep_f)
        pos = np.resize(pos, per_anchor)  # n_pos == n_neg in the paper: no-op
        neg = np.resize(neg, per_anchor)
        vertices.append(np.stack([np.full(per_anchor, anchor), pos, neg], axis=1))
    if not vertices:
        out = TripletSet.empty()
    else:
        v = np.concatenate(vertices).astype(np.int64)
        out = TripletSet(np.full(v.shape, shape_index, np.int32), v,
                         np.full(v.shape[0], WITHIN, np.int8))
    out.info = {"within_skipped_anchors": skipped, "within_draws_with_replacement": with_replacement}
    return out


def feature_points_of(shapes: Sequence[Shape], n_feature_points: int, seed: int) -> list[np.ndarray]:
    """FPS feature points of each shape (seeded by ``seed + index``)."""
    return [farthest_point_sampling(s, min(n_feature_points, s.n_vertices), seed=seed + i)
            for i, s in enumerate(shapes)]


def sample_triplets(shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None,
                    config: TripletConfig, seed: int = 0, progress: bool = True) -> TripletSet:
    """Both strategies on a set of shapes.

    Parameters
    ----------
    shapes : list of Shape
    correspondences : list of (n_template,) int64, or None
        Ground truth (``template_to_vertex``); without it only the within-shape strategy
        runs and it receives the whole budget.
    config : TripletConfig
    seed : int
    progress : bool
        tqdm bar over shapes for the geodesics.

    Returns
    -------
    TripletSet whose ``info`` records the counts used.
    """
    rng = np.random.default_rng(seed)
    n_shapes = len(shapes)
    fps = feature_points_of(shapes, config.n_feature_points, seed)
    use_across = correspondences is not None and n_shapes >= 2 and config.across_fraction > 0
    n_across = int(round(config.n_triplets * config.across_fraction)) if use_across else 0
    n_within = config.n_triplets - n_across
    diameters: dict[int, float] = {}

    def diameter(i: int) -> float:  # computed once, only for the shapes that need it
        if i not in diameters:
            diameters[i] = geodesic_diameter(shapes[i], config.geodesic_method)
        return diameters[i]

    across = (across_shape_triplets(fps, correspondences, [s.n_vertices for s in shapes],
                                    n_across, rng, config.across_negatives, shapes, diameter,
                                    config.r_neg)
              if n_across else TripletSet.empty())
    per_anchor = max(config.n_pos, config.n_neg)
    n_anchors = int(np.ceil(n_within / per_anchor)) if n_within > 0 else 0
    base, extra = divmod(n_anchors, n_shapes)
    parts = [across]
    info: dict[str, Any] = {"config": config.to_dict(), "seed": seed, **across.info,
                            "within_skipped_anchors": 0, "within_draws_with_replacement": 0,
                            "max_geodesic_distance": []}
    order = rng.permutation(n_shapes)  # which shapes get one anchor more
    bar = progress_bar(range(n_shapes), desc="triplets (geodesics)",
                       enabled=progress and n_anchors > 0, leave=False)
    for i in bar:
        count = base + int(np.flatnonzero(order == i)[0] < extra)
        if count == 0:
            info["max_geodesic_distance"].append(None)
            continue
        shape = shapes[i]
        count = min(count, fps[i].size)
        anchors = rng.choice(fps[i], size=count, replace=False)
        solver = GeodesicSolver(shape, config.geodesic_method)
        D = diameter(i)
        dist = solver.distances(anchors).distances
        part = within_shape_triplets(i, anchors, dist, D, config, rng)
        info["within_skipped_anchors"] += part.info["within_skipped_anchors"]
        info["within_draws_with_replacement"] += part.info["within_draws_with_replacement"]
        info["max_geodesic_distance"].append(D)
        parts.append(part)
    out = TripletSet.concatenate(parts)
    if len(out) > config.n_triplets:  # ceil() of anchors: trim the last within triplets
        out = TripletSet(out.shape[:config.n_triplets], out.vertex[:config.n_triplets],
                         out.strategy[:config.n_triplets])
    info["n_triplets"] = len(out)
    info["within_triplets"] = int((out.strategy == WITHIN).sum())
    info["across_triplets"] = int((out.strategy == ACROSS).sum())
    out.info = info
    logger.info("sampled %d triplets (%d across, %d within) on %d shapes", len(out),
                info["across_triplets"], info["within_triplets"], n_shapes)
    return out


def batch_geometry(shapes: Sequence[Shape], triplets: TripletSet, r_neg: float,
                   geodesic_method: str = "fmm") -> tuple[np.ndarray, np.ndarray]:
    """What in-batch negatives need (:func:`~shapebench.descriptors.triplet_cnn.network.batch_negative_loss`).

    Parameters
    ----------
    shapes : list of Shape
        The shapes the triplets index.
    triplets : TripletSet
        Its ``info["max_geodesic_distance"]`` (from :func:`sample_triplets`) gives the
        shapes' maximum geodesic distances ``D``; missing ones are computed.
    r_neg : float
        ``R = r_neg * D`` is the radius beyond which a point is a negative.
    geodesic_method : str

    Returns
    -------
    groups : (T,) int64
        The shape of each triplet's positive (and negative: always the same shape).
    points : (T, 2, 3) float32
        3-D positions of the positive and the negative, divided by their shape's ``R``.
    """
    if len(triplets) and np.any(triplets.shape[:, 1] != triplets.shape[:, 2]):
        raise ValueError("a triplet's positive and negative must lie on one shape")
    known = list(triplets.info.get("max_geodesic_distance") or [])
    groups = triplets.shape[:, 1].astype(np.int64)
    points = np.empty((len(triplets), 2, 3), dtype=np.float32)
    for i in np.unique(groups):
        D = known[i] if i < len(known) and known[i] is not None else \
            geodesic_diameter(shapes[int(i)], geodesic_method)
        rows = np.flatnonzero(groups == i)
        vertices = np.asarray(shapes[int(i)].vertices, dtype=np.float64)
        points[rows] = vertices[triplets.vertex[rows, 1:]] / (r_neg * float(D))
    return groups, points


TRIPLETS_CACHE_VERSION = 1


def cached_triplets(shapes: Sequence[Shape], correspondences: Sequence[np.ndarray] | None,
                    config: TripletConfig, seed: int = 0, cache=None,
                    progress: bool = True) -> TripletSet:
    """:func:`sample_triplets`, kept in the disk cache (kind ``triplet_cnn/triplets``).

    Keyed by the shapes and their ground truth (in order), the configuration and the
    seed, so that a killed fit that is started again, or another fit of the same data,
    does not sample (and compute geodesics) again.

    Parameters
    ----------
    cache : Cache, path, bool or None
        See :func:`shapebench.geometry.cache.resolve_cache`.
    """
    import json

    from shapebench.descriptors.learning.state import training_data_hash
    from shapebench.geometry.cache import resolve_cache

    def compute() -> dict[str, np.ndarray]:
        t = sample_triplets(shapes, correspondences, config, seed=seed, progress=progress)
        info = json.dumps(t.info, sort_keys=True,
                          default=lambda v: v.item() if hasattr(v, "item") else str(v)).encode()
        return {"shape": t.shape, "vertex": t.vertex, "strategy": t.strategy,
                "info_json": np.frombuffer(info, dtype=np.uint8)}

    arrays = resolve_cache(cache).get_or_compute(
        "triplet_cnn/triplets", training_data_hash(shapes, correspondences),
        {"config": config.to_dict(), "seed": int(seed)}, TRIPLETS_CACHE_VERSION, compute,
        required=("shape", "vertex", "strategy", "info_json"))
    return TripletSet(np.asarray(arrays["shape"], np.int32), np.asarray(arrays["vertex"], np.int64),
                      np.asarray(arrays["strategy"], np.int8),
                      json.loads(bytes(np.asarray(arrays["info_json"], np.uint8)).decode()))
