"""The comparison report, from a small synthetic run made once with ``shapebench run``.

Checks: every figure file is a valid image (PNG via PIL, SVG parses as XML); the HTML has
every section, embeds its images and links nothing outside itself; the summary tables
equal the parquet scores; two runs compare side by side; the report reads results and
never recomputes them; the paper block for FAUST-like datasets; it renders in Chromium.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from shapebench.cli import main
from shapebench.reports import figures as figures_mod
from shapebench.reports import render
from shapebench.reports.report import (
    DESCRIPTOR_COLUMNS,
    MATCH_COLUMNS,
    load_reference,
    paper_comparison,
    run_names,
    summary_table,
    write_report,
)
from shapebench.run.results import load_artifact, load_run

CONFIG = """
name = "report-test"
seed = 0
max_queries = 100
[[datasets]]
name = "synthetic"
options = { preset = "tiny" }
n_pairs = 3
[[descriptors]]
name = "hks"
[[descriptors]]
name = "xyz"
[[matchers]]
name = "nn"
[[matchers]]
name = "spectral"
[[methods]]
name = "rf"
params = { n_classes = 40, n_estimators = 4 }
"""

EXPECTED_FIGURES = ("cmc", "roc", "geodesic_error_geodesic_diameter", "geodesic_error_sqrt_area",
                    "geodesic_error_sym_geodesic_diameter", "timings")
# mesh figures are PNG only (their meshes would be rasterized in an SVG anyway); one matches
# figure per matcher and method cell
MESH_FIGURES = ("similarity/similarity_synthetic", "matches/matches_synthetic_hks_spectral",
                "matches/matches_synthetic_xyz_spectral", "matches/matches_synthetic_hks_nn",
                "matches/matches_synthetic_xyz_nn", "matches/matches_synthetic_rf")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A finished tiny run, made by ``shapebench run`` (which also writes its report)."""
    out = tmp_path_factory.mktemp("report-run") / "tiny"
    config = out.parent / "tiny.toml"
    config.write_text(CONFIG)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SHAPEBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "shapebench-cache"))
        assert main(["run", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def report_dir(run_dir) -> Path:
    return run_dir / "report"


def _check_png(path: Path) -> None:
    with Image.open(path) as image:
        image.verify()
    with Image.open(path) as image:
        assert image.format == "PNG"
        assert min(image.size) > 100, f"{path.name}: tiny image {image.size}"
        pixels = np.asarray(image.convert("L"), dtype=float)
    assert pixels.std() > 5, f"{path.name} looks blank"


def _point(cell: str) -> str:
    """The point estimate of a summary cell ``**82.3** ± 1.0 (2 seeds) [78.1, 86.0]``."""
    return cell.split(" [")[0].split(" ±")[0].strip("*")


def _interval(cell: str) -> tuple[float, float] | None:
    m = re.search(r"\[([-0-9.]+), ([-0-9.]+)\]$", cell)
    return (float(m.group(1)), float(m.group(2))) if m else None


def _md_table(md: str, heading: str, after: str) -> pd.DataFrame:
    """The pipe table under ``heading`` that follows ``after`` in the Markdown report."""
    start = md.index(after)
    start = md.index(heading, start)
    lines = []
    for line in md[start:].splitlines()[1:]:
        if line.startswith("|"):
            lines.append(line)
        elif lines:
            break
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
    return pd.DataFrame(rows[2:], columns=rows[0]).set_index(rows[0][0])


# -- the report of one run -----------------------------------------------------------------
def test_run_command_writes_the_report(report_dir):
    assert (report_dir / "report.html").is_file()
    assert (report_dir / "report.md").is_file()


def test_every_figure_exists_and_is_a_valid_image(report_dir):
    fig_dir = report_dir / "figures"
    for stem in EXPECTED_FIGURES:
        png, svg = fig_dir / f"{stem}.png", fig_dir / f"{stem}.svg"
        assert png.is_file() and svg.is_file(), stem
        _check_png(png)
        assert ET.parse(svg).getroot().tag.endswith("svg")
    for stem in MESH_FIGURES:
        _check_png(fig_dir / f"{stem}.png")
    # every PNG is embedded once in the HTML and linked from the Markdown
    pngs = sorted(fig_dir.rglob("*.png"))
    html = (report_dir / "report.html").read_text()
    md = (report_dir / "report.md").read_text()
    assert html.count('src="data:image/png;base64,') == len(pngs)
    for png in pngs:
        assert f"(figures/{png.relative_to(fig_dir).as_posix()})" in md


def test_html_has_every_section_and_is_self_contained(report_dir):
    html = (report_dir / "report.html").read_text()
    for anchor in ("runs", "summary", "summary-synthetic", "figures", "meshes-synthetic", "training",
                   "timings", "errors"):
        assert f'id="{anchor}"' in html, anchor
    for text in ("Descriptors", "Correspondence", "configuration of tiny", "machine of tiny",
                 "No cell failed.", "No learned descriptor"):
        assert text in html, text
    assert html.startswith("<!DOCTYPE html>") and html.rstrip().endswith("</html>")
    srcs = re.findall(r'\bsrc="([^"]*)"', html)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert all(h.startswith("#") for h in re.findall(r'\bhref="([^"]*)"', html))
    assert "<link" not in html and "url(" not in html
    # scripts: only the 3D viewer, inline, once (its data and its code), nothing fetched
    scripts = re.findall(r"<script([^>]*)>(.*?)</script>", html, flags=re.S)
    assert [attrs for attrs, _ in scripts] == [' type="application/json" id="sb-viewer-data"', ""]
    code = scripts[1][1]
    for word in ("fetch(", "XMLHttpRequest", "http://", "https://", "import(", "WebSocket"):
        assert word not in code


def test_summary_tables_equal_the_parquet_scores(run_dir, report_dir):
    scores = pd.read_parquet(run_dir / "scores.parquet")
    md = (report_dir / "report.md").read_text()
    for heading, columns, kind in (("#### Descriptors", DESCRIPTOR_COLUMNS, "descriptor"),
                                   ("#### Correspondence", MATCH_COLUMNS, "match")):
        table = _md_table(md, heading, "### synthetic")
        n_checked = 0
        for metric, label, higher, normalization, unit in columns:
            header = next(c for c in table.columns if c.startswith(label + " ") or c == label)
            assert header.endswith("↑" if higher else "↓")
            rows = scores[(scores["dataset"] == "synthetic") & (scores["metric"] == metric)]
            rows = rows[rows["matcher"] == "-"] if kind == "descriptor" else rows[rows["matcher"] != "-"]
            if normalization:
                rows = rows[rows["normalization"] == normalization]
            assert len(rows), metric
            values = {}
            for _, row in rows.iterrows():
                series = figures_mod.series_name(row)
                values[series] = row["value"]
                name = next(i for i in table.index if i.rstrip(" †") == series)
                expected = f"{100 * row['value']:.1f}" if unit == "%" else f"{row['value']:.3f}"
                assert _point(table.loc[name, header]) == expected, (metric, series)
                n_checked += 1
            best = max(values.values()) if higher else min(values.values())
            for series, value in values.items():
                name = next(i for i in table.index if i.rstrip(" †") == series)
                assert table.loc[name, header].startswith("**") == bool(np.isclose(value, best))
        assert n_checked >= 10
    # and the table function itself, exactly
    dtab = summary_table(scores, "synthetic", DESCRIPTOR_COLUMNS, "descriptor")
    hks = scores[(scores["descriptor"] == "hks") & (scores["matcher"] == "-")
                 & (scores["metric"] == "cmc@10")]["value"].item()
    assert dtab.loc["hks", "CMC@10"] == hks
    assert set(dtab.index) == {"hks", "xyz"}
    mtab = summary_table(scores, "synthetic", MATCH_COLUMNS, "match")
    assert set(mtab.index) == {"hks + nn", "hks + spectral", "xyz + nn", "xyz + spectral", "rf"}


def test_baselines_dashed_and_colours_follow_the_descriptor():
    palette = figures_mod.Palette(["hks", "hks + nn", "xyz + spectral", "rf"], baselines={"xyz", "rf"})
    assert palette.style("hks")["linestyle"] == "-"
    assert palette.style("xyz + spectral")["linestyle"] == "--"
    assert palette.style("rf")["linestyle"] == "--"
    assert palette.colour("hks") == palette.colour("hks + nn") != palette.colour("xyz + spectral")
    assert palette.style("hks + nn").get("marker") is None
    assert palette.style("xyz + spectral")["marker"] == "o"


# -- several runs, read only ------------------------------------------------------------------
@pytest.mark.slow  # renders every figure twice: ~12 s of CPU, more on a busy machine
def test_two_runs_side_by_side_read_results_only(run_dir, tmp_path, monkeypatch):
    base, variant = tmp_path / "base", tmp_path / "variant"
    shutil.copytree(run_dir, base, ignore=shutil.ignore_patterns("report"))
    shutil.copytree(run_dir, variant, ignore=shutil.ignore_patterns("report"))
    # edit a stored score: the report must show it (it reads, it does not recompute)
    scores = pd.read_parquet(variant / "scores.parquet")
    hit = (scores["descriptor"] == "hks") & (scores["matcher"] == "-") & (scores["metric"] == "cmc@1")
    scores.loc[hit, "value"] = 0.987
    scores.to_parquet(variant / "scores.parquet", index=False)
    # the variant ran hks with another parameter: its series say so
    meta = json.loads((variant / "run.json").read_text())
    next(d for d in meta["config"]["descriptors"] if d["label"] == "hks")["params"] = {"k": 50}
    (variant / "run.json").write_text(json.dumps(meta))

    def forbidden(*args, **kwargs):
        raise AssertionError("the report recomputed something")

    import shapebench.evaluation.cell
    import shapebench.evaluation.pair
    import shapebench.geometry.spectrum
    import shapebench.run.runner
    import shapebench.run.worker
    from shapebench.descriptors.base import Descriptor

    run, evaluation = shapebench.run, shapebench.evaluation
    for module, name in ((run.runner, "run_benchmark"), (run.worker, "execute_cell"),
                         (run.worker, "execute_fit"), (evaluation.pair, "geodesic_rows"),
                         (evaluation.pair, "normalisers"), (evaluation.cell, "evaluate_pair"),
                         (evaluation.cell, "aggregate"),
                         (shapebench.geometry.spectrum, "compute_spectrum"),
                         (Descriptor, "compute"), (Descriptor, "compute_cached")):
        monkeypatch.setattr(module, name, forbidden)

    out = tmp_path / "compare"
    assert main(["report", str(base), str(variant), "--out", str(out), "--title", "two runs"]) == 0
    md = (out / "report.md").read_text()
    table = _md_table(md, "#### Descriptors", "### synthetic")
    assert {"base: hks[k=default]", "variant: hks[k=50]", "base: xyz †", "variant: xyz †"} <= set(table.index)
    assert _point(table.loc["variant: hks[k=50]", "CMC@1 (%) ↑"]) == "98.7"
    assert table.loc["variant: hks[k=50]", "CMC@1 (%) ↑"].startswith("**98.7**")
    assert table.loc["base: hks[k=default]", "CMC@1 (%) ↑"] != table.loc["variant: hks[k=50]", "CMC@1 (%) ↑"]
    assert "Configuration differences between the runs" in md
    assert "| descriptors[hks].params.k | – | 50 |" in md  # one row per differing key path
    assert "| synthetic | hks | 98.7 (variant: hks[k=50]) |" in md[md.index("Leaderboard across"):]
    for stem in ("similarity/base_similarity_synthetic", "similarity/variant_similarity_synthetic",
                 "matches/variant_matches_synthetic_hks_k_50_spectral"):
        _check_png(out / "figures" / f"{stem}.png")
    html = (out / "report.html").read_text()
    assert "<title>two runs</title>" in html and "variant: hks[k=50] + spectral" in html


def test_report_command_rejects_a_non_run_directory(tmp_path, capsys):
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "not a shapebench run directory" in capsys.readouterr().err


def test_run_names_are_unique(tmp_path):
    assert run_names([tmp_path / "a" / "run", tmp_path / "b" / "run", tmp_path / "c"]) == \
        ["a/run", "b/run", "c"]
    assert len(set(run_names([tmp_path / "x", tmp_path / "x"]))) == 2


# -- the paper block ---------------------------------------------------------------------------
def test_paper_block_only_beside_the_papers_method_and_baselines():
    reference = load_reference()
    faust = {f["label"]: f for f in reference["figures"] if f["dataset"] == "FAUST"}
    dtab = pd.DataFrame({"CMC@50": [0.30, 0.91, 0.93, 0.99, 0.97]},
                        index=["hks", "tcnn-paper", "tcnn-improved", "my_plugin", "xyz"])
    mtab = pd.DataFrame({"≤0.3 ÷diam": [0.70, 0.85, 0.87, 0.95, 0.99, 0.6]},
                        index=["hks + sm", "tcnn-paper + sm", "tcnn-improved + sm", "my_plugin + sm",
                               "tcnn-paper + nn", "forest"])
    names = {"tcnn-paper": "triplet_cnn", "tcnn-improved": "triplet_cnn", "my_plugin": "plugin"}
    table = paper_comparison("FAUST_r", dtab, mtab, names, {"sm": "spectral", "nn": "nn", "forest": "rf"})
    beside = {(r["figure"], r["series here"]): r["here (%)"] for _, r in table.iterrows()}
    acc = next(k for k in faust if k.startswith("accuracy"))
    cmc = next(k for k in faust if k.startswith("learned"))
    rf = next(k for k in faust if k.startswith("RF"))
    # both recipes, spectral matching only; never the plugin (learned or not), never xyz
    assert {s for f, s in beside if f == acc} == {"tcnn-paper + sm", "tcnn-improved + sm"}
    assert {s for f, s in beside if f == cmc} == {"tcnn-paper", "tcnn-improved"}
    assert beside[(cmc, "tcnn-improved")] == pytest.approx(93.0)
    assert beside[(rf, "forest")] == pytest.approx(60.0)
    assert not any("my_plugin" in s or "xyz" in s for _, s in beside)
    assert (table.set_index("figure").loc[acc, "paper (%)"] == faust[acc]["value"]).all()
    assert paper_comparison("synthetic", dtab, mtab) is None
    tosca = paper_comparison("tosca_isometric", dtab.drop(["tcnn-paper", "tcnn-improved"]), mtab)
    assert "no triplet_cnn series in this run" in " ".join(tosca["series here"])


def test_paper_warns_when_pairs_are_fewer_than_the_papers():
    from shapebench.reports.report import paper_warnings

    notes = paper_warnings("faust_r", 5)
    assert notes[0].startswith("Warning: this run evaluated 5 pair(s)") and "190 pairs" in notes[0]
    assert not paper_warnings("faust_r", 400)[0].startswith("Warning")
    assert any("FAUST_r" in n for n in notes)


def test_report_of_a_faust_like_dataset_has_the_paper_block(run_dir, tmp_path, monkeypatch):
    fake = tmp_path / "fake"
    shutil.copytree(run_dir, fake, ignore=shutil.ignore_patterns("report", "cells"))
    for name in ("scores", "curves", "pairs", "timings", "errors"):
        frame = pd.read_parquet(fake / f"{name}.parquet")
        if "dataset" in frame and len(frame):
            frame["dataset"] = "faust_r"
        frame.to_parquet(fake / f"{name}.parquet", index=False)
    # figures are tested above; here only the document (no mesh artifacts were copied)
    for name in ("curve_figure", "timings_figure"):
        monkeypatch.setattr(figures_mod, name, lambda *a, **k: None)
    html = write_report([fake], tmp_path / "out").read_text()
    md = (tmp_path / "out" / "report.md").read_text()
    assert 'id="paper-faust_r"' in html and "Beside the paper (FAUST)" in md
    paper = _md_table(md, "#### Beside the paper", "### faust_r").reset_index()
    faust = [f for f in load_reference()["figures"] if f["dataset"] == "FAUST"]
    # hks and rf are in the run: their figures are set beside them; no triplet_cnn here
    hks = next(f for f in faust if f["method"] == "hks")
    row = paper[paper["figure"] == hks["label"]].iloc[0]
    assert row["series here"] == "hks" and row["paper (%)"] == f"{hks['value']:g}"
    scores = load_run(run_dir).scores
    cmc = scores[(scores["metric"] == "cmc@50") & (scores["descriptor"] == "hks")
                 & (scores["matcher"] == "-")]["value"].item()
    assert row["here (%)"] == f"{100 * cmc:.1f}"
    rf = next(f for f in faust if f["method"] == "rf")
    acc = scores[(scores["metric"] == "correct@0.3") & (scores["normalization"] == "geodesic_diameter")
                 & (scores["descriptor"] == "-") & (scores["matcher"] == "rf")]["value"].item()
    assert paper[paper["figure"] == rf["label"]].iloc[0]["here (%)"] == f"{100 * acc:.1f}"
    assert set(paper["series here"]) <= {"hks", "rf", "no triplet_cnn + spectral series in this run",
                                         "no triplet_cnn series in this run"}
    assert "**Warning: this run evaluated 3 pair(s) of faust_r" in md and 'class="warning"' in html
    assert "Protocol differences" in md


# -- the browser ------------------------------------------------------------------------------
def test_html_renders_in_headless_chromium(report_dir, tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install chromium chromium-driver)")
    shot = tmp_path / "screenshot.png"
    subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                    "--no-first-run", "--disable-background-networking", "--disable-component-update",
                    "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}",
                    f"--screenshot={shot}", "--window-size=1280,2000",
                    (report_dir / "report.html").resolve().as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file(), "Chromium wrote no screenshot"
    with Image.open(shot) as image:
        image.verify()
    with Image.open(shot) as image:
        assert image.size == (1280, 2000)
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    assert pixels.std() > 10, "the screenshot is blank"
    # some of the page is dark text on the light background, not just an empty page
    assert (pixels.mean(axis=2) < 100).mean() > 0.002


# -- uncertainty ------------------------------------------------------------------------------
def test_headline_numbers_carry_bootstrap_cis_containing_the_point(run_dir, report_dir):
    """Every cell with per-pair values has a CI, the CI contains the shown mean, and it is
    the seeded percentile bootstrap of exactly those pair values."""
    from shapebench.reports.stats import bootstrap_ci, pair_metric

    md = (report_dir / "report.md").read_text()
    pairs = pd.read_parquet(run_dir / "pairs.parquet")
    n_ci = 0
    for heading, columns, kind in (("#### Descriptors", DESCRIPTOR_COLUMNS, "descriptor"),
                                   ("#### Correspondence", MATCH_COLUMNS, "match")):
        table = _md_table(md, heading, "### synthetic")
        for metric, label, _, normalization, unit in columns:
            header = next(c for c in table.columns if c.startswith(label + " ") or c == label)
            for name, cell in table[header].items():
                series = name.rstrip(" †")
                desc, _, matcher = series.partition(" + ")
                if kind == "descriptor":
                    rows = pairs[(pairs["descriptor"] == desc) & (pairs["matcher"] == "-")]
                elif matcher:
                    rows = pairs[(pairs["descriptor"] == desc) & (pairs["matcher"] == matcher)]
                else:
                    rows = pairs[(pairs["descriptor"] == "-") & (pairs["matcher"] == series)]
                values = rows[rows["metric"] == pair_metric(metric, normalization)]["value"]
                interval = _interval(cell)
                if len(values) < 2:
                    assert interval is None, (series, label)
                    continue
                assert interval is not None, (series, label, cell)
                scale = 100 if unit == "%" else 1
                point = float(_point(cell))
                assert interval[0] <= point <= interval[1], (series, label, cell)
                low, high = bootstrap_ci(values.to_numpy())
                fmt = "{:.1f}" if unit == "%" else "{:.3f}"
                assert interval == (float(fmt.format(scale * low)), float(fmt.format(scale * high)))
                n_ci += 1
    assert n_ci >= 15
    assert "bootstrap over the evaluated pairs" in md and "seed 0" in md


def test_per_pair_tables_equal_pairs_parquet_worst_first(run_dir, report_dir, md_table):
    pairs = pd.read_parquet(run_dir / "pairs.parquet")
    html = (report_dir / "report.html").read_text()
    assert html.count('<details class="pairs">') == 2
    md = (report_dir / "report.md").read_text()
    for kind, after in (("descriptors", "per-pair values (descriptors"),
                        ("correspondence", "per-pair values (correspondence")):
        table = md_table(md, after, index=False)
        sub = pairs[(pairs["matcher"] == "-") == (kind == "descriptors")]
        assert len(table) == len(sub.drop_duplicates(["descriptor", "matcher", "source", "target"]))
        for _, row in sub.iterrows():
            series = figures_mod.series_name(row)
            hit = table[(table["series"] == series) & (table["source"] == row["source"])
                        & (table["target"] == row["target"])]
            assert len(hit) == 1
            assert float(hit[row["metric"]].item()) == pytest.approx(row["value"], abs=5e-5)
        key = "mean_error/geodesic_diameter" if kind == "correspondence" else "cmc@10"
        values = table[key].astype(float).to_numpy()
        assert (np.diff(values) <= 0).all() if kind == "correspondence" else (np.diff(values) >= 0).all()


def test_bootstrap_ci_is_seeded_and_matches_the_normal_approximation():
    from shapebench.reports.stats import bootstrap_ci

    rng = np.random.default_rng(1)
    values = rng.normal(3.0, 2.0, size=400)
    low, high = bootstrap_ci(values)
    half = 1.96 * values.std(ddof=1) / np.sqrt(len(values))
    assert low < values.mean() < high
    assert low == pytest.approx(values.mean() - half, abs=0.25 * half)
    assert high == pytest.approx(values.mean() + half, abs=0.25 * half)
    assert bootstrap_ci(values) == (low, high)  # seeded
    assert bootstrap_ci(values, seed=5) != (low, high)
    assert all(np.isnan(bootstrap_ci(np.array([1.0]))))
    assert bootstrap_ci(np.array([0.5, 0.5, 0.5])) == (0.5, 0.5)


def test_mean_and_std_over_seeds_when_a_series_has_several():
    rows = [{"dataset": "d", "descriptor": "triplet_cnn", "matcher": "-", "metric": "cmc@1",
             "value": v, "seed": seed, "normalization": None} for seed, v in ((0, 0.2), (1, 0.4), (2, 0.6))]
    rows.append({"dataset": "d", "descriptor": "hks", "matcher": "-", "metric": "cmc@1", "value": 0.3,
                 "seed": 0, "normalization": None})
    table = summary_table(pd.DataFrame(rows), "d", DESCRIPTOR_COLUMNS, "descriptor")
    assert table.loc["triplet_cnn", "CMC@1"] == pytest.approx(0.4)
    assert table.attrs["seeds"] == {("triplet_cnn", "CMC@1"): (pytest.approx(0.2), 3)}
    from shapebench.reports.report import table_markdown

    md = table_markdown(table, DESCRIPTOR_COLUMNS)
    assert "| triplet_cnn | **40.0** ± 20.0 (3 seeds) |" in md and "| hks | 30.0 |" in md


def test_curve_intervals_are_the_pair_bootstrap_at_stored_points(run_dir):
    from shapebench.reports.stats import bootstrap_ci

    pairs = pd.read_parquet(run_dir / "pairs.parquet").assign(run="")
    bands = figures_mod.curve_intervals(pairs, "cmc", None)
    assert set(bands["x"]) == {1.0, 10.0, 50.0}
    row = bands[(bands["series"] == "hks") & (bands["x"] == 10.0)].iloc[0]
    values = pairs[(pairs["descriptor"] == "hks") & (pairs["matcher"] == "-")
                   & (pairs["metric"] == "cmc@10")]["value"].to_numpy()
    assert (row["low"], row["high"]) == bootstrap_ci(values)
    assert row["low"] <= row["mean"] <= row["high"]
    err = figures_mod.curve_intervals(pairs, "geodesic_error", "sqrt_area")
    assert set(err["x"]) == {0.25} and len(err) == 5  # 2 descriptors x 2 matchers + rf
    assert figures_mod.curve_intervals(pairs, "roc", None).empty


# -- several runs ------------------------------------------------------------------------------
def test_one_colour_per_descriptor_and_one_line_style_per_run():
    names = [f"{run}: {d}{p} + {m}" for run, p in (("a", "[k=30]"), ("b", "[k=60]"))
             for d in ("wks", "hks") for m in ("nn", "spectral")] + ["a: rf", "b: rf"]
    palette = figures_mod.Palette(names, baselines={"rf"}, runs=["a", "b"])
    colours = {figures_mod._base(n): set() for n in names}
    for n in names:
        colours[figures_mod._base(n)].add(palette.colour(n))
    assert all(len(c) == 1 for c in colours.values())  # across runs, params and matchers
    assert len({next(iter(c)) for c in colours.values()}) == 3
    assert palette.style("a: wks[k=30] + nn")["linestyle"] == "-"
    assert palette.style("b: wks[k=60] + nn")["linestyle"] == "--"
    assert palette.style("b: rf")["linestyle"] == "--" and palette.style("b: rf")["linewidth"] < 1.8
    assert palette.style("a: wks[k=30] + nn").get("marker") is None
    assert palette.style("b: hks[k=60] + spectral")["marker"] == "o"
    assert palette.marker_legend() == "none: nn, ●: spectral"
    # every style a distinct (colour, line style, marker) triple: no series hides another
    keys = {(palette.colour(n), str(palette.style(n)["linestyle"]), palette.style(n).get("marker"))
            for n in names}
    assert len(keys) == len(names)


def test_differing_parameters_name_the_series():
    from shapebench.reports.report import differing_params

    specs = {"a": {"name": "fpfh", "params": {"radius": 0.1, "bins": 11}},
             "b": {"name": "fpfh", "params": {"radius": 0.2, "bins": 11}}}
    assert differing_params(specs) == {"a": "[radius=0.1]", "b": "[radius=0.2]"}
    same = {"a": {"name": "hks", "params": {}}, "b": {"name": "hks", "params": {}}}
    assert differing_params(same) == {"a": "", "b": ""}
    missing = {"a": {"name": "hks", "params": {}}, "b": {"name": "hks", "params": {"k": 50}}}
    assert differing_params(missing) == {"a": "[k=default]", "b": "[k=50]"}


def test_leaderboard_takes_the_best_run_per_series_and_metric():
    from shapebench.reports.report import leaderboard

    table = pd.DataFrame({"CMC@1": [0.2, 0.3, 0.1], "EER": [0.1, 0.3, 0.2]},
                         index=["a: wks[k=30]", "b: wks[k=60]", "a: hks"])
    board = leaderboard({"faust": table}, DESCRIPTOR_COLUMNS).set_index("series")
    assert board.loc["wks", "CMC@1"] == "30.0 (b: wks[k=60])"
    assert board.loc["wks", "EER"] == "0.100 (a: wks[k=30])"  # lower is better
    assert board.loc["hks", "CMC@1"] == "10.0 (a: hks)"
    assert list(board["dataset"]) == ["faust", "faust"]


# -- the end of a run, captions, progress ----------------------------------------------------------
def test_end_of_run_summary_prints_both_tables_without_nan(run_dir, tmp_path, capsys):
    copy = tmp_path / "again"
    shutil.copytree(run_dir, copy, ignore=shutil.ignore_patterns("report"))
    config = tmp_path / "tiny.toml"
    config.write_text(CONFIG)
    assert main(["run", "--config", str(config), "--out", str(copy), "--quiet", "--no-report"]) == 0
    out = capsys.readouterr().out
    assert "synthetic: descriptors" in out and "synthetic: correspondences" in out
    assert "NaN" not in out and "nan" not in out
    descriptors = out[out.index("synthetic: descriptors"):out.index("synthetic: correspondences")]
    assert "hks" in descriptors and "rf" not in descriptors and "CMC@1 (%) ↑" in descriptors
    correspondences = out[out.index("synthetic: correspondences"):]
    assert "hks + spectral" in correspondences and "rf" in correspondences
    scores = load_run(run_dir).scores
    cmc = scores[(scores["descriptor"] == "hks") & (scores["matcher"] == "-")
                 & (scores["metric"] == "cmc@1")]["value"].item()
    hks_line = next(ln for ln in descriptors.splitlines() if ln.startswith("hks "))
    assert hks_line.split()[1] == f"{100 * cmc:.1f}"


def test_captions_name_only_the_matchers_that_ran(report_dir):
    html = (report_dir / "report.html").read_text()
    assert "zoomout" not in html.lower()
    assert "Markers: matcher (none: nn, ●: spectral)" in html


# -- the interactive 3D view -----------------------------------------------------------------------
def _chromium(page: Path, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install chromium chromium-driver)")
    return subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                           "--no-first-run", "--disable-background-networking",
                           "--disable-component-update", "--disable-sync",
                           f"--user-data-dir={tmp_path / 'profile'}", "--enable-logging=stderr", "--v=0",
                           "--virtual-time-budget=8000", *extra, page.resolve().as_uri()],
                          capture_output=True, text=True, timeout=180, check=False)


def test_3d_viewer_data_holds_every_mesh_figure(run_dir, report_dir):
    html = (report_dir / "report.html").read_text()
    data = json.loads(re.search(r'<script type="application/json" id="sb-viewer-data">(.*?)</script>',
                                html, flags=re.S).group(1))
    scenes = data["views"]["synthetic"]
    n_matches = len(list((report_dir / "figures" / "matches").glob("*.png")))
    assert sum(s["title"].startswith("matches: ") for s in scenes) == n_matches
    assert sum(s["title"].startswith("similarity: ") for s in scenes) == 2  # hks, xyz
    for shape in data["shapes"].values():
        assert shape["n_faces"] <= 6000
    assert html.count('class="sb-viewer"') == 1


def test_3d_viewer_renders_in_headless_chromium_without_console_errors(report_dir, tmp_path):
    result = _chromium(report_dir / "report.html", tmp_path, "--dump-dom")
    assert result.returncode == 0, result.stderr[-2000:]
    console = [ln for ln in result.stderr.splitlines() if ":CONSOLE" in ln]
    assert not [ln for ln in console if "Uncaught" in ln or "Error" in ln], console
    canvas = re.search(r"<canvas[^>]*>", result.stdout).group(0)
    assert int(re.search(r'data-faces="(\d+)"', canvas).group(1)) > 1000
    assert int(re.search(r'data-painted="(\d+)"', canvas).group(1)) > 5000
    # and a screenshot of the viewer alone: the canvas shows shaded, coloured meshes
    html = (report_dir / "report.html").read_text()
    block = re.search(r'<figure class="sb-viewer".*?</figure>', html, flags=re.S).group(0)
    tail = html[html.index("<style>\n.sb-viewer"):html.rindex("</script>") + len("</script>")]
    page = tmp_path / "viewer.html"
    page.write_text(f"<!DOCTYPE html><html><body style='margin:0'>{block}{tail}</body></html>")
    shot = tmp_path / "viewer.png"
    _chromium(page, tmp_path, f"--screenshot={shot}", "--window-size=900,600")
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    canvas_area = pixels[60:480, 20:880]
    background = np.array([251, 251, 252], dtype=float)
    painted = np.abs(canvas_area - background).sum(axis=2) > 30
    assert painted.mean() > 0.03, "the viewer's canvas is blank"
    assert len(np.unique(canvas_area[painted].astype(int) // 16, axis=0)) > 20  # shaded, not flat


def test_a_console_error_would_be_caught(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text("<html><body><script>undefinedFunction();</script></body></html>")
    result = _chromium(page, tmp_path, "--dump-dom")
    assert any("Uncaught ReferenceError" in ln for ln in result.stderr.splitlines())


def test_decimation_keeps_the_shape_and_bounds_the_faces():
    from shapebench.geometry.primitives import icosphere
    from shapebench.reports.viewer import decimate

    mesh = icosphere(5)  # 20480 faces
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    dv, df, index = decimate(v, f, 2000)
    assert 500 < len(df) <= 2000 and len(index) == len(v) and index.max() == len(dv) - 1
    radius = np.linalg.norm(dv, axis=1)
    assert np.all(radius > 0.9) and np.all(radius <= 1.0 + 1e-9)  # still the unit sphere
    assert len(np.unique(np.sort(df, axis=1), axis=0)) == len(df)  # no duplicate faces
    same = decimate(v[:12], np.asarray(icosphere(0).faces), 2000)
    assert same[1].shape == (20, 3)


# -- matches of the best, median and worst pair ------------------------------------------------
def test_every_matcher_shows_its_best_median_and_worst_pair(run_dir, tmp_path, monkeypatch):
    """Each matcher and method cell stores its best, median and worst pair by mean geodesic
    error (in its checksummed files), and the report draws all three, each row labelled with
    the pair, its rank and its error as ordered in pairs.parquet."""
    pairs = pd.read_parquet(run_dir / "pairs.parquet")
    errors = pairs[pairs["metric"] == "mean_error/geodesic_diameter"]
    texts: dict[str, list[str]] = {}
    real = figures_mod._save

    def save(fig, out_dir, stem, svg=True):
        texts[stem] = [t.get_text() for ax in fig.axes for t in ax.texts
                       if (t.get_gid() or "").startswith("pair-title-")]
        return real(fig, out_dir, stem, svg)

    monkeypatch.setattr(figures_mod, "_save", save)
    write_report([run_dir], tmp_path / "out")
    cells = load_run(run_dir).scores.query("matcher != '-'").drop_duplicates("cell_id")
    assert len(cells) == 5  # hks, xyz x nn, spectral; rf
    for _, cell in cells.iterrows():
        ranked = errors[errors["cell_id"] == cell["cell_id"]].sort_values("value", kind="stable")
        n = len(ranked)
        assert n >= 3
        expected = {"best": ranked.iloc[0], "median": ranked.iloc[(n - 1) // 2], "worst": ranked.iloc[-1]}
        assert len({(r.source, r.target) for r in expected.values()}) == 3
        info = json.loads((run_dir / "cells" / cell["cell_id"] / "cell.json").read_text())
        assert "matches.npz" in info["files"]  # checksummed like the cell's other files
        items = figures_mod.match_pairs(load_artifact(run_dir, cell["cell_id"], "matches"))
        assert [i["role"] for i in items] == ["best", "median", "worst"]
        name = cell["descriptor"] if cell["matcher"] == "rf" else f"{cell['descriptor']}_{cell['matcher']}"
        stem = "matches_synthetic_" + ("rf" if cell["matcher"] == "rf" else name)
        assert len(texts[stem]) == 3, stem
        for item, text, (role, row) in zip(items, texts[stem], expected.items(), strict=True):
            assert (item["source_name"], item["target_name"]) == (row["source"], row["target"])
            assert item["mean_error"] == pytest.approx(row["value"])
            rank = list(ranked.index).index(row.name) + 1
            assert text.startswith(f"{role} pair (rank {rank} of {n} by mean error)\n"
                                   f"{row['source']} → {row['target']}, mean error {row['value']:.3f}")
            assert len(item["source_idx"]) == len(item["target_idx"]) == len(item["errors"]) > 0


def _pngs(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*.png"))}


@pytest.mark.skipif(not render.can_fork(), reason="figure processes are forked")
def test_figure_workers_draw_the_same_files_as_this_process(run_dir, tmp_path, monkeypatch):
    """Two figure-drawing processes (reports/render.py) write the same PNGs byte for byte."""
    monkeypatch.setenv(render.WORKERS_ENV, "0")
    serial = write_report([run_dir], tmp_path / "serial")
    monkeypatch.setenv(render.WORKERS_ENV, "2")
    pooled = write_report([run_dir], tmp_path / "pooled")
    a, b = _pngs(serial.parent), _pngs(pooled.parent)
    assert len(a) >= 8 and a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    stamp = re.compile(r"on \d{4}-\d\d-\d\dT[\d:]+\+00:00")
    assert stamp.sub("", serial.read_text()) == stamp.sub("", pooled.read_text())
    assert render._pool is None  # the pool is closed afterwards


def test_the_papers_block_belongs_under_the_papers_datasets_only():
    """FAUST_a and SCAPE_a (anisotropic remeshings) are not the paper's FAUST and SCAPE:
    no block of the paper's figures under them, by loader name or by label."""
    from shapebench.reports.paper import paper_key

    assert paper_key("F", "faust_r") == "FAUST" and paper_key("FAUST_r") == "FAUST"
    assert paper_key("FAUST_a", "faust_a") is None and paper_key("FAUST_a") is None
    assert paper_key("SCAPE_a", "scape_a") is None and paper_key("scape_a") is None
    assert paper_key("SMAL_r", "smal_r") is None
    assert paper_key("tosca_isometric") == "TOSCA"
