"""Similarity maps: distances from a reference descriptor, on a common scale."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.distance import cdist

from shapebench.matching.similarity import common_scale, similarity_maps, similarity_maps_from_vertex


def test_similarity_maps_against_cdist(rng):
    a = rng.standard_normal((40, 6))
    b = rng.standard_normal((55, 6))
    maps = similarity_maps_from_vertex([a, b], shape_index=0, vertex=7)
    ref = [cdist(a[7:8], a)[0], cdist(a[7:8], b)[0]]
    for got, want in zip(maps.distances, ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert maps.distances[0][7] == 0.0
    top = max(r.max() for r in ref)
    assert maps.scale == pytest.approx(top)
    assert max(n.max() for n in maps.normalized) == pytest.approx(1.0)
    np.testing.assert_allclose(maps.normalized[1], ref[1] / top)


def test_percentile_normalisation_clips(rng):
    a = rng.standard_normal((200, 3))
    maps = similarity_maps(a[0], [a], normalization="percentile", percentile=90)
    assert maps.scale == pytest.approx(np.percentile(cdist(a[:1], a)[0], 90))
    assert maps.normalized[0].max() == 1.0
    assert np.mean(maps.normalized[0] == 1.0) == pytest.approx(0.1, abs=0.01)
    raw = similarity_maps(a[0], [a], metric="cosine", normalization="none")
    np.testing.assert_allclose(raw.normalized[0], cdist(a[:1], a, "cosine")[0], atol=1e-12)


def test_bad_input(rng):
    with pytest.raises(ValueError, match="normalization"):
        similarity_maps(np.zeros(3), [np.zeros((4, 3))], normalization="zscore")
    with pytest.raises(ValueError, match="dimensions differ"):
        similarity_maps(np.zeros(2), [np.zeros((4, 3))])


def test_common_scale_analytic_cases():
    d = [np.arange(5.0), np.array([10.0, np.nan, np.inf])]  # finite pool: 0 1 2 3 4 10
    assert common_scale(d, "max") == 10.0
    assert common_scale(d, "percentile", 50.0) == 2.5
    assert common_scale(d, "none") == 1.0
    # A low percentile that is 0: the maximum instead; all zero (or nothing finite): 1.
    assert common_scale([np.array([0.0, 0.0, 0.0, 6.0])], "percentile", 20.0) == 6.0
    assert common_scale([np.zeros(4)], "max") == 1.0
    assert common_scale([np.array([np.nan])], "percentile") == 1.0
    with pytest.raises(ValueError, match="normalization"):
        common_scale(d, "median")


def test_report_and_library_share_one_scale(rng):
    from shapebench.reports.figures import SIMILARITY_PERCENTILE, similarity_scale

    x = rng.standard_normal((50, 4))
    maps = similarity_maps_from_vertex([x, x[::-1] + 0.1], 0, 3, normalization="percentile",
                                       percentile=SIMILARITY_PERCENTILE)
    items = [{"distances": d} for d in maps.distances]
    assert similarity_scale(items) == maps.scale
