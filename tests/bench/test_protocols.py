"""The named protocols' data: vocabulary checked, facts compared, names looked up."""

import pytest

from shapebench.evaluation.protocols import (
    FACTS,
    Protocol,
    UnknownProtocolError,
    differences,
    get_protocol,
    protocol_names,
)


def test_builtins_are_named_and_cite_a_source():
    assert protocol_names() == ["attentivefmaps", "chen2018", "shapebench", "ulrssm"]
    for name in protocol_names():
        p = get_protocol(name)
        assert p.name == name and p.source and p.summary
        assert list(p.facts()) == list(FACTS)


def test_unknown_value_is_refused_with_choices():
    with pytest.raises(ValueError, match="geodesics = 'dijkstra' is not one of"):
        Protocol("x", pairs="unordered", geodesics="dijkstra", normalization="none",
                 queries="all", aggregate="all_points")


def test_unknown_name_did_you_mean():
    with pytest.raises(UnknownProtocolError, match="Did you mean 'ulrssm'"):
        get_protocol("ulrsm")


def test_differences_names_the_facts_that_differ():
    ulrssm, afm = get_protocol("ulrssm"), get_protocol("attentivefmaps")
    assert differences(ulrssm, ulrssm) == []
    assert differences(ulrssm, afm) == ["pairs", "geodesics", "normalization"]
    # a published row given as a mapping; unknown facts are differences, not matches
    row = {"pairs": "unordered", "geodesics": "fmm_symmetric", "normalization": "sqrt_area_target",
           "queries": "all", "aggregate": "all_points", "symmetric": "none"}
    assert differences(afm, row) == []
    assert differences(afm, {**row, "geodesics": ""}) == ["geodesics"]
    assert differences(afm, row, keys=FACTS + ("tta",)) == ["tta"]
