"""Named evaluation protocols: the choices that decide a geodesic-error number, as data.

The field reports one metric, the mean geodesic error of predicted against ground-truth
points, but its codebases compute it differently (``../shared/research/field-protocols.md``
in the development tree, section 1): which pairs, which geodesic solver, which area
normalises, which points are queried, how per-point errors are averaged. Two numbers are
comparable only when these facts agree, so a :class:`Protocol` records each of them by name
and cites the file of the codebase it follows. Every score row computed under a protocol
carries its name (column ``protocol``); :func:`differences` names the facts in which two
protocols (or a protocol and a published result) differ.

Vocabulary (one tuple of allowed values per fact):

``pairs`` (:data:`PAIR_RULES`)
    ``"config"`` the dataset entry's own pair rule (``pairs`` / ``n_pairs`` in the config;
    the harness's default); ``"ordered_with_self"`` every ordered pair of the test shapes,
    self-pairs included (``itertools.product(range(n), repeat=2)``); ``"ordered"`` every
    ordered pair without self-pairs; ``"unordered"`` every unordered pair
    (``itertools.combinations(range(n), 2)``, ``i < j`` in the split's order), each
    scored in one direction: the map from the *second* shape ``j`` onto the first
    ``i``, errors measured on ``i`` (AttentiveFMaps' ``pmap10``: shape 1 -> shape 0);
    ``"published"`` the benchmark's published pair list, each pair ``(A, B)`` scored as
    the map ``A -> B``. Every rule yields maps ``(source, target)``: the map sends each
    vertex of the source to a vertex of the target, and errors are geodesic distances on
    the target (both codebases below measure on the shape the map lands on).
``geodesics`` (:data:`GEODESICS`)
    ``"config"`` the dataset's / configuration's ``geodesic_method``; ``"exact"`` exact
    polyhedral; ``"fmm"`` fast marching; ``"fmm_symmetric"`` fast marching symmetrised,
    ``0.5 (D + D^T)``; ``"heat"`` the heat method; ``"dijkstra_unit_area"`` shortest paths
    along edges of the mesh scaled to unit area (graph distance, an overestimate; on the
    target's mesh scaled by ``1 / sqrt(area)``, so raw distances are already divided by
    the square root of the target's area: use it with normalisation ``"none"``).
``normalization`` (:data:`NORMALIZATIONS`)
    ``"sqrt_area_target"`` / ``"sqrt_area_source"`` divide by the square root of the
    surface area of the shape on which errors are measured / of the other shape;
    ``"geodesic_diameter"`` by the measured shape's geodesic diameter (the seed paper);
    ``"none"`` raw distances (meaningful only where the meshes were rescaled first).
``queries`` (:data:`QUERIES`)
    ``"all"`` every ground-truth point; ``"fps"`` farthest-point samples of them (at most
    the configuration's ``max_queries``).
``aggregate`` (:data:`AGGREGATES`)
    ``"mean_of_pair_means"`` the mean over pairs of each pair's mean error;
    ``"all_points"`` the mean over every scored point of every pair (the per-pair errors
    concatenated, then averaged; equal to the former when every pair scores as many
    points, as on FAUST_r and SCAPE_r, whose ``.vts`` files all have the same length).
``symmetric`` (:data:`SYMMETRY`)
    ``"none"`` the ground truth as given; ``"better_of_flip"`` per pair the better of the
    map and its left-right flip (needs ``.sym.vts``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from shapebench.core.plugins import UnknownPluginError, did_you_mean

PAIR_RULES = ("config", "ordered_with_self", "ordered", "unordered", "published")
GEODESICS = ("config", "exact", "fmm", "fmm_symmetric", "heat", "dijkstra_unit_area")
NORMALIZATIONS = ("sqrt_area_target", "sqrt_area_source", "geodesic_diameter", "none")
QUERIES = ("all", "fps")
AGGREGATES = ("mean_of_pair_means", "all_points")
SYMMETRY = ("none", "better_of_flip")

#: The facts that decide whether two numbers are comparable, in the order reports name them.
FACTS = ("pairs", "geodesics", "normalization", "queries", "aggregate", "symmetric")

_CHOICES = {"pairs": PAIR_RULES, "geodesics": GEODESICS, "normalization": NORMALIZATIONS,
            "queries": QUERIES, "aggregate": AGGREGATES, "symmetric": SYMMETRY}


class UnknownProtocolError(UnknownPluginError):
    """No protocol of that name."""


@dataclass(frozen=True)
class Protocol:
    """One named way of computing the mean geodesic error.

    Attributes
    ----------
    name : str
        Registry name, e.g. ``"ulrssm"``; every score row computed under it carries it.
    pairs, geodesics, normalization, queries, aggregate, symmetric : str
        The facts, each one of its vocabulary's values (module docstring).
    source : str
        The file (``owner/repository path::function``) or paper section it follows.
    summary : str
        One line for listings and reports.
    """

    name: str
    pairs: str
    geodesics: str
    normalization: str
    queries: str
    aggregate: str
    symmetric: str = "none"
    source: str = ""
    summary: str = ""

    def __post_init__(self) -> None:
        for fact, choices in _CHOICES.items():
            value = getattr(self, fact)
            if value not in choices:
                raise ValueError(f"protocol {self.name!r}: {fact} = {value!r} is not one of "
                                 f"{', '.join(choices)}")

    def facts(self) -> dict[str, str]:
        """The comparable facts, ``{fact: value}`` in :data:`FACTS` order."""
        return {fact: getattr(self, fact) for fact in FACTS}

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def differences(a: Protocol | dict, b: Protocol | dict, keys: tuple[str, ...] = FACTS) -> list[str]:
    """The names of the facts in ``keys`` on which ``a`` and ``b`` differ.

    Either side may be a :class:`Protocol` or a mapping with some of the fact keys (a
    published result's row, whose extra facts such as ``split`` or ``tta`` can be compared
    by passing them in ``keys``). A fact missing or empty on either side counts as a
    difference (unknown is not the same), so ``[]`` means "same protocol" only when every
    fact is known on both sides.
    """
    da = a.to_dict() if isinstance(a, Protocol) else dict(a)
    db = b.to_dict() if isinstance(b, Protocol) else dict(b)
    out = []
    for key in keys:
        va, vb = da.get(key), db.get(key)
        if va in (None, "") or vb in (None, "") or va != vb:
            out.append(key)
    return out


BUILTIN_PROTOCOLS: dict[str, Protocol] = {p.name: p for p in (
    Protocol(
        name="shapebench",
        pairs="config", geodesics="config", normalization="sqrt_area_target", queries="fps",
        aggregate="all_points", symmetric="none",
        source="shapebench.evaluation.builtin_metrics.GeodesicError",
        summary="the harness's default: the config's pairs and geodesic solver, farthest-point "
                "queries, errors / sqrt(target area), pooled over points"),
    Protocol(
        name="ulrssm",
        pairs="ordered_with_self", geodesics="dijkstra_unit_area", normalization="none",
        queries="all", aggregate="all_points", symmetric="none",
        source="dongliangcao/Unsupervised-Learning-of-Robust-Spectral-Shape-Matching "
               "datasets/shape_dataset.py::PairShapeDataset (itertools.product, repeat=2), "
               "preprocess.py (vertices / sqrt(area) before the distances), "
               "utils/shape_util.py::compute_geodesic_distmat (shortest_path on the mesh "
               "edges, Euclidean lengths), metrics/geodist_metric.py::calculate_geodesic_error "
               "(dist_x[corr_x, p2p[corr_y]], p2p: second shape -> first), "
               "models/base_model.py::BaseModel.validation (errors of all pairs "
               "concatenated, then averaged)",
        summary="ULRSSM family: 400 ordered pairs with self-pairs, Dijkstra on the edges of "
                "the unit-area target, raw distances, mean over all points"),
    Protocol(
        name="attentivefmaps",
        pairs="unordered", geodesics="fmm_symmetric", normalization="sqrt_area_target",
        queries="all", aggregate="all_points", symmetric="none",
        source="craigleili/AttentiveFMaps eval_corr.py::run_exp (geodist0[corr0, "
               "pmap10[corr1]] / sqrt_area0, pmap10: shape 1 -> shape 0; errors of all pairs "
               "concatenated, then averaged), data/faust.py::ShapePairDataset "
               "(itertools.combinations), scripts/Utils/+MESH/compute_geodesic_dist_matrix.m "
               "(fast marching, 0.5 (D + D'))",
        summary="AttentiveFMaps / DiffZO: 190 unordered pairs (second shape onto the first), "
                "symmetrised fast marching, errors / sqrt(target area), mean over all points"),
    Protocol(
        name="chen2018",
        pairs="config", geodesics="config", normalization="geodesic_diameter", queries="fps",
        aggregate="all_points", symmetric="none",
        source="Chen, Wang & Qin, CAGD 2018, section 5.1 (shapes scaled to unit geodesic "
               "diameter) and 5.2, 'Shape correspondence' (100 FPS feature points per shape, "
               "the geodesic radius measured on the target)",
        summary="the seed paper: errors / geodesic diameter at farthest-point samples"),
)}


def protocol_names() -> list[str]:
    """The built-in protocols' names, sorted."""
    return sorted(BUILTIN_PROTOCOLS)


#: Suffix of a protocol scored on given pairs (``"attentivefmaps@given"``).
GIVEN_PAIRS = "@given"


def given_pairs(protocol: Protocol) -> Protocol:
    """``protocol`` on the dataset entry's own pairs (``pairs = "config"``: the pairs of
    the files ``shapebench score --pairs given`` reads) under its other facts (geodesics,
    normalisation, aggregation). Named ``NAME@given``; against a published row its
    pairs differ, and :func:`differences` says so."""
    if protocol.pairs == "config":
        return protocol
    return Protocol(name=f"{protocol.name}{GIVEN_PAIRS}", pairs="config",
                    geodesics=protocol.geodesics, normalization=protocol.normalization,
                    queries=protocol.queries, aggregate=protocol.aggregate,
                    symmetric=protocol.symmetric, source=protocol.source,
                    summary=f"{protocol.summary} (on the given pairs, not its own)")


def get_protocol(name: str | Protocol) -> Protocol:
    """The protocol named ``name`` (a :class:`Protocol` is returned as it is);
    ``"NAME@given"``: :func:`given_pairs` of protocol ``NAME``.

    Raises
    ------
    UnknownProtocolError
        With the list of protocols and a did-you-mean.
    """
    if isinstance(name, Protocol):
        return name
    base, given, rest = name.partition(GIVEN_PAIRS)
    if given and not rest and base in BUILTIN_PROTOCOLS:
        return given_pairs(BUILTIN_PROTOCOLS[base])
    try:
        return BUILTIN_PROTOCOLS[name]
    except KeyError:
        names = protocol_names()
        raise UnknownProtocolError(
            f"unknown protocol {name!r}; protocols: {', '.join(names)}.{did_you_mean(name, names)}"
        ) from None


def protocol_fields() -> tuple[str, ...]:
    """Every field of :class:`Protocol`, for tables."""
    return tuple(f.name for f in fields(Protocol))
