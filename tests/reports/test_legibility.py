"""Every figure reads at page width (issue 28 items 1-3).

Each figure kind is drawn from small synthetic inputs; its texts are read back: none shows
raw mathtext (``$``, ``\\mathdefault``), and every text is at least 9 px high in the page
(font size x dpi / 72 x the scale the page shows the PNG at, from the saved PNG's width and
the page's content width). Curve panels hold at most 8 lines; importing the report changes
none of matplotlib's settings.
"""

from __future__ import annotations

import subprocess
import sys

import matplotlib.text
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from shapebench.reports import figures as figures_mod
from shapebench.reports.figures import DPI, PAGE_WIDTH_PX, Palette, series_name

DESCRIPTORS = ("hks", "wks", "osd", "tcnn-paper", "tcnn-improved")
MATCHERS = ("nn", "spectral", "fmap+zoomout", "nn+zoomout")
METHODS = ("rf", "cn")


@pytest.fixture
def saved(monkeypatch):
    """``[(figure, png path)]`` of every figure saved while the test runs."""
    kept = []
    real = figures_mod._save

    def save(fig, out_dir, stem, svg=True):
        path = real(fig, out_dir, stem, svg)
        kept.append((fig, path))
        return path

    monkeypatch.setattr(figures_mod, "_save", save)
    return kept


def _quick_like_curves(runs=("",)) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Curves and per-pair rows shaped like the quick matrix's: 5 descriptors x 4 matchers
    + 2 methods in match cells (22 series), 5 descriptors in descriptor cells."""
    rng = np.random.default_rng(0)
    curves, pairs = [], []
    series = [(d, "-") for d in DESCRIPTORS] + [(d, m) for d in DESCRIPTORS for m in MATCHERS] + [
        ("-", m) for m in METHODS]
    for run in runs:
        for d, m in series:
            base = {"dataset": "synthetic", "descriptor": d, "matcher": m, "run": run}
            if m == "-":
                curves += [{**base, "curve": "cmc", "x": k, "y": min(1, k / 60), "normalization": None}
                           for k in range(1, 101)]
                curves += [{**base, "curve": "roc", "x": x, "y": x ** 0.3, "normalization": None}
                           for x in (0.0, 1e-4, 1e-3, 1e-2, 0.1, 1.0)]
                pairs += [{**base, "source": f"s{i}", "target": f"t{i}", "metric": f"cmc@{k}",
                           "value": float(rng.uniform())} for i in range(4) for k in (1, 10, 50)]
            else:
                for norm in ("geodesic_diameter", "sqrt_area"):
                    curves += [{**base, "curve": c, "x": x, "y": min(1, 4 * x),
                                "normalization": norm}
                               for c in ("geodesic_error", "geodesic_error_sym")
                               for x in np.linspace(0, 0.3, 31)]
                    pairs += [{**base, "source": f"s{i}", "target": f"t{i}",
                               "metric": f"correct@0.25/{norm}", "value": float(rng.uniform())}
                              for i in range(4)]
    return pd.DataFrame(curves), pd.DataFrame(pairs)


def _mesh_arts(stretch=(0.4, 1.0, 0.25)):
    from shapebench.geometry.primitives import icosphere

    mesh = icosphere(3)
    v = np.asarray(mesh.vertices) * np.array(stretch) / 2
    f = np.asarray(mesh.faces)
    ref = int(np.argmax(v[:, 2]))
    dist = np.linalg.norm(v - v[ref], axis=1).astype(np.float32)
    sim = {"reference": np.int64(ref), "target_reference": np.int64(ref), "source_vertices": v,
           "source_faces": f, "source_distances": dist, "target_vertices": v * 1.05,
           "target_faces": f, "target_distances": 2 * dist, "source_name": "tr_reg_080",
           "target_name": "tr_reg_081"}
    for k in (2, 3, 4):
        sim.update({f"target{k}_vertices": v, f"target{k}_faces": f, f"target{k}_distances": dist,
                    f"target{k}_reference": np.int64(ref), f"target{k}_name": f"tr_reg_08{k}"})
    idx = np.arange(0, len(v), 5)
    match = {"source_vertices": v, "source_faces": f, "target_vertices": v, "target_faces": f,
             "source_idx": idx, "target_idx": idx, "errors": np.linspace(0, 0.4, len(idx)),
             "source_name": "tr_reg_080", "target_name": "tr_reg_081"}
    return sim, match


def _every_figure_kind(tmp_path) -> None:
    from shapebench.reports.figures import (
        convergence_figure,
        curve_figure,
        matches_figure,
        similarity_figure,
        timings_figure,
    )

    curves, pairs = _quick_like_curves()
    palette = Palette(sorted({series_name(r) for _, r in curves.iterrows()}), baselines=set(METHODS))
    for curve, norm in (("cmc", None), ("roc", None), ("geodesic_error", "geodesic_diameter"),
                        ("geodesic_error", "sqrt_area"), ("geodesic_error_sym", "geodesic_diameter")):
        assert curve_figure(curves, curve, tmp_path, palette, normalization=norm, pairs=pairs)
    sim, match = _mesh_arts()
    assert similarity_figure([(d, sim) for d in DESCRIPTORS], "synthetic", tmp_path, palette=palette)
    wide, _ = _mesh_arts((1.0, 0.4, 0.25))  # a quadruped's proportions: wide views
    assert similarity_figure([(d, wide) for d in DESCRIPTORS[:2]], "synthetic", tmp_path,
                             stem="similarity_wide", palette=palette)
    assert matches_figure(match, "hks + nn on synthetic", tmp_path, "m", dataset="synthetic")
    # as the triplet CNN records it: a loss, the learning rate and four validation metrics
    history = [{"step": s, "loss": 1 / s, "val_loss": 1.2 / s, "lr": 0.01 / s, "val_accuracy": 0.1 * s,
                "val_top1": 0.01 * s, "val_top10": 0.02 * s, "val_top50": 0.05 * s} for s in range(1, 9)]
    assert convergence_figure([(f"{d} (synthetic)", {"history": history}) for d in DESCRIPTORS[3:]],
                              tmp_path)
    timings = pd.DataFrame([{"dataset": "synthetic", "descriptor": d, "matcher": m, "run": "",
                             "stage": stage, "seconds": 1.0, "device": "cpu-wall"}
                            for d in DESCRIPTORS for m in ("-",) + MATCHERS
                            for stage in ("descriptor_compute", "matching", "cell_total")])
    assert timings_figure(timings, tmp_path, palette)


def test_every_figure_reads_back_no_raw_mathtext_and_text_at_least_9px(tmp_path, saved):
    _every_figure_kind(tmp_path)
    assert len(saved) == 10  # 5 curve figures, 2 similarity, matches, training, timings
    problems = []
    for fig, path in saved:
        with Image.open(path) as image:
            width = image.size[0]
        scale = min(1.0, PAGE_WIDTH_PX / width)
        fig.canvas.draw()
        for text in fig.findobj(matplotlib.text.Text):
            raw = text.get_text()
            if not raw or not text.get_visible():
                continue
            shown, ismath = text._preprocess_math(raw)
            if not ismath and ("$" in shown or "\\mathdefault" in shown):
                problems.append(f"{path.name}: raw mathtext {shown!r}")
            px = text.get_fontsize() * DPI / 72 * scale
            if px < 9:
                problems.append(f"{path.name}: {shown[:30]!r} is {px:.1f} px high "
                                f"({text.get_fontsize():g} pt, PNG {width} px wide)")
    assert not problems, "\n".join(problems[:20])


def test_curve_panels_hold_at_most_8_lines_with_one_colour_per_descriptor(tmp_path, saved):
    """The quick matrix's 22 correspondence series (and two runs of them): small multiples."""
    from shapebench.reports.figures import curve_figure

    for runs in (("",), ("a", "b")):
        saved.clear()
        curves, pairs = _quick_like_curves(runs)
        names = sorted({series_name(r) for _, r in curves.iterrows()})
        palette = Palette(names, baselines=set(METHODS), runs=[r for r in runs if r])
        for curve, norm in (("cmc", None), ("roc", None), ("geodesic_error", "sqrt_area")):
            curve_figure(curves, curve, tmp_path, palette, normalization=norm, pairs=pairs)
        for fig, path in saved:
            panels = [ax for ax in fig.axes if ax.get_visible()]
            drawn: set[str] = set()
            colours: dict[str, set] = {}
            for ax in panels:
                lines = [ln for ln in ax.get_lines() if ln.get_label() != "chance"
                         and not ln.get_label().startswith("_")]  # not the CI caps
                assert len(lines) <= 8, (path.name, ax.get_title(), len(lines))
                for ln in lines:
                    drawn.add(ln.get_label() + ax.get_title())
                    colours.setdefault(ln.get_label().split(": ")[-1].split(" + ")[0], set()).add(
                        ln.get_color() if isinstance(ln.get_color(), str) else tuple(ln.get_color()))
            assert all(len(c) == 1 for c in colours.values()), colours
            if path.stem == "geodesic_error_sqrt_area":
                assert len(drawn) == 22 * len(runs)  # every series drawn once
                assert len(panels) >= 5  # one per matcher, methods together
                # the legend is drawn once, for the figure
                assert len(fig.legends) == 1 and not any(ax.get_legend() for ax in panels)


def test_confidence_bars_of_a_panel_do_not_overlap(tmp_path, saved):
    from shapebench.reports.figures import curve_figure

    curves, pairs = _quick_like_curves()
    palette = Palette(sorted({series_name(r) for _, r in curves.iterrows()}))
    curve_figure(curves, "geodesic_error", tmp_path, palette, normalization="sqrt_area", pairs=pairs)
    fig, _ = saved[0]
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        xs = [seg[0][0] for coll in ax.collections for seg in coll.get_segments()]
        assert xs, ax.get_title()
        assert len(set(np.round(xs, 9))) == len(xs), "two CI bars drawn at the same x"


def test_importing_the_report_changes_no_matplotlib_setting():
    code = (
        "import matplotlib\n"
        "before = {k: dict.__getitem__(matplotlib.rcParams, k) for k in matplotlib.rcParams}\n"
        "import shapebench.reports.report, shapebench.reports.figures, shapebench.reports.run_figures\n"
        "after = {k: dict.__getitem__(matplotlib.rcParams, k) for k in matplotlib.rcParams}\n"
        "changed = sorted(k for k in before if before[k] != after[k])\n"
        "assert not changed, changed\n"
        "import sys; assert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]


def test_similarity_maps_wrap_at_four_views_and_use_a_rank_scale(tmp_path, saved):
    from shapebench.reports.figures import similarity_figure
    from shapebench.reports.mesh_figures import similarity_ranks

    sim, _ = _mesh_arts()
    similarity_figure([("hks", sim), ("wks", sim)], "synthetic", tmp_path)
    fig, path = saved[0]
    meshes = [ax for ax in fig.axes if ax.collections and not ax.get_ylabel()]
    assert len(meshes) == 2 * 5 * 2  # 2 descriptors x 5 shapes x front, back
    rows: dict[float, int] = {}
    for ax in meshes:
        y = round(ax.get_position().y0, 6)
        rows[y] = rows.get(y, 0) + 1
    assert max(rows.values()) <= 4 and len(rows) == 2 * 3  # 5 shapes wrap onto 3 rows each
    bars = [ax for ax in fig.axes if ax.get_ylabel().startswith("rank of distance")]
    assert len(bars) == len(rows)  # one colourbar per row, with its unit
    # a heavy-tailed row of distances (as on real humans): the rank scale spreads the colours
    # evenly, where the former scale (0 to the 20th percentile) painted 80% one saturated red
    rng = np.random.default_rng(1)
    items = [{"distances": rng.exponential(size=4000) ** 3} for _ in range(3)]
    ranks = np.concatenate(similarity_ranks(items))
    deciles = np.histogram(ranks, bins=10, range=(0, 1))[0] / ranks.size
    assert np.all(np.abs(deciles - 0.1) < 0.01)
    pooled = np.concatenate([i["distances"] for i in items])
    assert np.mean(pooled >= np.percentile(pooled, 20)) > 0.79  # what the old scale saturated
