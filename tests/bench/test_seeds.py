"""The one seed derivation (shapebench.evaluation.seeds): pair, replicate and component seed."""

from __future__ import annotations

from shapebench.evaluation.config import config_from_dict
from shapebench.evaluation.seeds import component_params, pair_seed, replicate_seeds


class WithSeed:
    def __init__(self, k: int = 3, seed: int = 0) -> None:
        self.k, self.seed = k, seed


class WithoutSeed:
    def __init__(self, k: int = 3) -> None:
        self.k = k


def test_pair_and_replicate_seeds():
    config = config_from_dict({"datasets": [{"name": "synthetic"}], "descriptors": [{"name": "xyz"}],
                               "seed": 7, "seeds": [2, 1, 2]})
    assert pair_seed(config) == 7  # the evaluation pairs: the same in every replicate
    assert replicate_seeds(config) == [2, 1]  # the axis, duplicates dropped, in order
    config.seeds = None
    assert replicate_seeds(config) == [7]


def test_the_component_seed_is_the_replicate_seed_unless_params_set_one():
    assert component_params(WithSeed, {"k": 5}, 2) == {"k": 5, "seed": 2}
    assert component_params(WithSeed, {"seed": 9}, 2) == {"seed": 9}
    assert component_params(WithoutSeed, {"k": 5}, 2) == {"k": 5}


def test_cells_of_a_seeds_axis_carry_their_replicate_seed_and_the_pair_seed():
    from shapebench.run.plan import make_plan

    config = config_from_dict({
        "seed": 4, "seeds": [0, 1], "max_queries": 20,
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}],
        "descriptors": [{"name": "xyz"}], "matchers": [{"name": "nn"}]})
    cells = make_plan(config).cells
    assert sorted({c.seed for c in cells}) == [0, 1]
    assert {c.provenance["pair_seed"] for c in cells} == {4}
