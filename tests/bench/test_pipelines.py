"""A descriptor's ``matchers``: pipelines instead of the whole descriptors x matchers product."""

from __future__ import annotations

from shapebench.cli import build_parser
from shapebench.cli.run import apply_overrides
from shapebench.evaluation.config import config_from_dict
from shapebench.run.runner import make_plan

TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}


def _config(hks=None, wks=None):
    def entry(name, matchers):
        return {"name": name} if matchers is None else {"name": name, "matchers": matchers}
    return config_from_dict({"datasets": [dict(TINY)],
                             "descriptors": [entry("hks", hks), entry("wks", wks)],
                             "matchers": ["nn", {"name": "nn", "label": "nn-cos",
                                                 "params": {"metric": "cosine"}}],
                             "metrics": ["geodesic_error"], "max_queries": 50})


def _match_cells(config):
    return {(c.descriptor, c.matcher): c.cell_id for c in make_plan(config).cells
            if c.kind == "match"}


def test_pipelines_are_cells_of_the_product_with_the_same_ids():
    product = _match_cells(_config())
    assert set(product) == {("hks", "nn"), ("hks", "nn-cos"), ("wks", "nn"), ("wks", "nn-cos")}
    pipelines = _match_cells(_config(hks=["nn"], wks=["nn-cos"]))
    assert pipelines == {key: product[key] for key in [("hks", "nn"), ("wks", "nn-cos")]}
    # the descriptor cells are all there: a pipeline selects match cells only
    kinds = [(c.kind, c.descriptor) for c in make_plan(_config(hks=[], wks=["nn"])).cells]
    assert kinds.count(("descriptor", "hks")) == 1 and ("match", "hks") not in kinds
    # saved and read back (run.json's config), the selection stays
    again = config_from_dict(_config(hks=["nn"]).to_dict())
    assert again.descriptors[0].matchers == ["nn"] and again.descriptors[1].matchers is None


def test_matchers_named_on_the_command_line_replace_the_pipelines():
    args = build_parser().parse_args(["run", "--matcher", "nn-cos"])
    config = apply_overrides(_config(hks=["nn"]), args)
    assert [d.matchers for d in config.descriptors] == [None, None]
