"""Scoring point maps under the named protocols, each against a direct re-implementation
of the codebase's own formula (written here, from the cited files), and pyFM's evaluation
where it applies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from shapebench.datasets.synthetic import load_synthetic
from shapebench.evaluation.builtin_metrics import GeodesicError
from shapebench.evaluation.map_scoring import ScoringOptions, protocol_pairs, score_maps, score_rows
from shapebench.evaluation.pair import Pair, PairCorrespondence, query_points
from shapebench.evaluation.protocols import Protocol, get_protocol
from shapebench.evaluation.timings import Timings


class _Subset:
    """The synthetic dataset's human test shapes only (one template)."""

    def __init__(self, dataset) -> None:
        self._d = dataset
        self.name = dataset.name
        self.test_pairs = ()
        self.members = [r for r in dataset.split("test") if r.template == "human"]

    def split(self, name):
        return self.members

    def __getitem__(self, name):
        return self._d[name]


@pytest.fixture(scope="module")
def data():
    return _Subset(load_synthetic(preset="tiny"))


def _noisy_maps(dataset, pairs, seed=0):
    """Ground truth with 30% of the source vertices sent to a random target vertex."""
    rng = np.random.default_rng(seed)
    maps = {}
    for s, t in pairs:
        a, b = dataset[s], dataset[t]
        truth = np.full(a.shape.n_vertices, -1)
        ok = (a.template_to_vertex >= 0) & (b.template_to_vertex >= 0)
        truth[a.template_to_vertex[ok]] = b.template_to_vertex[ok]
        m = rng.integers(0, b.shape.n_vertices, a.shape.n_vertices)
        keep = (truth >= 0) & (rng.random(a.shape.n_vertices) > 0.3)
        m[keep] = truth[keep]
        maps[(s, t)] = m
    return maps


def _area(shape) -> float:
    v, f = shape.vertices, shape.faces
    return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                axis=1).sum()


def _corr(record):
    return record.template_to_vertex


# -- ulrssm ---------------------------------------------------------------------------
def test_ulrssm_equals_its_formula(data):
    """ULRSSM: every ordered pair (x, y) with self-pairs, map p2p: y -> x, the mesh of x
    scaled by 1/sqrt(area) (preprocess.py), Dijkstra on its edges with Euclidean lengths
    (compute_geodesic_distmat), dist_x[corr_x, p2p[corr_y]] (calculate_geodesic_error), all
    pairs' errors concatenated and averaged (BaseModel.validation)."""
    protocol = get_protocol("ulrssm")
    names = [r.name for r in data.split("test")]
    pairs = protocol_pairs(protocol, data)
    assert len(pairs) == len(names) ** 2 and sum(s == t for s, t in pairs) == len(names)
    maps = _noisy_maps(data, pairs)
    result = score_maps(protocol, data, maps)
    assert not result.problems

    errors = []
    for x, y in itertools.product(names, repeat=2):
        rx, ry = data[x], data[y]
        verts = rx.shape.vertices / np.sqrt(_area(rx.shape))
        f = rx.shape.faces
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        w = np.linalg.norm(verts[e[:, 0]] - verts[e[:, 1]], axis=1)
        n = len(verts)
        graph = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        dist_x = dijkstra(graph, directed=False)
        ok = (_corr(rx) >= 0) & (_corr(ry) >= 0)
        corr_x, corr_y = _corr(rx)[ok], _corr(ry)[ok]
        p2p = maps[(y, x)]  # second shape -> first
        errors.append(dist_x[corr_x, p2p[corr_y]])
    expected = np.concatenate(errors).mean()
    assert result.value == pytest.approx(expected, rel=1e-5)
    # the self-pairs' share: with the noisy self-maps they are not zero, so the value
    # moves when they are left out (the "ordered" rule)
    ordered = score_maps(Protocol("o", "ordered", "dijkstra_unit_area", "none", "all",
                                  "all_points"), data, maps)
    assert len(ordered.pairs) == len(names) * (len(names) - 1)
    assert ordered.value != pytest.approx(result.value, rel=1e-6)


# -- attentivefmaps -------------------------------------------------------------------
def _fmm_symmetric(shape):
    import potpourri3d as pp3d

    solver = pp3d.MeshFastMarchingDistanceSolver(shape.vertices, shape.faces)
    n = shape.n_vertices
    D = np.stack([solver.compute_distance([[(i, [])]]) for i in range(n)], axis=1)
    return 0.5 * (D + D.T)


def test_attentivefmaps_equals_its_formula_and_pyfm(data):
    """AttentiveFMaps: itertools.combinations of the test shapes, map pmap10: shape 1 ->
    shape 0, geodist0 (fast marching, 0.5 (D + D')) [corr0, pmap10[corr1]] / sqrt_area0,
    all pairs' errors concatenated and averaged (eval_corr.py::run_exp); each pair's
    errors also by pyFM's ``eval.accuracy``."""
    from pyFM.eval.evaluate import accuracy

    protocol = get_protocol("attentivefmaps")
    names = [r.name for r in data.split("test")]
    pairs = protocol_pairs(protocol, data)
    assert pairs == [(names[j], names[i]) for i, j in itertools.combinations(range(len(names)), 2)]
    maps = _noisy_maps(data, pairs, seed=1)
    result = score_maps(protocol, data, maps)
    assert not result.problems and len(result.errors) == len(pairs)

    geodist = {n: _fmm_symmetric(data[n].shape) for n in names}
    ours, pyfm = [], []
    for i, j in itertools.combinations(range(len(names)), 2):
        r0, r1 = data[names[i]], data[names[j]]
        ok = (_corr(r0) >= 0) & (_corr(r1) >= 0)
        corr0, corr1 = _corr(r0)[ok], _corr(r1)[ok]
        pmap10 = maps[(names[j], names[i])]
        sqrt_area0 = np.sqrt(_area(r0.shape))
        ours.append(geodist[names[i]][corr0, pmap10[corr1]] / sqrt_area0)
        _, dists = accuracy(pmap10[corr1], corr0, geodist[names[i]].copy(), return_all=True,
                            sqrt_area=sqrt_area0)
        pyfm.append(dists)
    assert result.value == pytest.approx(np.concatenate(ours).mean(), rel=1e-5)
    assert result.value == pytest.approx(np.concatenate(pyfm).mean(), rel=1e-5)
    for (pair, errs), ref in zip(result.errors.items(), pyfm, strict=True):
        np.testing.assert_allclose(errs, ref, rtol=1e-5, atol=1e-7, err_msg=str(pair))


# -- shapebench and chen2018: the runner's metric on the same maps ----------------------
def _metric_value(data, pairs, maps, normalization, options):
    metric = GeodesicError()
    for s, t in pairs:
        pair = Pair(data[s], data[t], options.geodesic_method, Timings(),
                    max_queries=options.max_queries, seed=options.seed)
        q = pair.queries
        metric.update(pair, PairCorrespondence(q, maps[(s, t)][pair.ground_truth[q, 0]]))
    rows = metric.compute()["scores"]
    return next(r["value"] for r in rows
                if r["metric"] == "mean_error" and r["normalization"] == normalization)


def _fmm_rows(shape, sources):
    import potpourri3d as pp3d

    solver = pp3d.MeshFastMarchingDistanceSolver(shape.vertices, shape.faces)
    return np.stack([solver.compute_distance([[(int(s), [])]]) for s in sources])


@pytest.mark.parametrize("name, normalization", [("shapebench", "sqrt_area"),
                                                 ("chen2018", "geodesic_diameter")])
def test_config_protocols_equal_the_runner_metric_and_the_formula(data, name, normalization):
    """``shapebench`` / ``chen2018``: the configuration's pairs, farthest-point queries,
    fast-marching rows from the ground-truth vertex on the target, pooled over points;
    divided by sqrt(target area) / the target's geodesic diameter. Equal to the runner's
    ``geodesic_error`` metric on the same maps, and to the formula written here (for the
    diameter, the exact maximum of all fast-marching distances: the harness's estimate is
    documented as a lower bound within 1%, the tolerance used)."""
    protocol = get_protocol(name)
    names = [r.name for r in data.split("test")]
    pairs = [(a, b) for a in names for b in names if a != b][:6]
    options = ScoringOptions(config_pairs=pairs, geodesic_method="fmm", max_queries=50, seed=3)
    maps = _noisy_maps(data, pairs, seed=2)
    result = score_maps(protocol, data, maps, options)
    assert result.pairs == pairs and not result.problems
    assert result.value == pytest.approx(_metric_value(data, pairs, maps, normalization, options),
                                         rel=1e-12)
    errors = []
    for s, t in pairs:
        a, b = data[s], data[t]
        ok = (_corr(a) >= 0) & (_corr(b) >= 0)
        gt = np.stack([_corr(a)[ok], _corr(b)[ok]], axis=1)
        q = query_points(gt[:, 0], a.shape, 50, 3)
        rows = _fmm_rows(b.shape, gt[q, 1])
        pred = maps[(s, t)][gt[q, 0]]
        err = rows[np.arange(len(q)), pred]
        err[pred == gt[q, 1]] = 0.0
        if name == "shapebench":
            norm = np.sqrt(_area(b.shape))
        else:
            norm = _fmm_rows(b.shape, range(b.shape.n_vertices)).max()
        errors.append(err / norm)
    rel = 1e-5 if name == "shapebench" else 1e-2
    assert result.value == pytest.approx(np.concatenate(errors).mean(), rel=rel)


# -- bad maps, aggregates, rows -----------------------------------------------------------
def test_bad_and_missing_maps_are_reported_and_the_others_scored(data):
    protocol = get_protocol("attentivefmaps")
    pairs = protocol_pairs(protocol, data)
    maps = _noisy_maps(data, pairs)
    (s0, t0), (s1, t1), (s2, t2) = pairs[:3]
    maps[(s0, t0)] = maps[(s0, t0)][:-1]
    maps[(s1, t1)] = maps[(s1, t1)].copy()
    maps[(s1, t1)][5] = data[t1].shape.n_vertices
    del maps[(s2, t2)]
    result = score_maps(protocol, data, maps)
    problems = {(p["source"], p["target"]): p for p in result.problems}
    assert set(problems) == set(pairs[:3])
    assert "rows, the source has" in problems[(s0, t0)]["message"]
    assert "row 5" in problems[(s1, t1)]["message"]
    assert problems[(s2, t2)]["error_type"] == "MissingMap"
    assert result.missing == [(s2, t2)]
    assert len(result.errors) == len(pairs) - 3 and np.isfinite(result.value)
    rows = score_rows(result)
    assert {r["protocol"] for table in rows.values() for r in table} == {"attentivefmaps"}
    assert len(rows["errors"]) == 3 and len(rows["pairs"]) == len(pairs) - 3
    missing = next(r for r in rows["scores"] if r["metric"] == "pairs_missing")
    assert missing["value"] == 3


def test_aggregates_differ_when_pairs_score_different_counts(data):
    """mean_of_pair_means and all_points agree when every pair scores as many points and
    differ otherwise (here: unmatched points in one pair)."""
    base = dict(pairs="unordered", geodesics="dijkstra_unit_area", normalization="none",
                queries="all")
    pooled = Protocol("p", aggregate="all_points", **base)
    per_pair = Protocol("m", aggregate="mean_of_pair_means", **base)
    pairs = protocol_pairs(pooled, data)
    maps = _noisy_maps(data, pairs, seed=4)
    a = score_maps(pooled, data, maps).value
    b = score_maps(per_pair, data, maps).value
    counts = {len(e) for e in score_maps(pooled, data, maps).errors.values()}
    if len(counts) == 1:
        assert a == pytest.approx(b, rel=1e-12)
    first = pairs[0]
    maps[first] = maps[first].copy()
    maps[first][: len(maps[first]) // 2] = -1  # unmatched: left out of the means
    r = score_maps(pooled, data, maps)
    assert r.n_unmatched > 0
    m = score_maps(per_pair, data, maps).value
    per = np.array(list(r.pair_means.values()))
    assert m == pytest.approx(per.mean(), rel=1e-12)
    allp = np.concatenate([e[np.isfinite(e)] for e in r.errors.values()]).mean()
    assert r.value == pytest.approx(allp, rel=1e-12) and r.value != pytest.approx(m, rel=1e-9)


def test_warm_distances_fills_the_cache_in_worker_processes(data, tmp_path, monkeypatch):
    """The matrices are computed by ``jobs`` worker processes into the disk cache; the
    scoring then computes none itself."""
    from shapebench.evaluation.map_scoring import warm_distances
    from shapebench.geometry.cache import computed_log

    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    assert warm_distances(["attentivefmaps", "ulrssm", "shapebench"], data, jobs=2) == []
    from shapebench.geometry.geodesics import unit_area_shape

    entries = list((tmp_path / "cache").rglob("*.npz"))
    # one matrix per target of each protocol's pairs: attentivefmaps maps onto the earlier
    # shape of each pair (never onto the last one), ulrssm onto every shape
    afm = {data[t].shape.hash for _, t in protocol_pairs("attentivefmaps", data)}
    ulr = {unit_area_shape(data[t].shape).hash for _, t in protocol_pairs("ulrssm", data)}
    assert len(afm) == len(data.split("test")) - 1
    assert len(entries) == len(afm | ulr)
    before = len(computed_log())
    pairs = protocol_pairs("ulrssm", data)
    result = score_maps("ulrssm", data, _noisy_maps(data, pairs))
    assert np.isfinite(result.value)
    assert [e["kind"] for e in computed_log()[before:]] == []


def test_query_points_memo_gives_the_farthest_point_subset(data, monkeypatch):
    # The per-process memo returns what a fresh draw gives, keyed by the source vertices'
    # contents and the seed, and a caller's edit of the result does not reach it.
    from shapebench.evaluation import pair as pair_module
    from shapebench.geometry.sampling import farthest_points

    monkeypatch.setattr(pair_module, "_QUERIES", {})
    record = data.members[0]
    vertices = np.arange(0, record.shape.n_vertices, 2)
    first = int(np.random.default_rng(3).integers(len(vertices)))
    expected = np.sort(farthest_points(record.shape.vertices[vertices], 40, first=first))
    got = query_points(vertices, record.shape, 40, 3)
    assert got.tolist() == expected.tolist()
    got[:] = 0
    assert query_points(vertices, record.shape, 40, 3).tolist() == expected.tolist()
    assert len(pair_module._QUERIES) == 1
    other = query_points(vertices[1:], record.shape, 40, 3)  # other vertices: another draw
    first = int(np.random.default_rng(3).integers(len(vertices) - 1))
    assert other.tolist() == np.sort(farthest_points(record.shape.vertices[vertices[1:]], 40,
                                                     first=first)).tolist()
    assert len(pair_module._QUERIES) == 2
    query_points(vertices, record.shape, 40, 4)  # another seed: another entry
    assert len(pair_module._QUERIES) == 3
