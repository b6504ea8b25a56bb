"""The field's published results as data (issue 25 item 4): the table, its checks, its marks,
and the report's block beside each benchmark."""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest

from shapebench.evaluation.protocols import FACTS, get_protocol
from shapebench.reports.published import (
    COLUMNS,
    PublishedTableError,
    benchmarks_of,
    load_published,
    our_mean_errors,
    protocol_mark,
    published_beside,
)


def _row(table: pd.DataFrame, **where) -> pd.Series:
    hit = table
    for key, value in where.items():
        hit = hit[hit[key] == value]
    assert len(hit) == 1, (where, len(hit))
    return hit.iloc[0]


def test_the_table_holds_the_references_values_with_their_grades_and_facts():
    table = load_published()
    assert tuple(table.columns) == COLUMNS
    # section 2 of the reference, spot checks across its rows and columns
    ulrssm = _row(table, method="ULRSSM", benchmark="faust_r", train="faust_r")
    assert ulrssm["value"] == 1.6 and ulrssm["grade"] == "P, Q" and ulrssm["supervision"] == "unsupervised"
    assert {f: ulrssm[f] for f in FACTS} == get_protocol("ulrssm").facts()
    cross = _row(table, method="ULRSSM", benchmark="scape_r", train="faust_r")
    assert cross["value"] == 2.2 and cross["tta"] == "yes" and "6.66" in cross["note"]
    hybrid = _row(table, method="HybridFMaps, 3-5 seeds", benchmark="faust_r")
    assert (hybrid["value"], hybrid["spread"], hybrid["grade"]) == (1.36, 0.01, "P")
    smal = table[(table["method"] == "DeepFAFM") & (table["benchmark"] == "smal_r")]
    assert sorted(smal["value"]) == [3.90, 4.30] and smal["split"].str.contains("test_cat.txt").sum() == 1
    for method in ("AttentiveFMaps", "DiffZO"):
        row = _row(table, method=method, benchmark="faust_r", train="faust_r")
        assert {f: row[f] for f in FACTS} == get_protocol("attentivefmaps").facts()
    zoomout = _row(table, method="ZoomOut", benchmark="faust_r")
    assert zoomout["value"] == 6.1 and zoomout["supervision"] == "axiomatic"
    assert all(zoomout[f] == "" for f in FACTS)  # unknown facts are empty
    geomfmaps = _row(table, method="GeomFmaps", benchmark="faust_r", train="faust_r")
    assert geomfmaps["value"] == 3.5 and geomfmaps["supervision"] == "supervised"
    s19 = _row(table, method="AttentiveFMaps", benchmark="shrec19_r")
    assert (s19["value"], s19["train"]) == (5.8, "faust_r")
    dt4d = table[(table["method"] == "ZoomOut") & (table["benchmark"] == "dt4d_h")]
    assert dict(zip(dt4d["split"], dt4d["value"], strict=True)) == {"intra": 4.0, "inter": 29.0}
    assert set(table["grade"].str.replace(" ", "").str.split(",").explode()) <= {"P", "Q", "N"}
    assert set(table["benchmark"]) <= {"faust_r", "faust_a", "scape_r", "scape_a", "shrec19_r",
                                       "smal_r", "dt4d_h", "topkids", "FAUST", "SCAPE", "TOSCA"}


def test_the_seed_papers_block_is_one_case_of_the_table():
    from shapebench.reports.paper import load_reference

    figures = load_reference()["figures"]
    assert len(figures) == 11 and {f["dataset"] for f in figures} == {"FAUST", "SCAPE", "TOSCA"}
    faust = {(f["method"], f["column"]): f for f in figures if f["dataset"] == "FAUST"}
    assert faust[("triplet_cnn", "≤0.3 ÷diam")]["value"] == 87.2
    assert faust[("triplet_cnn", "≤0.3 ÷diam")]["matcher"] == "spectral"
    assert faust[("hks", "CMC@50")]["value"] == 26.0 and "matcher" not in faust[("hks", "CMC@50")]
    rows = load_published().query("protocol == 'chen2018'")
    assert len(rows) == 11 and {f: rows.iloc[0][f] for f in FACTS} == get_protocol("chen2018").facts()


GOOD = ('{ method = "X", benchmark = "faust_r", train = "faust_r", supervision = "unsupervised", '
        'value = 1.5, source = "paper", grade = "Q" }')


@pytest.mark.parametrize("bad, says", [
    ('{ method = "Y", benchmark = "faust", value = 1.0, source = "s", grade = "Q" }', "benchmark"),
    ('{ method = "Y", benchmark = "faust_r", value = "1.0", source = "s", grade = "Q" }', "number"),
    ('{ method = "Y", benchmark = "faust_r", source = "s", grade = "Q" }', "missing value"),
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "[Q]" }', "grade"),
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "Q", colour = "red" }',
     "unknown key"),
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "Q", protocol = "ulrsm" }',
     "ulrssm"),  # did-you-mean
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "Q", protocol = "ulrssm", '
     'pairs = "unordered" }', "contradicts"),
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "Q", geodesics = "magic" }',
     "geodesics"),
    ('{ method = "Y", benchmark = "faust_r", value = 1.0, source = "s", grade = "Q", supervision = "weak" }',
     "supervision"),
])
def test_a_malformed_row_is_refused_naming_the_row(tmp_path, bad, says):
    path = tmp_path / "published.toml"
    path.write_text(f"version = 1\nrows = [\n  {GOOD},\n  {bad},\n]\n")
    with pytest.raises(PublishedTableError) as err:
        load_published(path)
    message = str(err.value)
    assert str(path) in message and "row 2" in message and "'Y'" in message and says in message
    path.write_text(f"version = 1\nrows = [\n  {GOOD},\n]\n")
    assert len(load_published(path)) == 1


def test_a_duplicate_or_another_version_is_refused(tmp_path):
    path = tmp_path / "published.toml"
    path.write_text(f"version = 1\nrows = [\n  {GOOD},\n  {GOOD},\n]\n")
    with pytest.raises(PublishedTableError, match="row 2 .*second value"):
        load_published(path)
    path.write_text(f"version = 2\nrows = [\n  {GOOD},\n]\n")
    with pytest.raises(PublishedTableError, match="version 2"):
        load_published(path)


def test_marks_name_the_facts_that_differ():
    table = load_published()
    ulrssm = _row(table, method="ULRSSM", benchmark="faust_r", train="faust_r")
    assert protocol_mark(ulrssm, "ulrssm") == "same protocol"
    mark = protocol_mark(ulrssm, "attentivefmaps")
    a, b = get_protocol("ulrssm").facts(), get_protocol("attentivefmaps").facts()
    expected = [f for f in FACTS if a[f] != b[f]]
    assert mark == "differs: " + ", ".join(expected) and "pairs" in expected
    assert protocol_mark(_row(table, method="ULRSSM", benchmark="scape_r", train="faust_r"),
                         "ulrssm") == "differs: test-time adaptation"
    # unknown facts differ: every fact of a row without a protocol is named
    assert protocol_mark(_row(table, method="ZoomOut", benchmark="faust_r"), "shapebench") == (
        "differs: " + ", ".join(FACTS))


def test_a_runs_dataset_maps_to_its_benchmarks_by_registered_name():
    assert benchmarks_of("faust_r") == ["faust_r", "FAUST"]
    assert benchmarks_of("scape_a") == ["scape_a", "SCAPE"]
    assert benchmarks_of("tosca_r") == ["TOSCA"]
    assert benchmarks_of("smal_r") == ["smal_r"] and benchmarks_of("synthetic") == []


def _scores(protocols: dict[str, float | None]) -> pd.DataFrame:
    rows = []
    for protocol, value in protocols.items():
        for d, m in (("hks", "nn"), ("-", "rf")):
            row = {"dataset": "F", "descriptor": d, "matcher": m, "metric": "mean_error",
                   "value": value if d == "hks" else 2 * value, "run": ""}
            if protocol == "shapebench-old":
                rows.append({**row, "normalization": "sqrt_area"})
                rows.append({**row, "normalization": "geodesic_diameter", "value": 0.5})
            else:
                rows.append({**row, "normalization": get_protocol(protocol).normalization,
                             "protocol": protocol})
    return pd.DataFrame(rows)


def test_our_rows_by_protocol_and_a_missing_column_is_shapebench():
    from shapebench.reports.figures import series_name

    old = our_mean_errors(_scores({"shapebench-old": 0.02}), "F", series_name)
    assert set(old["protocol"]) == {"shapebench"}  # rows without the column
    assert dict(zip(old["series"], old["value"], strict=True)) == pytest.approx({"hks + nn": 2.0, "rf": 4.0})
    named = our_mean_errors(_scores({"ulrssm": 0.015, "attentivefmaps": 0.017}), "F", series_name)
    assert sorted(named["protocol"]) == ["attentivefmaps", "attentivefmaps", "ulrssm", "ulrssm"]
    table = published_beside("faust_r", named, {"hks + nn": "axiomatic", "rf": "supervised"})
    assert list(table["value (x100)"]) == sorted(table["value (x100)"])  # ranked
    ours = table[table["source"].str.startswith("this report")]
    assert len(ours) == 4 and set(ours["supervision"]) == {"axiomatic", "supervised"}
    pub = table[table["source"].str.startswith("published")]
    assert (pub["source"].str.contains(r"\[[PQN]\]")).all()  # every published row graded
    row = pub[pub["method / series"] == "ULRSSM"].iloc[0]
    assert row["vs ulrssm"] == "same protocol" and row["vs attentivefmaps"].startswith("differs: pairs")
    afm = pub[pub["method / series"] == "AttentiveFMaps"].iloc[0]
    assert afm["vs attentivefmaps"] == "same protocol"
    # only the faust_r rows of the table (trained on F or S), never another benchmark's
    faust = load_published().query("benchmark == 'faust_r' and metric == 'mean_error'")
    assert len(pub) == len(faust) and np.isclose(pub["value (x100)"].sum(), faust["value"].sum())


def test_the_report_shows_the_published_rows_beside_a_benchmarks_rows(tmp_path, monkeypatch):
    """A run on faust_r (the tiny run's tables relabelled), with rows under ulrssm: the report
    ranks them with the published faust_r rows, each marked, ours marked supervised where so."""
    from shapebench.cli import main
    from shapebench.reports import figures as figures_mod
    from shapebench.reports.report import write_report

    config = tmp_path / "tiny.toml"
    config.write_text('name = "t"\nseed = 0\nmax_queries = 50\n[[datasets]]\nname = "synthetic"\n'
                      'options = { preset = "tiny" }\nn_pairs = 2\n[[descriptors]]\nname = "hks"\n'
                      '[[matchers]]\nname = "nn"\n[[methods]]\nname = "rf"\n'
                      'params = { n_classes = 40, n_estimators = 4 }\n')
    run = tmp_path / "run"
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    assert main(["run", "--config", str(config), "--out", str(run), "--quiet"]) == 0
    fake = tmp_path / "fake"
    shutil.copytree(run, fake, ignore=shutil.ignore_patterns("report", "cells"))
    for name in ("scores", "curves", "pairs", "timings", "errors"):
        frame = pd.read_parquet(fake / f"{name}.parquet")
        if "dataset" in frame and len(frame):
            frame["dataset"] = "faust_r"
        if name == "scores":  # the same maps scored under ulrssm too (as the runner writes them)
            extra = frame[(frame["metric"] == "mean_error") & (frame["normalization"] == "sqrt_area")]
            extra = extra.assign(protocol="ulrssm", normalization="none", value=extra["value"] * 0.9)
            # and under chen2018, whose normalisation is the built-in column's (never mixed in)
            chen = frame[(frame["metric"] == "mean_error") & (frame["normalization"] == "geodesic_diameter")]
            chen = chen.assign(protocol="chen2018", value=chen["value"] * 3)
            frame = pd.concat([frame, extra, chen], ignore_index=True)
        frame.to_parquet(fake / f"{name}.parquet", index=False)
    for name in ("curve_figure", "timings_figure"):
        monkeypatch.setattr(figures_mod, name, lambda *a, **k: None)
    write_report([fake], tmp_path / "out")
    md = (tmp_path / "out" / "report.md").read_text()
    block = md[md.index("#### Beside the field's published results (faust_r)"):]
    block = block[:block.index("\n#")] if "\n#" in block else block
    lines = [ln for ln in block.splitlines() if ln.startswith("| ") and "---" not in ln]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = [dict(zip(header, [c.strip() for c in ln.strip("|").split("|")], strict=True)) for ln in lines[1:]]
    assert {"vs shapebench", "vs ulrssm", "vs chen2018", "supervision", "TTA", "source"} <= set(header)
    ours = [r for r in rows if r["source"].startswith("this report")]
    assert {(r["method / series"], r["protocol"]) for r in ours} == {
        (s, p) for s in ("hks + nn", "rf") for p in ("shapebench", "ulrssm", "chen2018")}
    assert {r["method / series"]: r["supervision"] for r in ours} == {"hks + nn": "axiomatic",
                                                                     "rf": "supervised"}
    scores = pd.read_parquet(fake / "scores.parquet")
    hks = scores[(scores["descriptor"] == "hks") & (scores["metric"] == "mean_error")
                 & (scores["normalization"] == "sqrt_area")]["value"].item()
    assert any(r["value (x100)"] == f"{100 * hks:.2f}" and r["protocol"] == "shapebench" for r in ours)
    published = [r for r in rows if r["source"].startswith("published")]
    assert len(published) == len(load_published().query("benchmark == 'faust_r'"))
    assert all(r["vs ulrssm"] in ("same protocol",) or r["vs ulrssm"].startswith("differs: ")
               for r in published)
    assert next(r for r in published if r["method / series"] == "ULRSSM")["vs ulrssm"] == "same protocol"
    assert [float(r["value (x100)"]) for r in rows] == sorted(float(r["value (x100)"]) for r in rows)
    # the seed paper's block is there too (FAUST), from the same table
    assert "Beside the paper (FAUST)" in md
    # protocol rows are tabled apart, never mixed into the harness's own columns
    gd = scores[(scores["descriptor"] == "hks") & (scores["metric"] == "mean_error")
                & (scores["normalization"] == "geodesic_diameter")]
    own = gd[gd["protocol"].isna()]["value"].item()
    corr = md[md.index("#### Correspondence"):]
    hks_row = next(ln for ln in corr.splitlines() if ln.startswith("| hks + nn |"))
    assert f"{own:.3f}" in hks_row and f"{3 * own:.3f}" not in hks_row
    by_protocol = md[md.index("#### Mean error by protocol (x100)"):]
    assert "| series | chen2018 | shapebench | ulrssm |" in by_protocol
    # every value with three decimals (1.900 beside 1.899, never 1.9), or a dash
    import re
    table = by_protocol[by_protocol.index("| series |"):].split("\n\n")[0].splitlines()[2:]
    values = [v.strip() for line in table for v in line.strip("|").split("|")[1:]]
    assert values and all(re.fullmatch(r"\d+\.\d{3}|–", v) for v in values), values


def _release_writers():
    """tests/datasets/test_benchmarks.py's release-layout writers (one copy of them)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "datasets" / "test_benchmarks.py"
    spec = importlib.util.spec_from_file_location("_benchmark_layouts", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_score_then_report_sets_faust_r_maps_beside_the_published_rows(tmp_path, monkeypatch):
    """End to end: ``shapebench score`` on a FAUST_r release (the ULRSSM layout fixture)
    under attentivefmaps and ulrssm, then ``shapebench report OUT``: the published faust_r
    rows beside ours, AttentiveFMaps' rows 'same protocol' under attentivefmaps, ULRSSM's
    under ulrssm, the others 'differs: ...', our value the one the score rows hold, and our
    maps' supervision unknown (another codebase's maps), never 'supervised'."""
    from shapebench.cli import main
    from shapebench.reports import figures as figures_mod

    layouts = _release_writers()
    rng = np.random.default_rng(3)
    folder, perms = layouts.faust_r_off(tmp_path, rng)
    maps = tmp_path / "maps"
    maps.mkdir()
    test = layouts.FAUST[80:]
    for a in test:  # the true map, a third of it wrong
        for b in test:
            point_map = np.argsort(perms[b])[perms[a]]
            wrong = rng.random(point_map.size) < 0.3
            point_map[wrong] = rng.integers(0, point_map.size, int(wrong.sum()))
            np.save(maps / f"{a}-{b}.npy", point_map)
    monkeypatch.setenv("SHAPEBENCH_CACHE", str(tmp_path / "cache"))
    for name in ("curve_figure", "timings_figure"):
        monkeypatch.setattr(figures_mod, name, lambda *a, **k: None)
    out = tmp_path / "out"
    assert main(["score", str(maps), "--dataset", "faust_r", "--data-root", str(folder),
                 "--protocol", "attentivefmaps", "--protocol", "ulrssm", "--out", str(out),
                 "--quiet", "--jobs", "1"]) == 0
    assert main(["report", str(out)]) == 0
    md = (out / "report" / "report.md").read_text()
    block = md[md.index("#### Beside the field's published results (faust_r)"):]
    block = block[:block.index("\n#")] if "\n#" in block else block
    lines = [ln for ln in block.splitlines() if ln.startswith("| ") and "---" not in ln]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = [dict(zip(header, [c.strip() for c in ln.strip("|").split("|")], strict=True))
            for ln in lines[1:]]
    assert {"vs attentivefmaps", "vs ulrssm"} <= set(header) and "vs shapebench" not in header
    scores = pd.read_parquet(out / "scores.parquet")
    ours = {r["protocol"]: r for r in rows if r["source"].startswith("this report")}
    assert set(ours) == {"attentivefmaps", "ulrssm"}
    for protocol, row in ours.items():
        value = scores[(scores["metric"] == "mean_error") & (scores["protocol"] == protocol)]
        assert row["value (x100)"] == f"{100 * value['value'].item():.2f}"
        assert row["method / series"] == "maps" and row["supervision"].startswith("unknown")
    published = [r for r in rows if r["source"].startswith("published")]
    assert len(published) == len(load_published().query(
        "benchmark == 'faust_r' and metric == 'mean_error'"))
    for r in published:
        if r["method / series"] == "AttentiveFMaps":
            assert r["vs attentivefmaps"] == "same protocol"
            assert r["vs ulrssm"].startswith("differs: pairs")
        elif r["method / series"] == "ULRSSM" and r["TTA"] == "no":
            assert r["vs ulrssm"] == "same protocol"
            assert r["vs attentivefmaps"].startswith("differs: pairs")
        elif r["protocol"] == "?":
            assert r["vs attentivefmaps"].startswith("differs: ")
            assert r["vs ulrssm"].startswith("differs: ")
    assert any(r["method / series"] == "AttentiveFMaps" for r in published)


def test_the_field_table_has_benchmarks_as_columns_and_marks_published_cells():
    """Ours: mean ± std over seeds x100 per protocol; published cells carry [protocol;
    grade], placed in the column of the benchmark they were trained for."""
    import pandas as pd

    from shapebench.evaluation.protocols import get_protocol
    from shapebench.reports.published import field_table, load_published

    rows = []
    for dataset, base in (("F", 0.0120), ("SMAL_r", 0.0300)):
        for seed, delta in enumerate((0.0, 0.0002, 0.0004)):
            for protocol in ("ulrssm", "attentivefmaps"):
                rows.append({"dataset": dataset, "descriptor": "dn", "matcher": "zo",
                             "metric": "mean_error",
                             "normalization": get_protocol(protocol).normalization,
                             "protocol": protocol, "value": base + delta, "seed": seed})
    scores = pd.DataFrame(rows)
    columns = {"F": ("faust_r", "faust_r"), "SMAL_r": ("smal_r", "smal_r")}
    table = field_table(scores, columns, lambda r: f"{r['descriptor']} + {r['matcher']}",
                        supervision={"dn + zo": "supervised"})
    assert list(table.columns) == ["pipeline", "supervision", "F", "SMAL_r"]
    ours = table.set_index("pipeline").loc["dn + zo [ulrssm]"]
    assert ours["F"] == "1.22 ± 0.02" and ours["SMAL_r"] == "3.02 ± 0.02"
    assert ours["supervision"] == "supervised"
    # a seed-free pipeline's replicates (one set of maps) are not a spread of 0.00
    same = pd.DataFrame([{**rows[0], "descriptor": "wks", "seed": seed} for seed in range(3)])
    free = field_table(same, {"F": ("faust_r", "faust_r")}, lambda r: r["descriptor"])
    assert free.set_index("pipeline").loc["wks [ulrssm]", "F"] == "1.20 (the same in 3 seeds)"
    published = load_published()
    hybrid = published[(published["benchmark"] == "faust_r")
                       & published["method"].str.startswith("HybridFMaps")].iloc[0]
    row = table.set_index("pipeline").loc[hybrid["method"]]
    assert row["F"].startswith(f"{hybrid['value']:.2f}")
    assert row["F"].endswith(f"[{hybrid['protocol'] or '?'}; {hybrid['grade']}]")
    # a published SMAL_r row is in the SMAL_r column only
    smal = published[(published["benchmark"] == "smal_r")
                     & (published["metric"] == "mean_error")].iloc[0]
    row = table.set_index("pipeline").loc[smal["method"]]
    assert row["SMAL_r"] and (row["F"] == "" or smal["method"] in set(
        published[published["benchmark"] == "faust_r"]["method"]))


def test_one_pipeline_of_several_runs_is_one_row_of_the_field_table():
    """FAUST_r's run and SMAL_r's run of the same pipeline fill one row, naming both runs;
    two runs giving the same column keep a row each, named with the run."""
    import pandas as pd

    from shapebench.evaluation.protocols import get_protocol
    from shapebench.reports.figures import series_name
    from shapebench.reports.published import field_table

    def rows(run, dataset, value, matcher="zo"):
        return [{"run": run, "dataset": dataset, "descriptor": "wks", "matcher": matcher,
                 "metric": "mean_error", "protocol": "ulrssm", "seed": 0, "value": value,
                 "normalization": get_protocol("ulrssm").normalization}]

    columns = {"F": ("faust_r", "faust_r"), "SMAL_r": ("smal_r", "smal_r")}
    scores = pd.DataFrame(rows("a", "F", 0.058) + rows("b", "SMAL_r", 0.266)
                          + rows("b", "SMAL_r", 0.1, matcher="nn"))
    table = field_table(scores, columns, series_name).set_index("pipeline")
    assert list(table.columns[:2]) == ["runs", "supervision"]
    row = table.loc["wks + zo [ulrssm]"]
    assert (row["F"], row["SMAL_r"], row["runs"]) == ("5.80 (1 seed)", "26.60 (1 seed)", "a, b")
    assert table.loc["wks + nn [ulrssm]", "runs"] == "b"
    assert table.loc["wks + nn [ulrssm]", "F"] == ""
    scores = pd.concat([scores, pd.DataFrame(rows("c", "F", 0.061))])
    table = field_table(scores, columns, series_name).set_index("pipeline")
    assert "wks + zo [ulrssm]" not in table.index
    assert table.loc["a: wks + zo [ulrssm]", "F"] == "5.80 (1 seed)"
    assert table.loc["c: wks + zo [ulrssm]", "F"] == "6.10 (1 seed)"
    assert table.loc["b: wks + zo [ulrssm]", "SMAL_r"] == "26.60 (1 seed)"
    assert not table.loc["a: wks + zo [ulrssm]", "runs"]


def test_published_rows_of_two_splits_are_two_rows_of_the_field_table():
    """DeepFAFM's SMAL_r logs give 3.90 (32/17) and 4.30 (29/20): two rows, each naming its
    split, neither hiding the other; test-time adaptation is marked."""
    import pandas as pd

    from shapebench.reports.published import field_table

    empty = pd.DataFrame(columns=["dataset", "metric", "matcher", "normalization", "protocol",
                                  "value", "descriptor"])
    table = field_table(empty, {"SMAL_r": ("smal_r", "smal_r")}, lambda r: "x")
    deep = table[table["pipeline"].str.startswith("DeepFAFM")]
    assert len(deep) == 2 and all("split" in name for name in deep["pipeline"])
    assert sorted(v.split()[0] for v in deep["SMAL_r"]) == ["3.90", "4.30"]
    assert table.set_index("pipeline").loc["ULRSSM", "SMAL_r"].endswith("TTA]")
