"""Metrics and matchers on a real FAUST_r pair (skipped without ../shared/data).

Descriptors are a plain wave kernel signature computed here from the spectrum (the
descriptor package is tested elsewhere); geodesics are scipy Dijkstra on the edge graph.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
from sklearn.metrics import roc_auc_score
from sklearn.metrics import roc_curve as sk_roc_curve

from shapebench.geometry.sampling import farthest_points
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import compute_spectrum
from shapebench.matching import (
    cmc_exact,
    cmc_osd,
    descriptor_roc,
    geodesic_error,
    nearest_neighbor_match,
    normalizer_value,
    paired_distances,
    roc_curve,
    roc_pairs,
    spectral_match,
    symmetric_aware_geodesic_error,
    zoomout_match,
)

pytestmark = pytest.mark.realdata


def _read_off(path) -> Shape:
    lines = path.read_text().split("\n")
    nv, nf = (int(t) for t in lines[1].split()[:2])
    v = np.loadtxt(lines[2:2 + nv])
    f = np.loadtxt(lines[2 + nv:2 + nv + nf], dtype=np.int64)[:, 1:]
    return Shape(v, f, name=path.stem, source=str(path))


def _wks(spec, area: float, n_energies: int = 32) -> np.ndarray:
    log_ev = np.log(spec.evals[1:] * area)
    energies = np.linspace(log_ev[0], log_ev[-1] / 1.02, n_energies)
    var = (7 * (energies[1] - energies[0])) ** 2
    weights = np.exp(-(energies[None, :] - log_ev[:, None]) ** 2 / (2 * var))
    return ((spec.evecs[:, 1:] ** 2 @ weights) / weights.sum(0)).astype(np.float32)


def _graph(shape: Shape) -> sp.csr_matrix:
    e, w, n = shape.edges(), shape.edge_lengths(), shape.n_vertices
    return sp.csr_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), (n, n))


@pytest.fixture(scope="module")
def faust_pair(data_root):
    folder = data_root / "SGA18" / "FAUST" / "vtx_5k"
    out = {}
    for key, name in (("a", "tr_reg_000"), ("b", "tr_reg_001")):
        shape = _read_off(folder / f"{name}.off")
        spec = compute_spectrum(shape, k=60)
        out[key] = {
            "shape": shape, "spectrum": spec, "wks": _wks(spec, shape.area),
            "t2v": np.loadtxt(folder / "corres" / f"{name}.vts", dtype=np.int64) - 1,
            "sym": np.loadtxt(folder / "corres" / f"{name}.sym.vts", dtype=np.int64) - 1,
            "graph": _graph(shape),
        }
    return out


def test_roc_equals_sklearn(faust_pair, rng):
    a, b = faust_pair["a"], faust_pair["b"]
    gt = np.stack([a["t2v"], b["t2v"]], 1)[rng.choice(a["t2v"].size, 300, replace=False)]
    geo = csgraph.dijkstra(b["graph"], indices=gt[:, 1])
    scale = np.sqrt(b["shape"].area)
    pairs, labels = roc_pairs(gt, b["shape"].n_vertices, geo, positive_radius=0.02 * scale,
                              negative_radius=0.1 * scale, negatives_per_query=20, seed=0)
    distances = paired_distances(a["wks"], b["wks"], pairs)
    fpr, tpr, thr = roc_curve(distances, labels)
    sk_fpr, sk_tpr, sk_thr = sk_roc_curve(labels, -distances)
    np.testing.assert_array_equal(fpr, sk_fpr)
    np.testing.assert_array_equal(tpr, sk_tpr)
    np.testing.assert_array_equal(thr, -sk_thr)
    result = descriptor_roc(a["wks"], b["wks"], gt, geo, 0.02 * scale, 0.1 * scale, 20, seed=0)
    assert result.auc == pytest.approx(roc_auc_score(labels, -distances), abs=1e-12)
    assert 0.6 < result.auc < 0.999 and 0.0 < result.eer < 0.45  # informative, not perfect


def test_cmc_matches_brute_force_and_osd_helps(faust_pair):
    a, b = faust_pair["a"], faust_pair["b"]
    gt = np.stack([a["t2v"], b["t2v"]], 1)
    result = cmc_exact(a["wks"], b["wks"], gt, max_rank=50)
    fa, fb = a["wks"].astype(np.float64), b["wks"].astype(np.float64)
    for q in range(0, gt.shape[0], 250):  # brute force on every 250th pair
        d = np.sum((fb - fa[gt[q, 0]]) ** 2, axis=1)
        assert result.ranks[q] == np.count_nonzero(d <= d[gt[q, 1]])
    assert np.all(np.diff(result.cmc) >= 0) and 0 < result.cmc[0] < result.cmc[-1] < 1
    queries = farthest_points(lambda v: csgraph.dijkstra(a["graph"], indices=v), 100,
                                      candidates=gt[:, 0])
    query_pairs = gt[[int(np.flatnonzero(gt[:, 0] == v)[0]) for v in queries]]
    geo = csgraph.dijkstra(b["graph"], indices=query_pairs[:, 1])
    tol = 0.05 * np.sqrt(b["shape"].area)
    osd = cmc_osd(a["wks"], b["wks"], query_pairs, geo, tol, max_rank=50)
    exact_q = cmc_exact(a["wks"], b["wks"], query_pairs, max_rank=50)
    assert np.all(osd.ranks <= exact_q.ranks) and osd.cmc[0] > exact_q.cmc[0]


def test_matchers_and_geodesic_error(faust_pair):
    a, b = faust_pair["a"], faust_pair["b"]
    every = np.arange(0, a["t2v"].size, 10)
    src, tgt, tgt_sym = a["t2v"][every], b["t2v"][every], b["sym"][every]
    geo_b = csgraph.dijkstra(b["graph"], indices=np.r_[tgt, tgt_sym])
    dist, dist_sym = geo_b[:tgt.size], geo_b[tgt.size:]
    norm = normalizer_value("sqrt_area", area=b["shape"].area)

    nn = nearest_neighbor_match(a["wks"], b["wks"])
    err_nn = geodesic_error(nn.target[src], tgt, dist, norm, "sqrt_area", "dijkstra")
    aware = symmetric_aware_geodesic_error(nn.target[src], tgt, tgt_sym, dist, dist_sym, norm,
                                           "sqrt_area", "dijkstra")
    assert aware.mean_error <= err_nn.mean_error and np.all(np.diff(err_nn.curve) >= 0)
    diameter = normalizer_value("geodesic_diameter", distances=dist)
    by_diameter = geodesic_error(nn.target[src], tgt, dist, diameter, "geodesic_diameter")
    assert by_diameter.mean_error < err_nn.mean_error  # the diameter exceeds sqrt(area)

    zo = zoomout_match(a["spectrum"], b["spectrum"], a["wks"], b["wks"], 20, 60, 5,
                       n_samples=1000, shape_source=a["shape"], shape_target=b["shape"])
    err_zo = geodesic_error(zo.target[src], tgt, dist, norm, "sqrt_area", "dijkstra")
    assert err_zo.mean_error < err_nn.mean_error

    points = farthest_points(lambda v: csgraph.dijkstra(a["graph"], indices=v), 100,
                                     candidates=src)
    sm = spectral_match(a["wks"], b["wks"], points,
                        lambda s: csgraph.dijkstra(a["graph"], indices=s),
                        lambda s: csgraph.dijkstra(b["graph"], indices=s), k=10)
    assert sm.source.size > 80
    where = np.array([np.flatnonzero(src == v)[0] for v in sm.source])
    err_sm = geodesic_error(sm.target, tgt[where], dist[where], norm, "sqrt_area", "dijkstra")
    err_nn_same = geodesic_error(nn.target[sm.source], tgt[where], dist[where], norm)
    assert err_sm.mean_error < err_nn_same.mean_error
