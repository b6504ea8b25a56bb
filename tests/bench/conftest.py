"""Fixtures shared by the tests of ``score`` and of the seams users hit."""

from __future__ import annotations

import pytest

#: The protocols the exported maps are written for (all the pairs any of them scores).
EXPORT_PROTOCOLS = ["shapebench", "attentivefmaps", "ulrssm"]
TINY = {"name": "synthetic", "options": {"preset": "tiny"}, "pairs": "all", "n_pairs": 4}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A run of WKS + nn on the tiny synthetic set with its maps exported: ``(run, maps
    folder)``."""
    from shapebench.evaluation.config import config_from_dict
    from shapebench.evaluation.stages import maps_dir
    from shapebench.run.runner import make_plan, run_benchmark

    config = config_from_dict({"datasets": [dict(TINY)], "descriptors": ["wks"],
                               "matchers": ["nn"], "metrics": ["geodesic_error"],
                               "max_queries": 100, "protocols": EXPORT_PROTOCOLS,
                               "export_maps": True})
    run = run_benchmark(config, tmp_path_factory.mktemp("run"), progress=False)
    cell = next(c for c in make_plan(config).cells if c.kind == "match")
    return run, maps_dir(run.path, cell.cell_id, cell.provenance)
