"""The nearest-neighbour kernels of point-map conversion against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.matching import nn_kernels
from shapebench.matching.nn_kernels import nearest_indices, nearest_indices_torch_cpu


def _brute_force(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Float64 distances from differences, argmin (the lowest index among equal ones)."""
    d = ((x[:, None, :].astype(np.float64) - y[None, :, :].astype(np.float64)) ** 2).sum(-1)
    return d.argmin(axis=1)


@pytest.mark.parametrize("block_elements", [2 ** 20, 97])
def test_the_fused_kernel_is_the_float64_argmin(rng, block_elements):
    """Float32 products, near-ties re-ranked in float64: the answer is the float64 argmin
    of distances computed from differences, near-ties included (targets made to sit at
    almost the same distance from their source rows)."""
    x = rng.standard_normal((300, 12))
    y = rng.standard_normal((257, 12))
    y[:40] = x[:40] + 1e-3 * rng.standard_normal((40, 12))  # two near-equal candidates
    y[40:80] = x[:40] + 1e-3 * rng.standard_normal((40, 12))
    expected = _brute_force(x, y)
    got = nearest_indices(x, y, "fused", block_elements=block_elements)
    assert got.dtype == np.int64 and got.shape == (300,)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(nearest_indices_torch_cpu(x, y, block_elements), expected)


def test_the_blocks_kernel_agrees_away_from_near_ties(rng):
    """Today's distance blocks rank in float32 alone: the float64 argmin wherever the best
    two are not a near-tie."""
    x = rng.standard_normal((300, 12))
    y = rng.standard_normal((257, 12))
    expected = _brute_force(x, y)
    got = nearest_indices(x, y, "blocks")
    d = np.sort(((x[:, None] - y[None]) ** 2).sum(-1), axis=1)
    clear = (d[:, 1] - d[:, 0]) > 1e-4 * d[:, 1]
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(got[clear], expected[clear])


def test_ties_go_to_the_lowest_target_index(rng):
    y = rng.standard_normal((40, 5)).astype(np.float32)
    y = np.concatenate([y, y[:10]])  # rows 40..49 repeat rows 0..9
    x = y[[3, 7, 45, 49]] + 0.0
    for kernel in nn_kernels.KERNELS:
        np.testing.assert_array_equal(nearest_indices(x, y, kernel, block_elements=64),
                                      [3, 7, 5, 9])
    np.testing.assert_array_equal(
        nearest_indices(x, y, "cells", partition=nn_kernels.CellPartition(x, y)), [3, 7, 5, 9])
    np.testing.assert_array_equal(nearest_indices_torch_cpu(x, y, block_elements=64), [3, 7, 5, 9])


def test_the_torch_path_computes_what_the_numpy_kernel_computes(rng):
    """The CUDA path's arithmetic, run by torch on the CPU (no GPU needed)."""
    pytest.importorskip("torch")
    x = rng.standard_normal((500, 20))
    y = rng.standard_normal((450, 20))
    a = nearest_indices(x, y)
    b = nearest_indices_torch_cpu(x, y, block_elements=1000)
    assert np.mean(a == b) > 0.999  # float32 GEMMs of two libraries: near-ties may differ
    np.testing.assert_array_equal(b, nearest_indices_torch_cpu(x, y))


def test_refusals(rng, monkeypatch):
    x = rng.standard_normal((5, 3))
    with pytest.raises(ValueError, match="unknown nn_kernel 'faiss'"):
        nearest_indices(x, x, "faiss")
    with pytest.raises(ValueError, match="unknown device 'tpu'"):
        nearest_indices(x, x, device="tpu")
    with pytest.raises(ValueError, match="dimensions differ"):
        nearest_indices(x, x[:, :2])
    with pytest.raises(ValueError, match="non-empty"):
        nearest_indices(x[:0], x)
    monkeypatch.setattr(nn_kernels, "cuda_available", lambda: False)
    with pytest.raises(ValueError, match="torch sees no CUDA device"):
        nearest_indices(x, x, device="cuda")
    assert nn_kernels.resolve_device("auto") == "cpu"


def test_the_ivf_kernel_is_exact_below_its_size_and_close_above(rng, monkeypatch):
    """Spectral-like embeddings (smooth functions of points on a curve) and noise: below
    ``IVF_FROM`` the kernel is the exact one; above, the approximate search still finds
    the exact neighbour of almost every row, and its misses are near ones."""
    t = np.sort(rng.random(3000))
    y = np.stack([np.cos(np.pi * j * t) for j in range(1, 25)], axis=1)
    x = y[rng.permutation(3000)[:1200]] + 0.02 * rng.standard_normal((1200, 24))
    fused = nearest_indices(x, y, "fused")
    np.testing.assert_array_equal(nearest_indices(x, y, "ivf"), fused)
    monkeypatch.setattr(nn_kernels, "IVF_FROM", 1000)
    ivf = nearest_indices(x, y, "ivf")
    assert ivf.shape == (1200,) and ivf.dtype == np.int64
    assert np.mean(ivf == fused) > 0.97
    d2 = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    rows = np.arange(len(x))
    assert np.median(d2[rows, ivf] / d2[rows, fused]) == pytest.approx(1.0)
    assert np.percentile(d2[rows, ivf] / d2[rows, fused], 99) < 1.5


@pytest.mark.parametrize("block_elements", [2 ** 20, 97])
def test_a_fixed_term_gives_the_float64_argmin_of_the_concatenation(rng, block_elements):
    """Scores of the fixed half computed once, the changing half multiplied per call: the
    float64 argmin of the concatenated embedding, near-ties planted in the sum included."""
    x, y = rng.standard_normal((300, 12)), rng.standard_normal((257, 12))
    a, b = rng.standard_normal((300, 40)), rng.standard_normal((257, 40))
    y[:40], y[40:80] = x[:40], x[:40] + 1e-4 * rng.standard_normal((40, 12))
    b[:40], b[40:80] = a[:40], a[:40] + 1e-4 * rng.standard_normal((40, 40))
    expected = _brute_force(np.hstack([x, a]), np.hstack([y, b]))
    fixed = nn_kernels.FixedTerm(a, b)
    assert fixed.scores.shape == (300, 257) and fixed.scores.dtype == np.float32
    got = nn_kernels.nearest_indices_with_fixed(x, y.T, fixed, block_elements)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, expected)
    for scale in (1e-3, 1e3):  # either half may dominate
        np.testing.assert_array_equal(
            nn_kernels.nearest_indices_with_fixed(scale * x, scale * y.T, fixed),
            _brute_force(np.hstack([scale * x, a]), np.hstack([scale * y, b])))
    with pytest.raises(ValueError, match="fixed term is"):
        nn_kernels.nearest_indices_with_fixed(x[:10], y.T, fixed)
    with pytest.raises(ValueError, match="fixed term dimensions differ"):
        nn_kernels.FixedTerm(a, b[:, :3])


@pytest.mark.parametrize("count", [8, 64])
def test_a_current_map_prunes_to_the_fixed_terms_candidates_with_the_same_answer(rng, count,
                                                                               monkeypatch):
    """With the previous map as a bound, rows are ranked against their nearest targets by
    the fixed part only, the others by the fused kernel: the float64 argmin of the
    concatenation whatever the map (exact, a near miss, random), near-ties and exact ties
    (duplicated targets: the lowest index) included, either half dominating."""
    monkeypatch.setattr(nn_kernels, "FIXED_CANDIDATES", count)
    monkeypatch.setattr(nn_kernels, "FIXED_CANDIDATES_MIN_TARGETS", 1)
    t = rng.random((400, 2))  # rows on a surface: descriptors that tell targets apart
    a = np.hstack([np.sin(3 * t), np.cos(5 * t), t]) + 0.01 * rng.standard_normal((400, 6))
    x = np.hstack([np.cos(2 * t), t ** 2]) + 0.01 * rng.standard_normal((400, 4))
    b, y = a[rng.permutation(400)][:350].copy(), x[rng.permutation(400)][:350].copy()
    b[:30], y[:30] = a[:30], x[:30]  # exact matches
    b[30:60] = a[:30] + 1e-5 * rng.standard_normal((30, 6))  # near-ties with them
    y[30:60] = x[:30] + 1e-5 * rng.standard_normal((30, 4))
    b[340:], y[340:] = b[:10], y[:10]  # duplicated targets: ties to the lower index
    fixed = nn_kernels.FixedTerm(a, b)
    settled_counts = []
    for scale in (1e-2, 1.0, 30.0):
        expected = _brute_force(np.hstack([scale * x, a]), np.hstack([scale * y, b]))
        for current in (expected, np.where(rng.random(400) < 0.1, 0, expected),
                        rng.integers(0, 350, 400)):
            for given in (current, None):  # ranked against candidates, or not
                got = nn_kernels.nearest_indices_with_fixed(scale * x, scale * y.T, fixed,
                                                            current=given)
                np.testing.assert_array_equal(got, expected)
            out = np.full(400, -1)
            rest = nn_kernels._nearest_among_candidates(scale * x, scale * y, fixed,
                                                        current, out)
            settled_counts.append(400 - rest.size)
    monkeypatch.undo()
    monkeypatch.setattr(nn_kernels, "FIXED_CANDIDATES", count)
    monkeypatch.setattr(nn_kernels, "FIXED_CANDIDATES_MIN_TARGETS", 1)
    candidates = fixed.candidates()
    assert candidates[0].shape == (400, count) and candidates[1].shape == (400, count)
    # it prunes where the fixed part tells the targets apart and the map is the answer,
    # not where the changing part dominates or the map is random
    for scale, current, pays in ((1e-2, "exact", True), (30.0, "exact", False),
                                 (1e-2, "random", False)):
        exact = _brute_force(np.hstack([scale * x, a]), np.hstack([scale * y, b]))
        pm = exact if current == "exact" else rng.integers(0, 350, 400)
        check = nn_kernels.CandidateCheck(a, b)
        assert check.pays(scale * x, scale * y, pm) is pays, (scale, current)
        assert check.pays(x, y, pm, scale=scale) is pays  # scaled rows only: the same count
        term = nn_kernels.FixedTerm(a, b)
        nn_kernels.nearest_indices_with_fixed(scale * x, scale * y.T, term, current=pm)
        assert term.pruning is pays  # the full step's own count agrees with the sample's
    # the pruning is used: with the exact map as the bound most rows settle
    assert max(settled_counts) > 200 and min(settled_counts) < max(settled_counts)


def _surface_rows(rng, n: int, m: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` and ``m`` rows on one 2-dimensional surface in ``k`` dimensions (as spectral
    embeddings are), so that cells of nearby rows are compact and the ``"cells"`` kernel
    prunes."""
    freq = rng.integers(1, 4, (k, 2))
    phase = rng.uniform(0, 2 * np.pi, k)
    return tuple(np.cos(rng.uniform(0, 2 * np.pi, (rows, 2)) @ freq.T + phase) for rows in (n, m))


@pytest.mark.parametrize("source_rows,target_factor", [(50, 4.25), (7, 12.0), (1000, 1.0)])
def test_the_cells_kernel_is_the_float64_argmin(rng, monkeypatch, source_rows, target_factor):
    """The pruned kernel ranks a subset of the targets per group of source rows: the
    answer is still the float64 argmin, near-ties included, for coarse and fine cells,
    on rows from a surface and on unstructured rows."""
    monkeypatch.setattr(nn_kernels, "CELL_SOURCE_ROWS", source_rows)
    monkeypatch.setattr(nn_kernels, "CELL_TARGET_FACTOR", target_factor)
    for x, y in (_surface_rows(rng, 700, 600, 16),
                 (rng.standard_normal((300, 12)), rng.standard_normal((257, 12)))):
        y[:40] = x[:40] + 1e-3 * rng.standard_normal((40, x.shape[1]))  # near-ties
        y[40:80] = x[:40] + 1e-3 * rng.standard_normal((40, x.shape[1]))
        expected = _brute_force(x, y)
        np.testing.assert_array_equal(
            nearest_indices(x, y, "cells", partition=nn_kernels.CellPartition(x, y)), expected)
        partition = nn_kernels.CellPartition(x[:, :4], y[:, :4], seed=3)  # from fewer columns
        np.testing.assert_array_equal(nearest_indices(x, y, "cells", partition=partition),
                                      expected)


def test_any_partition_gives_the_exact_answer(rng):
    """Cells need not be compact: a partition drawn at random only costs pruning."""
    x, y = _surface_rows(rng, 400, 350, 10)
    partition = nn_kernels.CellPartition(rng.standard_normal((400, 3)),
                                         rng.standard_normal((350, 3)))
    np.testing.assert_array_equal(nearest_indices(x, y, "cells", partition=partition),
                                  _brute_force(x, y))


def test_the_cells_kernel_prunes_on_a_surface(rng, monkeypatch):
    """On rows from a surface most target cells are ruled out: the products cover a
    small part of the ``n x m`` pairs (counted from the kernel's own products)."""
    x, y = _surface_rows(rng, 2000, 2000, 16)
    x += 0.01 * rng.standard_normal(x.shape)
    ranked = []
    real = nn_kernels._Exact.resolve

    def counted(self, scores, best, offset, rows=None, columns=None):
        ranked.append(scores.size)
        return real(self, scores, best, offset, rows, columns)

    monkeypatch.setattr(nn_kernels._Exact, "resolve", counted)
    np.testing.assert_array_equal(
        nearest_indices(x, y, "cells", partition=nn_kernels.CellPartition(x, y)),
        _brute_force(x, y))
    assert sum(ranked) < 0.2 * x.shape[0] * y.shape[0]


def test_a_partition_of_another_problem_is_refused(rng):
    x, y = rng.standard_normal((30, 4)), rng.standard_normal((20, 4))
    partition = nn_kernels.CellPartition(x[:10], y)
    with pytest.raises(ValueError, match="cell partition is for 10 x 20"):
        nearest_indices(x, y, "cells", partition=partition)


@pytest.mark.parametrize("source_rows,target_factor", [(50, 4.25), (7, 12.0)])
def test_the_cells_kernel_with_a_fixed_term_is_the_float64_argmin_of_the_concatenation(
        rng, monkeypatch, source_rows, target_factor):
    """Only the changing half multiplied per call, the fixed half's scores against the
    targets and the cells' centres added: the float64 argmin of the concatenation, for
    either half dominating, near-ties planted in both halves, a partition from the
    changing half alone (as ZoomOut's), and the fixed scores made once per partition."""
    monkeypatch.setattr(nn_kernels, "CELL_SOURCE_ROWS", source_rows)
    monkeypatch.setattr(nn_kernels, "CELL_TARGET_FACTOR", target_factor)
    x, y = _surface_rows(rng, 500, 450, 12)
    a, b = _surface_rows(rng, 500, 450, 20)
    y[:40], y[40:80] = x[:40], x[:40] + 1e-4 * rng.standard_normal((40, 12))
    b[:40], b[40:80] = a[:40], a[:40] + 1e-4 * rng.standard_normal((40, 20))
    fixed = nn_kernels.FixedTerm(a, b)
    partition = nn_kernels.CellPartition(x, y)
    made = []
    real = nn_kernels._augmented_product
    monkeypatch.setattr(nn_kernels, "_augmented_product",
                        lambda *args: made.append(1) or real(*args))
    for scale in (1e-2, 1.0, 30.0):
        expected = _brute_force(np.hstack([scale * x, a]), np.hstack([scale * y, b]))
        got = nn_kernels.nearest_indices_with_fixed(scale * x, scale * y.T, fixed,
                                                    partition=partition)
        np.testing.assert_array_equal(got, expected)
    assert len(made) == 2  # the scores against the targets and the centres, once
    other = nn_kernels.CellPartition(rng.standard_normal((500, 3)), rng.standard_normal((450, 3)))
    np.testing.assert_array_equal(
        nn_kernels.nearest_indices_with_fixed(x, y.T, fixed, partition=other),
        _brute_force(np.hstack([x, a]), np.hstack([y, b])))


@pytest.mark.parametrize("kernel", ["fused", "cells"])
def test_near_ties_are_ranked_by_the_targets_as_given_not_their_float32_copy(kernel):
    """Two targets whose float32 copies are equally far (1 + 3e-8 and -(1 + 1e-8) both
    round to +-1): the float64 nearest is the second, and a re-ranking on the float32
    copies would give the first (the lowest index of a tie)."""
    x = np.zeros((3, 1))
    y = np.array([[1.0 + 3e-8], [-(1.0 + 1e-8)], [5.0]])
    assert np.float32(y[0, 0]) == -np.float32(y[1, 0])
    partition = nn_kernels.CellPartition(x, y) if kernel == "cells" else None
    np.testing.assert_array_equal(nearest_indices(x, y, kernel, partition=partition), [1, 1, 1])
    np.testing.assert_array_equal(
        nn_kernels.nearest_indices_columns(x, y.T, kernel, partition=partition), [1, 1, 1])
