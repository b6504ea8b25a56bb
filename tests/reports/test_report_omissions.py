"""Nothing left out silently (issue 28 item 5): corrupt, unfinished and failed cells are listed
in the report's "Not included" section, an empty run says so, and no label can end the 3D
viewer's script. Also the page in Chromium at 1400 px: the figures are shown at the scale the
figure test assumes, with no console error."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from shapebench.cli import main
from shapebench.reports.report import write_report

CONFIG = """
name = "omissions"
seed = 0
max_queries = 60
[[datasets]]
name = "synthetic"
options = { preset = "tiny" }
n_pairs = 2
[[descriptors]]
name = "hks"
[[descriptors]]
name = "xyz"
[[matchers]]
name = "nn"
"""


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("omissions") / "run"
    config = out.parent / "run.toml"
    config.write_text(CONFIG)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SHAPEBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "shapebench-cache"))
        assert main(["run", "--config", str(config), "--out", str(out), "--quiet"]) == 0
    return out


def _section(md: str, title: str) -> str:
    part = md[md.index(f"## {title}"):]
    return part[:part.index("\n## ", 3)] if "\n## " in part[3:] else part


def _cells(run: Path) -> dict[str, dict]:
    return {p.name: json.loads((p / "cell.json").read_text()) for p in (run / "cells").iterdir()}


def test_a_complete_run_says_every_cell_is_in(run_dir):
    md = (run_dir / "report" / "report.md").read_text()
    assert "Every planned cell of the runs is in the tables above." in _section(md, "Not included")


def test_corrupt_unfinished_and_failed_cells_are_listed_with_why(run_dir, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(run_dir, run, ignore=shutil.ignore_patterns("report"))
    cells = _cells(run)
    by_series = {(c["descriptor"], c["matcher"]): cid for cid, c in cells.items()}
    corrupt, gone = by_series[("hks", "nn")], by_series[("xyz", "-")]
    with open(run / "cells" / corrupt / "scores.parquet", "ab") as f:
        f.write(b"garbage")
    shutil.rmtree(run / "cells" / gone)  # never finished
    meta = json.loads((run / "run.json").read_text())
    meta["finished"] = None
    meta["cells"].append("feedfacecafe")  # planned, failed: its error row is in errors.parquet
    meta["failed_cells"] = ["feedfacecafe"]
    (run / "run.json").write_text(json.dumps(meta))
    (run / "cells" / "feedfacecafe").mkdir()
    errors = pd.DataFrame([{"cell_id": "feedfacecafe", "seed": 0, "dataset": "synthetic",
                            "descriptor": "wks", "matcher": "nn", "stage": "descriptor",
                            "error_type": "RuntimeError", "message": "out of memory",
                            "traceback": ""}])
    info = {"cell_id": "feedfacecafe", "dataset": "synthetic", "descriptor": "wks", "matcher": "nn",
            "status": "error"}
    from shapebench.run.results import write_cell

    shutil.rmtree(run / "cells" / "feedfacecafe")
    write_cell(run, "feedfacecafe", info, {"errors": errors})
    write_report([run], tmp_path / "out")
    md = (tmp_path / "out" / "report.md").read_text()
    section = _section(md, "Not included")
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    table = {ln.split("|")[2].strip(): ln for ln in rows}  # series -> row
    assert set(table) == {"hks + nn", "?", "wks + nn"}, section
    assert "| corrupt |" in table["hks + nn"] and "scores.parquet" in table["hks + nn"]
    assert "| unfinished |" in table["?"] and gone in table["?"] and "not finished" in table["?"]
    assert "| failed |" in table["wks + nn"] and "RuntimeError: out of memory" in table["wks + nn"]
    assert "3 planned cell(s)" in section and "1 corrupt" in section
    html = (tmp_path / "out" / "report.html").read_text()
    assert 'id="omitted"' in html and 'href="#omitted"' in html


def test_an_empty_run_says_so_in_one_sentence(tmp_path):
    run = tmp_path / "empty"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"config": {"name": "e"}, "cells": ["a1", "b2"],
                                              "finished": None, "started": "2026-01-01T00:00:00"}))
    write_report([run], tmp_path / "out")
    md = (tmp_path / "out" / "report.md").read_text()
    summary = _section(md, "Summary")
    assert "No results: no cell of this run finished (2 planned)" in summary
    assert "None" not in _section(md, "Runs: configuration and machine")  # "wall s –", not None
    assert _section(md, "Not included").count("| unfinished |") == 2


HOSTILE = ("<!--<script>", "</script>", "]]>")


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


@pytest.fixture(scope="module")
def hostile_report(run_dir, tmp_path_factory) -> Path:
    """The run with its descriptors relabelled ``<!--<script>``, ``</script>``, ``]]>``."""
    base = tmp_path_factory.mktemp("hostile")
    run = base / "run"
    shutil.copytree(run_dir, run, ignore=shutil.ignore_patterns("report"))
    names = dict(zip(("hks", "xyz"), HOSTILE[:2], strict=True))
    for name in ("scores", "curves", "pairs", "timings", "errors"):
        frame = pd.read_parquet(run / f"{name}.parquet")
        if "descriptor" in frame and len(frame):
            frame["descriptor"] = frame["descriptor"].map(lambda d: names.get(d, d))
            frame["dataset"] = HOSTILE[2]
        frame.to_parquet(run / f"{name}.parquet", index=False)
    return write_report([run], base / "out")


def test_no_label_ends_the_viewers_script(hostile_report):
    html = hostile_report.read_text()
    match = re.search(r'<script type="application/json" id="sb-viewer-data">(.*?)</script>', html,
                      flags=re.S)
    payload = match.group(1)
    assert "<" not in payload and ">" not in payload
    data = json.loads(payload)
    scenes = [s for view in data["views"].values() for s in view]
    titles = " ".join(s["title"] for s in scenes)
    assert len(scenes) >= 3 and all(label in titles for label in HOSTILE[:2])
    # the page's other texts are escaped
    assert "<!--<script>" not in html.replace(payload, "")


def test_the_hostile_viewer_renders_in_chromium_without_console_errors(hostile_report, tmp_path):
    result = _chromium(hostile_report, tmp_path, "--dump-dom")
    assert result.returncode == 0, result.stderr[-2000:]
    console = [ln for ln in result.stderr.splitlines() if ":CONSOLE" in ln]
    assert not [ln for ln in console if "Uncaught" in ln or "Error" in ln], console
    canvas = re.search(r"<canvas[^>]*>", result.stdout).group(0)
    assert int(re.search(r'data-faces="(\d+)"', canvas).group(1)) > 0
    assert int(re.search(r'data-painted="(\d+)"', canvas).group(1)) > 0


def test_at_1400_px_every_figure_is_shown_at_the_scale_the_figure_test_assumes(run_dir, tmp_path):
    """The figure test (test_legibility) computes text heights from a PNG's width and
    PAGE_WIDTH_PX; here Chromium lays out the real page at 1400 px and reports each image's
    shown width: no figure is shown smaller than that, and the page logs no console error."""
    from shapebench.reports.figures import PAGE_WIDTH_PX

    html = (run_dir / "report" / "report.html").read_text()
    probe = ("<script>window.addEventListener('load', function () {"
             "var sizes = Array.prototype.map.call(document.images, function (i) {"
             "return [i.naturalWidth, i.getBoundingClientRect().width]; });"
             "document.body.setAttribute('data-sizes', JSON.stringify(sizes)); });</script>")
    page = tmp_path / "probe.html"
    page.write_text(html.replace("</body>", probe + "</body>"))
    result = _chromium(page, tmp_path, "--dump-dom", "--window-size=1400,1000")
    assert result.returncode == 0, result.stderr[-2000:]
    console = [ln for ln in result.stderr.splitlines() if ":CONSOLE" in ln]
    assert not [ln for ln in console if "Uncaught" in ln or "Error" in ln], console
    sizes = json.loads(re.search(r'data-sizes="([^"]*)"', result.stdout).group(1).replace("&quot;", '"'))
    assert len(sizes) >= 6
    for natural, shown in sizes:
        assert shown >= min(natural, PAGE_WIDTH_PX) - 1, (natural, shown)
    # and a screenshot at that width: the page renders (not blank)
    shot = tmp_path / "page.png"
    _chromium(run_dir / "report" / "report.html", tmp_path, f"--screenshot={shot}",
              "--window-size=1400,2400")
    import numpy as np
    from PIL import Image

    with Image.open(shot) as image:
        assert image.size == (1400, 2400)
        assert len(np.unique(np.asarray(image.convert("L")))) > 20
