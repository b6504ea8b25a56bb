"""CMC against a brute-force loop, both protocols, pessimistic ties."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.matching.cmc import cmc_exact, cmc_from_ranks, cmc_osd, hit_rates, mean_hit_rates


def _brute_rank(x: np.ndarray, y: np.ndarray, i: int, acceptable: np.ndarray) -> int:
    """1-based rank of the first acceptable target after sorting all targets by distance,
    with every tied non-acceptable target placed before acceptable ones (pessimistic)."""
    d = np.array([np.sum((x[i] - y[t]) ** 2) for t in range(y.shape[0])])
    is_ok = np.zeros(y.shape[0], dtype=bool)
    is_ok[acceptable] = True
    # sort by distance, then acceptable last among equals; then count every target tied
    # with the first acceptable one (acceptable or not) as ranked before it
    order = np.lexsort((is_ok, d))
    first = int(np.flatnonzero(is_ok[order])[0])
    tied_after = int(np.sum(d[order][first + 1:] == d[order][first]))
    return first + 1 + tied_after


def _brute_cmc(ranks: list[int], max_rank: int) -> np.ndarray:
    return np.array([np.mean([r <= k for r in ranks]) for k in range(1, max_rank + 1)])


def test_exact_protocol_matches_brute_force_loop(rng):
    x = rng.standard_normal((60, 6))
    y = rng.standard_normal((90, 6))
    pairs = np.stack([rng.integers(0, 60, 150), rng.integers(0, 90, 150)], axis=1)
    result = cmc_exact(x, y, pairs, max_rank=90, chunk_size=13)
    ranks = [_brute_rank(x, y, i, np.array([j])) for i, j in pairs]
    np.testing.assert_array_equal(result.ranks, ranks)
    np.testing.assert_allclose(result.cmc, _brute_cmc(ranks, 90))
    assert result.protocol == "exact"


def test_ties_are_pessimistic(rng):
    """Small-integer descriptors: many exactly tied distances."""
    x = rng.integers(0, 3, (40, 3)).astype(np.float32)
    y = rng.integers(0, 3, (70, 3)).astype(np.float32)
    pairs = np.stack([np.arange(40), rng.integers(0, 70, 40)], axis=1)
    result = cmc_exact(x, y, pairs, max_rank=70)
    ranks = [_brute_rank(x.astype(np.float64), y.astype(np.float64), i, np.array([j]))
             for i, j in pairs]
    np.testing.assert_array_equal(result.ranks, ranks)
    # a constant descriptor can never score: every target ties, rank = n_target
    const = cmc_exact(np.ones((5, 2)), np.ones((30, 2)), np.stack([np.arange(5)] * 2, 1))
    assert (const.ranks == 30).all() and const.cmc[:29].max() == 0.0


def test_curve_monotone_and_reaches_one(rng):
    x = rng.standard_normal((50, 4))
    y = x + 0.5 * rng.standard_normal((50, 4))
    result = cmc_exact(x, y, np.stack([np.arange(50)] * 2, 1), max_rank=50)
    assert np.all(np.diff(result.cmc) >= 0)
    assert result.cmc[-1] == 1.0
    assert 0 < result.cmc[0] < 1
    assert result.at(1) == result.cmc[0] and result.k.tolist() == list(range(1, 51))
    identical = cmc_exact(x, x, np.stack([np.arange(50)] * 2, 1), max_rank=5)
    np.testing.assert_array_equal(identical.cmc, np.ones(5))


def test_cmc_from_ranks():
    np.testing.assert_allclose(cmc_from_ranks(np.array([1, 2, 2, 7]), 3), [0.25, 0.75, 0.75])


def test_osd_protocol_matches_brute_force_loop(rng):
    n_target = 80
    x = rng.standard_normal((40, 5))
    y = rng.standard_normal((n_target, 5))
    # synthetic "geodesics": distances on a ring of n_target points
    pos = np.arange(n_target)
    ring = np.abs(pos[:, None] - pos[None, :])
    ring = np.minimum(ring, n_target - ring).astype(np.float64)
    queries = np.stack([rng.choice(40, 25, replace=False), rng.integers(0, n_target, 25)], 1)
    geo = ring[queries[:, 1]]
    for tol in (0.0, 2.0, 5.0):
        result = cmc_osd(x, y, queries, geo, tolerance=tol, max_rank=20)
        ranks = [_brute_rank(x, y, i, np.flatnonzero(ring[j] <= tol)) for i, j in queries]
        np.testing.assert_array_equal(result.ranks, ranks)
        np.testing.assert_allclose(result.cmc, _brute_cmc(ranks, 20))
    # tolerance 0 is the exact protocol; a callable gives the same as the array
    exact = cmc_exact(x, y, queries, max_rank=20)
    np.testing.assert_array_equal(cmc_osd(x, y, queries, geo, 0.0, 20).ranks, exact.ranks)
    via_fn = cmc_osd(x, y, queries, lambda s: ring[s], 3.0, 20)
    np.testing.assert_array_equal(via_fn.ranks, cmc_osd(x, y, queries, geo, 3.0, 20).ranks)
    # a larger tolerance can only help
    assert np.all(cmc_osd(x, y, queries, geo, 5.0, 20).ranks <= exact.ranks)


def test_bad_input():
    x = np.zeros((4, 2))
    with pytest.raises(ValueError, match="out of range"):
        cmc_exact(x, x, np.array([[0, 9]]))
    with pytest.raises(ValueError, match="one row per query"):
        cmc_osd(x, x, np.array([[0, 1]]), np.zeros((2, 4)), 1.0)


def _brute_force_hit_rate(xa, xb, gt, k):
    """Loop over pairs: a hit when fewer than k other targets are at least as close."""
    hits = 0
    for i, j in gt:
        d = [float(np.sum((xb[t] - xa[i]) ** 2)) for t in range(len(xb))]
        rank = sum(1 for t in range(len(xb)) if d[t] <= d[j])  # ties before the true match
        hits += rank <= k
    return hits / len(gt)


def test_hit_rates_match_brute_force_loop(rng):
    xa = rng.standard_normal((60, 3))
    xb = xa[rng.permutation(60)] + 0.3 * rng.standard_normal((60, 3))
    xb[5] = xb[7]  # a tie
    gt = np.stack([rng.integers(0, 60, 40), rng.integers(0, 60, 40)], axis=1)
    gt[0] = [1, 5]
    rates = hit_rates(xa, xb, gt, ks=(1, 3, 10))
    assert rates["n"] == 40
    for k in (1, 3, 10):
        assert rates[f"top{k}"] == pytest.approx(_brute_force_hit_rate(xa, xb, gt, k))


def test_hit_rates_analytic_cases():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((500, 4))
    gt = np.stack([np.arange(500), np.arange(500)], axis=1)
    assert hit_rates(x, x, gt, ks=(1,))["top1"] == 1.0
    shuffled = rng.permutation(500)
    assert hit_rates(x, x[shuffled], np.stack([shuffled, np.arange(500)], 1), ks=(1,))["top1"] == 1.0
    noise = hit_rates(x, rng.standard_normal((500, 4)), gt, ks=(25,))["top25"]
    assert 0.0 <= noise < 0.15  # chance is 25 / 500 = 5 %
    const = np.zeros((500, 2))  # all tied: ties count against the true match
    assert hit_rates(const, const, gt, ks=(5,))["top5"] == 0.0


def test_mean_hit_rates_weighs_each_pair_the_same(rng):
    x = rng.standard_normal((30, 3))
    perfect = np.stack([np.arange(30), np.arange(30)], axis=1)
    desc = [x, x, np.zeros((30, 3))]
    out = mean_hit_rates(desc, [(0, 1, perfect), (0, 2, perfect[:10])], ks=(1, 10))
    assert out == {"val_top1": 0.5, "val_top10": 0.5}
    with pytest.raises(ValueError, match="no shape pairs"):
        mean_hit_rates(desc, [])
