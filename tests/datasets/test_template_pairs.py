"""Ground-truth pairs from template maps: the one implementation, against a loop."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.datasets.base import DatasetError, MeshRecord, ground_truth_pairs, template_pairs
from shapebench.geometry.primitives import icosphere


def _loop(*maps):
    return [tuple(int(m[k]) for m in maps) for k in range(len(maps[0]))
            if all(m[k] >= 0 for m in maps)]


def test_template_pairs_matches_a_loop(rng):
    maps = [np.where(rng.random(200) < 0.2, -1, rng.integers(0, 500, 200)) for _ in range(3)]
    for k in (1, 2, 3):
        got = template_pairs(*maps[:k])
        assert got.dtype == np.int64 and got.shape[1] == k
        assert [tuple(row) for row in got.tolist()] == _loop(*maps[:k])
    assert template_pairs(np.array([-1, 2]), np.array([3, -1])).shape == (0, 2)


def test_template_pairs_rejects_mismatched_maps():
    with pytest.raises(ValueError, match="different sizes"):
        template_pairs(np.arange(3), np.arange(4))
    with pytest.raises(ValueError, match="at least one"):
        template_pairs()


def test_ground_truth_pairs_are_template_pairs():
    shape = icosphere(1)
    ta = np.array([0, 5, -1, 7, 9])
    tb = np.array([3, -1, 4, 8, 1])
    a = MeshRecord("a", shape, ta, template="t")
    b = MeshRecord("b", shape, tb, template="t", symmetric_to_vertex=np.array([1, 2, 3, -1, 4]))
    assert ground_truth_pairs(a, b).tolist() == [[0, 3], [7, 8], [9, 1]]
    assert ground_truth_pairs(a, b, symmetric=True).tolist() == [[0, 1], [5, 2], [9, 4]]
    with pytest.raises(DatasetError, match="share no ground truth"):
        ground_truth_pairs(a, MeshRecord("c", shape, tb, template="other"))
