"""The matcher conformance suite (it passes the built-ins, fails broken ones) and the CLI."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.matching.conformance import check_matcher

sys.path.insert(0, str(Path(__file__).parent))
from test_registry import PLUGIN  # noqa: E402

BROKEN = PLUGIN + '''

class OutOfRange(Reversed):
    info = MatcherInfo(name="out_of_range", needs=())

    def match(self, source, target, queries=None, seed=0):
        corr = super().match(source, target, queries, seed)
        return Correspondence(corr.source, corr.target + target.n_vertices, corr.confidence,
                              "out_of_range", {})


class Random(Reversed):
    info = MatcherInfo(name="random_unseeded", needs=())

    def match(self, source, target, queries=None, seed=0):
        n = source.n_vertices
        tgt = np.random.default_rng().integers(0, target.n_vertices, n)
        return Correspondence(np.arange(n), tgt.astype(np.int64), np.zeros(n), "r", {})
'''


@pytest.fixture
def broken(tmp_path):
    path = tmp_path / "broken_matchers.py"
    path.write_text(BROKEN)
    return path


SLOW = pytest.mark.slow  # each check takes 10-30 s on a shared 2-core machine


# the registered matchers run in tests/bench/test_builtins_conform.py (from the registry);
# here the built-in chains the configs use, and the names of the checks
@pytest.mark.parametrize("name", ["fmap+zoomout", *(pytest.param(n, marks=SLOW) for n in (
    "nn+zoomout", "spectral+zoomout"))])
def test_builtin_chains_pass_the_suite(name):
    report = check_matcher(name)
    assert report.passed, report.format_table()
    assert [r.name for r in report.results] == ["contract", "output", "identity", "permutation",
                                                "deterministic"]


def test_broken_matchers_fail_the_right_checks(broken):
    def failed(cls):
        return {r.name for r in check_matcher(f"{broken}:{cls}").results if r.status == "fail"}

    assert failed("Reversed") == {"identity", "permutation"}
    assert {"output", "permutation"} <= failed("OutOfRange")
    assert "deterministic" in failed("Random")


def test_cli_matchers_list_info_check(broken, capsys):
    assert main(["matchers", "list"]) == 0
    out = capsys.readouterr().out
    assert "zoomout" in out and "refiner" in out
    assert main(["matchers", "info", "nn+zoomout"]) == 0
    assert "Melzi" in capsys.readouterr().out
    assert main(["matchers", "info", "zoomot"]) == 2
    assert "Did you mean 'zoomout'" in capsys.readouterr().err
    assert main(["matchers", "check", "nn"]) == 0
    assert main(["matchers", "check", f"{broken}:Reversed", "--json"]) == 1
    assert '"passed": false' in capsys.readouterr().out


@SLOW
def test_cli_match_writes_the_map_and_scores_it(tmp_path, capsys):
    from shapebench.datasets.synthetic import generate_record
    from shapebench.geometry.io import write_mesh

    a = generate_record("human", 0, 0, n_vertices=1500, remesh=True)
    b = generate_record("human", 0, 1, n_vertices=1500, remesh=True)
    files = {}
    for key, rec in (("a", a), ("b", b)):
        files[key] = tmp_path / f"{key}.off"
        write_mesh(files[key], rec.shape)
        files[f"gt_{key}"] = tmp_path / f"{key}.vts"
        rows = rec.template_to_vertex[::10]  # 1 template point in 10 keeps the geodesics cheap
        files[f"gt_{key}"].write_text("\n".join(str(i + 1) for i in rows) + "\n")
    out = tmp_path / "map.npy"
    rc = main(["match", str(files["a"]), str(files["b"]), "--descriptor", "wks",
               "--matcher", "fmap+zoomout", "--out", str(out), "--gt-a", str(files["gt_a"]),
               "--gt-b", str(files["gt_b"]), "--index-base", "1"])
    text = capsys.readouterr().out
    assert rc == 0, text
    point_map = np.load(out)
    assert point_map.dtype == np.int64 and point_map.shape == (a.shape.n_vertices,)
    assert point_map.min() >= 0 and point_map.max() < b.shape.n_vertices
    assert "mean error / sqrt_area" in text and "mean error / geodesic_diameter" in text
    sqrt_area_error = float(text.split("mean error / sqrt_area")[1].split()[0])
    assert sqrt_area_error < 0.05  # the pair is solved (cf. test_pyfm_reference)
    # bad input: exit 2 with a message naming the problem
    assert main(["match", str(tmp_path / "nope.off"), str(files["b"]), "--out", str(out)]) == 2
    assert "nope.off" in capsys.readouterr().err
    assert main(["match", str(files["a"]), str(files["b"]), "--out", str(out), "--matcher", "fmapp"]) == 2
    assert "Did you mean" in capsys.readouterr().err
    bad_gt = tmp_path / "bad.vts"
    bad_gt.write_text("0\n")
    assert main(["match", str(files["a"]), str(files["b"]), "--out", str(out), "--matcher", "nn",
                 "--gt-a", str(bad_gt), "--gt-b", str(files["gt_b"])]) == 2
    assert "bad.vts" in capsys.readouterr().err
