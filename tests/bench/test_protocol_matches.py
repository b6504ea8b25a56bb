"""The matches a cell keeps for the report: its best, median and worst pair by error."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from shapebench.evaluation.cell import rank_pairs, ranked_matches


def _pair(source: str, target: str, error: float) -> dict:
    def shape(name: str) -> SimpleNamespace:
        seed = sum(map(ord, name))
        return SimpleNamespace(vertices=np.full((4, 3), float(seed)), faces=np.array([[0, 1, 2], [0, 2, 3]]))

    return {"source": shape(source), "target": shape(target), "source_name": source,
            "target_name": target, "source_idx": np.arange(3), "target_idx": np.array([0, -1, 2]),
            "errors": np.array([error, np.nan, error]), "mean_error": error}


def test_rank_pairs_is_a_stable_sort_with_nan_last():
    assert rank_pairs([0.3, 0.1, 0.2]) == {"best": 1, "median": 2, "worst": 0}
    assert rank_pairs([0.2, 0.1, 0.1, 0.4]) == {"best": 1, "median": 2, "worst": 3}  # ties keep order
    assert rank_pairs([np.nan, 0.5, 0.1]) == {"best": 2, "median": 1, "worst": 0}
    assert rank_pairs([0.7]) == {"best": 0, "median": 0, "worst": 0}


def test_ranked_matches_keeps_three_pairs_and_each_mesh_once():
    pairs = [_pair("a", "b", 0.30), _pair("a", "c", 0.10), _pair("b", "c", 0.20), _pair("a", "d", 0.25),
             _pair("c", "d", 0.05)]
    art = ranked_matches(pairs)
    assert list(art["roles"]) == ["best", "median", "worst"]
    assert np.allclose(art["pair_mean_error"], [0.05, 0.20, 0.30])
    names = list(art["mesh_names"])
    assert sorted(names) == ["a", "b", "c", "d"]  # c is in two kept pairs, stored once
    kept = [(names[s], names[t]) for s, t in zip(art["pair_source"], art["pair_target"], strict=True)]
    assert kept == [("c", "d"), ("b", "c"), ("a", "b")]
    for j, name in enumerate(names):
        assert art[f"mesh{j}_vertices"][0, 0] == sum(map(ord, name))
    assert np.array_equal(art["pair1_target_idx"], [0, -1, 2])
    assert all(np.asarray(v).dtype != object for v in art.values())  # savez without pickle


def test_a_pair_in_several_roles_is_stored_once():
    art = ranked_matches([_pair("a", "b", 0.2), _pair("a", "c", 0.1)])
    assert list(art["roles"]) == ["best, median", "worst"]
    art = ranked_matches([_pair("a", "b", 0.2)])
    assert list(art["roles"]) == ["best, median, worst"] and len(art["mesh_names"]) == 2
