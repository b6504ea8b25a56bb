"""Figures from results: training histories of any shape, and the images they give."""

from __future__ import annotations

import math

import matplotlib.text
import numpy as np
import pandas as pd
import pytest
from PIL import Image

from shapebench.reports.figures import (
    Palette,
    convergence_figure,
    curve_figure,
    history_curves,
    series_name,
    similarity_targets,
)


def test_history_as_rows_like_the_triplet_cnn():
    rows = [{"step": 10 * i, "epoch": i // 3, "triplets_seen": 64 * i, "train_loss": 1.0 / i,
             "elapsed_s": 0.1 * i, "val_loss": 1.2 / i, "val_accuracy": 1 - 0.5 / i, "device": "cpu"}
            for i in range(1, 8)]
    rows[2]["val_loss"] = float("nan")
    curves = history_curves(rows)
    assert set(curves) == {"train_loss", "val_loss", "val_accuracy"}
    x, y, xlabel = curves["val_loss"]
    assert xlabel == "step"  # epoch repeats, step increases
    assert len(x) == 6 and 30 not in x and np.all(np.isfinite(y))
    assert np.allclose(curves["train_loss"][1], [1.0 / i for i in range(1, 8)])


def test_history_as_nested_dicts_and_bare_lists():
    nested = {"train": {"loss": [3.0, 2.0, 1.0]}, "val": {"loss": [3.5, 2.5, 2.0], "cmc@10": [0.1, 0.4]},
              "epoch": [1, 2, 3], "name": "x", "lr": 0.1}
    curves = history_curves(nested)
    assert set(curves) == {"train/loss", "val/loss", "val/cmc@10"}
    assert list(curves["train/loss"][0]) == [1, 2, 3]
    flat = history_curves({"loss": [1, 0.5, 0.25], "epoch": [1, 2, 3]})
    assert list(flat) == ["loss"] and flat["loss"][2] == "epoch"
    bare = history_curves([2.0, None, 1.0, math.inf, 0.5])
    assert list(bare["loss"][0]) == [1, 3, 5]
    for junk in (None, "text", {}, [], {"a": [1.0]}, [{"a": "b"}], 3.0):
        assert history_curves(junk) == {}


def test_convergence_figure(tmp_path):
    fits = [("osd (synthetic)", {"history": {"loss": [1.0, 0.6, 0.4], "val_loss": [1.1, 0.8, 0.7]}}),
            ("none", {"history": None})]
    path = convergence_figure(fits, tmp_path)
    with Image.open(path) as image:
        assert image.format == "PNG" and min(image.size) > 100
    assert (tmp_path / "convergence.svg").is_file()
    assert convergence_figure([("none", {"history": None}), ("bad", {"history": "x"})], tmp_path) is None


def test_curve_figure_one_panel_per_dataset(tmp_path, monkeypatch):
    rows = []
    for dataset in ("a", "b"):
        for descriptor in ("hks", "xyz"):
            for x in range(1, 11):
                rows.append({"dataset": dataset, "descriptor": descriptor, "matcher": "-", "curve": "cmc",
                             "x": x, "y": x / 10, "normalization": "", "run": ""})
    curves = pd.DataFrame(rows)
    palette = Palette([series_name(r) for _, r in curves.iterrows()], baselines={"xyz"})
    kept = _capture(monkeypatch)
    path = curve_figure(curves, "cmc", tmp_path, palette, normalization=None)
    assert path.name == "cmc.png" and path.is_file()
    axes = [ax for ax in kept[0].axes if ax.get_visible()]
    assert len(axes) == 2
    for ax in axes:
        styles = {line.get_label(): line.get_linestyle() for line in ax.get_lines()}
        assert styles == {"hks": "-", "xyz": "--"}
    assert curve_figure(curves, "roc", tmp_path, palette) is None


def test_similarity_targets_reads_every_pose():
    tri = np.array([[0, 1, 2]])
    art = {"source_name": np.array("a"), "source_vertices": np.eye(3), "source_faces": tri,
           "source_distances": np.zeros(3), "reference": np.int64(1),
           "target_name": np.array("b"), "target_vertices": np.eye(3), "target_faces": tri,
           "target_distances": np.ones(3), "target_reference": np.int64(2),
           "target2_name": np.array("c"), "target2_vertices": np.eye(3), "target2_faces": tri,
           "target2_distances": np.ones(3), "target2_reference": np.int64(0)}
    items = similarity_targets(art)
    assert [i["name"] for i in items] == ["a", "b", "c"]
    assert [i["point"] for i in items] == [1, 2, 0]


def test_timings_figure_cpu_and_gpu(tmp_path):
    from shapebench.reports.figures import timing_table, timings_figure

    rows = []
    for descriptor in ("hks", "triplet_cnn"):
        for stage, seconds in (("descriptor_compute", 0.5), ("metrics", 0.1), ("descriptor_compute", 0.25)):
            rows.append({"dataset": "d", "descriptor": descriptor, "matcher": "-", "stage": stage,
                         "seconds": seconds, "device": "cpu-wall", "run": ""})
    rows.append({"dataset": "d", "descriptor": "triplet_cnn", "matcher": "-", "stage": "descriptor_compute",
                 "seconds": 0.2, "device": "cuda:NVIDIA H100", "run": ""})
    timings = pd.DataFrame(rows)
    table = timing_table(timings).set_index(["series", "stage", "device"])["seconds"]
    assert table[("hks", "descriptor_compute", "cpu-wall")] == 0.75  # summed over the cell's pairs
    assert table[("triplet_cnn", "descriptor_compute", "cuda:NVIDIA H100")] == 0.2
    path = timings_figure(timings, tmp_path, Palette(["hks", "triplet_cnn"]))
    with Image.open(path) as image:
        assert image.format == "PNG" and min(image.size) > 100


HOSTILE_LABEL = r"$\notacommand{x}$"


def test_user_labels_are_plain_text_in_every_figure(tmp_path):
    """Probe 8: a descriptor label such as $\\notacommand{x}$ crashed the report (mathtext)."""
    from shapebench.reports.figures import timings_figure

    rows = [{"dataset": "d$1$", "descriptor": HOSTILE_LABEL, "matcher": "-", "curve": "cmc",
             "x": x, "y": x / 10, "normalization": "", "run": ""} for x in range(1, 11)]
    curves = pd.DataFrame(rows)
    palette = Palette([HOSTILE_LABEL])
    assert curve_figure(curves, "cmc", tmp_path, palette, normalization=None).is_file()
    timings = pd.DataFrame([{"dataset": "d", "descriptor": HOSTILE_LABEL, "matcher": "-",
                             "stage": "descriptor_compute", "seconds": 0.5,
                             "device": "cpu-wall", "run": ""}])
    assert timings_figure(timings, tmp_path, palette).is_file()  # the label is a tick label
    fits = [(HOSTILE_LABEL, {"history": {"loss": [1.0, 0.6, 0.4], "val_loss": [1.1, 0.8, 0.7]}})]
    assert convergence_figure(fits, tmp_path).is_file()


def test_plain_text_makes_user_text_literal_once_and_leaves_axis_numbers_to_mathtext():
    from shapebench.reports.figures import new_figure, plain_text

    fig = new_figure()
    ax = fig.subplots()
    ax.set_title(HOSTILE_LABEL)
    ax.plot([1e-3, 1], [0, 1], label="$x^2$ costs \\$5")
    ax.set_xscale("log")
    ax.set_yticks([0, 1], [HOSTILE_LABEL, "plain"])
    ax.legend()
    plain_text(fig)
    plain_text(fig)  # escaping is done once per text
    fig.canvas.draw()
    texts = [t for t in fig.findobj(matplotlib.text.Text) if t.get_visible() and t.get_text()]
    shown = {t._preprocess_math(t.get_text()) for t in texts}
    assert (HOSTILE_LABEL, False) in shown and ("$x^2$ costs \\$5", False) in shown
    assert sum(text == HOSTILE_LABEL for text, _ in shown) == 1  # title; tick label below
    assert HOSTILE_LABEL in [t._preprocess_math(t.get_text())[0] for t in ax.get_yticklabels()]
    # the log axis's own tick labels still render as math (10^-3), not as raw source
    xticks = [t._preprocess_math(t.get_text()) for t in ax.get_xticklabels() if t.get_text()]
    assert xticks and all(ismath for _, ismath in xticks)


# -- mesh figures -------------------------------------------------------------------------------
def _blob(stretch=(0.4, 1.0, 0.25)):
    from shapebench.geometry.primitives import icosphere

    mesh = icosphere(3)
    return np.asarray(mesh.vertices) * np.asarray(stretch) / 2, np.asarray(mesh.faces)


def _similarity_art(long_names: bool = False):
    v, f = _blob()
    name = "a_rather_long_shape_name_tr_reg_0{}" if long_names else "s{}"
    ref = int(np.argmax(v[:, 2]))  # on the front (+z), seen from azimuth 0
    dist = np.linalg.norm(v - v[ref], axis=1).astype(np.float32)
    art = {"reference": np.int64(ref), "target_reference": np.int64(ref), "source_vertices": v,
           "source_faces": f, "source_distances": dist, "target_vertices": v * 1.05,
           "target_faces": f, "target_distances": 2 * dist, "source_name": name.format(1),
           "target_name": name.format(2)}
    for k in (2, 3):
        art.update({f"target{k}_vertices": v, f"target{k}_faces": f, f"target{k}_distances": dist,
                    f"target{k}_reference": np.int64(ref), f"target{k}_name": name.format(k + 1)})
    return art


def _capture(monkeypatch):
    """Keep the figure a figure function saves (it is closed otherwise)."""
    from shapebench.reports import figures as figures_mod

    kept = []
    real = figures_mod._save

    def save(fig, out_dir, stem, svg=True):
        fig.canvas.draw()
        kept.append(fig)
        return real(fig, out_dir, stem, svg)

    monkeypatch.setattr(figures_mod, "_save", save)
    return kept


def test_similarity_scale_is_a_low_percentile_of_the_row():
    from shapebench.reports.figures import similarity_scale

    items = [{"distances": np.arange(100.0)}, {"distances": np.arange(100.0, 200.0)}]
    assert similarity_scale(items, 20.0) == np.percentile(np.arange(200.0), 20.0)
    assert similarity_scale([{"distances": np.zeros(5)}]) == 1.0


def test_similarity_titles_never_overlap_and_the_scale_is_stated(tmp_path, monkeypatch):
    from shapebench.reports.figures import similarity_figure

    kept = _capture(monkeypatch)
    art = _similarity_art(long_names=True)
    similarity_figure([("hks", art), ("wks", art)], "synthetic", tmp_path)
    fig = kept[0]
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    titles = [t for t in fig.texts if (t.get_gid() or "").startswith("shape-title")]
    assert len(titles) == 4  # one per shape, not per view
    boxes = [t.get_window_extent(renderer) for t in titles]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (titles[boxes.index(a)].get_text(), titles[boxes.index(b)].get_text())
    bars = [ax for ax in fig.axes if ax.get_ylabel().startswith("rank of distance (%)")]
    assert len(bars) == 4  # one per row: 2 descriptors x 2 rows of 2 shapes (4 views)
    pooled = np.concatenate([i["distances"] for i in similarity_targets(art)])
    expected = [f"{q}% ({v:.2g})" for q, v in zip((0, 25, 50, 75, 100),
                                                  np.quantile(pooled, [0, .25, .5, .75, 1]), strict=True)]
    assert [t.get_text() for t in bars[0].get_yticklabels()] == expected
    assert "$" not in "".join(t.get_text() for t in fig.texts)


def test_reference_marker_sits_on_the_vertex_and_only_where_visible(tmp_path, monkeypatch):
    from shapebench.reports.figures import similarity_figure
    from shapebench.reports.meshplot import choose_view, project

    kept = _capture(monkeypatch)
    art = _similarity_art()
    similarity_figure([("hks", art)], "synthetic", tmp_path)
    fig = kept[0]
    mesh_axes = [ax for ax in fig.axes if ax.collections and not ax.get_ylabel()]
    assert len(mesh_axes) == 8  # 4 shapes x 2 views
    up, azimuth = choose_view(art["source_vertices"], "synthetic")
    expected = project(art["source_vertices"], azimuth, 0.0, up)[int(art["reference"]), :2]
    markers = [[ln for ln in ax.lines if ln.get_marker() == "o"] for ax in mesh_axes]
    front, back = markers[0], markers[1]
    assert len(front) == 1 and len(back) == 0  # the point is on the front, hidden from behind
    assert np.allclose(np.ravel(front[0].get_xydata()), expected)
    assert front[0].get_markersize() <= 5


def test_matches_use_one_view_and_draw_hidden_endpoints_hollow(tmp_path, monkeypatch):
    from shapebench.reports import figures as figures_mod
    from shapebench.reports.meshplot import choose_view, visible_vertices

    kept = _capture(monkeypatch)
    views = []
    from shapebench.reports import mesh_figures

    real_draw = mesh_figures.draw_mesh

    def draw(*args, **kwargs):
        views.append((kwargs["azimuth"], kwargs["up"]))
        return real_draw(*args, **kwargs)

    monkeypatch.setattr(mesh_figures, "draw_mesh", draw)
    v, f = _blob()
    # the target lies rotated by 90 degrees: on its own it would be seen along another axis
    rot = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
    tgt = v @ rot.T
    assert choose_view(v, "synthetic")[1] != choose_view(tgt, "synthetic")[1]
    idx = np.arange(0, len(v), 7)
    art = {"source_vertices": v, "source_faces": f, "target_vertices": tgt, "target_faces": f,
           "source_idx": idx, "target_idx": idx, "errors": np.linspace(0, 0.3, len(idx))}
    figures_mod.matches_figure(art, "hks + spectral", tmp_path, "m", dataset="synthetic")
    assert len(views) == 2 and views[0] == views[1]  # same canonical view for both shapes
    up, azimuth = choose_view(v, "synthetic")
    hidden = int((~visible_vertices(v, f, idx, azimuth=azimuth, up=up)).sum()
                 + (~visible_vertices(tgt, f, idx, azimuth=azimuth, up=up)).sum())
    assert hidden > 0
    ax = kept[0].axes[0]
    hollow = [ln for ln in ax.lines if ln.get_marker() == "o" and ln.get_markerfacecolor() == "none"]
    filled = [ln for ln in ax.lines if ln.get_marker() == "o" and ln.get_markerfacecolor() != "none"]
    assert sum(len(ln.get_xdata()) for ln in hollow) == hidden
    assert sum(len(ln.get_xdata()) for ln in filled) == 2 * len(idx) - hidden
    # one line per match: solid between endpoints both in view, thin and dashed otherwise
    front = (visible_vertices(v, f, idx, azimuth=azimuth, up=up)
             & visible_vertices(tgt, f, idx, azimuth=azimuth, up=up))
    lines = {c.get_gid(): c for c in ax.collections if c.get_gid() in ("matches-front", "matches-hidden")}
    assert len(lines["matches-front"].get_segments()) == int(front.sum())
    assert len(lines["matches-hidden"].get_segments()) == int((~front).sum()) > 0
    assert lines["matches-front"].get_linestyle()[0][1] is None  # solid
    assert lines["matches-hidden"].get_linestyle()[0][1] is not None  # dashed
    assert lines["matches-hidden"].get_linewidth()[0] < lines["matches-front"].get_linewidth()[0]


def test_timings_count_a_fit_once_and_shared_work_once_per_shape():
    from shapebench.reports.figures import SHARED_SERIES, timing_table

    rows = []
    for matcher in ("nn", "spectral"):
        rows += [{"dataset": "d", "descriptor": "tcnn", "matcher": matcher, "stage": "descriptor_fit",
                  "seconds": 100.0, "device": "cpu-wall", "shape": None},
                 {"dataset": "d", "descriptor": "tcnn", "matcher": matcher, "stage": "matching",
                  "seconds": 2.0, "device": "cpu-wall", "shape": None}]
    # the first cell computed the spectrum of shapes A and B, a later cell re-reports A
    rows += [{"dataset": "d", "descriptor": "hks", "matcher": "-", "stage": "shared:spectrum",
              "seconds": s, "device": "cpu-wall", "shape": h} for h, s in (("A", 3.0), ("B", 4.0))]
    rows += [{"dataset": "d", "descriptor": "wks", "matcher": "-", "stage": "shared:spectrum",
              "seconds": 3.0, "device": "cpu-wall", "shape": "A"}]
    table = timing_table(pd.DataFrame(rows).assign(run="")).set_index(["series", "stage"])["seconds"]
    assert table[("tcnn", "descriptor_fit")] == 100.0  # not 200: one fit, two cells
    assert table[("tcnn + nn", "matching")] == 2.0
    assert table[(SHARED_SERIES, "spectrum")] == 7.0  # A once, B once
    assert ("hks", "shared:spectrum") not in table and ("hks", "spectrum") not in table


def test_the_two_error_curve_panels_have_distinct_titles(tmp_path, monkeypatch):
    kept = _capture(monkeypatch)
    rows = [{"dataset": "d", "descriptor": "hks", "matcher": "nn", "curve": "geodesic_error", "x": x,
             "y": x, "normalization": norm, "run": ""} for norm in ("geodesic_diameter", "sqrt_area")
            for x in (0.0, 0.1, 0.2)]
    curves = pd.DataFrame(rows)
    palette = Palette(["hks + nn"])
    for norm in ("geodesic_diameter", "sqrt_area"):
        curve_figure(curves, "geodesic_error", tmp_path, palette, normalization=norm)
    titles = [fig.axes[0].get_title() for fig in kept]
    assert len(set(titles)) == 2 and "geodesic diameter" in titles[0] and "√area" in titles[1]


def test_user_labels_are_plain_text_in_mesh_figures(tmp_path, monkeypatch):
    """Mesh figures label rows and pairs with user names too: all their texts are plain."""
    from shapebench.reports.figures import matches_figure, similarity_figure

    kept = _capture(monkeypatch)
    art = _similarity_art()
    art["source_name"] = HOSTILE_LABEL
    assert similarity_figure([(HOSTILE_LABEL, art)], "d$1$", tmp_path).is_file()
    v, f = _blob()
    idx = np.arange(0, len(v), 9)
    pair = {"source_vertices": v, "source_faces": f, "target_vertices": v, "target_faces": f,
            "source_idx": idx, "target_idx": idx, "errors": np.zeros(len(idx)),
            "source_name": HOSTILE_LABEL, "target_name": "$x^2$"}
    assert matches_figure(pair, HOSTILE_LABEL, tmp_path, "m", dataset="synthetic").is_file()
    for fig in kept:
        shown = [t._preprocess_math(t.get_text()) for t in fig.findobj(matplotlib.text.Text)]
        assert any(HOSTILE_LABEL in text for text, _ in shown)
        assert not any(ismath for _, ismath in shown)


def test_curves_of_two_runs_share_the_descriptor_colour_and_differ_in_style(tmp_path, monkeypatch):
    """In the drawn figure (not only the palette): one colour per descriptor across runs."""
    kept = _capture(monkeypatch)
    rows = [{"dataset": "d", "descriptor": d, "matcher": m, "curve": "geodesic_error", "x": x,
             "y": x * (1 + i), "normalization": "geodesic_diameter", "run": run}
            for i, (d, m) in enumerate((("hks", "nn"), ("hks", "spectral"), ("wks", "nn"), ("-", "rf")))
            for run in ("a", "b") for x in np.linspace(0, 0.3, 7)]
    names = [series_name(r) for r in rows]
    palette = Palette(names, baselines={"rf"}, runs=["a", "b"])
    curve_figure(pd.DataFrame(rows), "geodesic_error", tmp_path, palette)
    lines = {ln.get_label(): ln for ln in kept[0].axes[0].lines if not ln.get_label().startswith("_")}
    assert set(lines) == set(names)
    by_descriptor: dict[str, set] = {}
    for name, line in lines.items():
        by_descriptor.setdefault(name.split(": ")[1].split(" + ")[0], set()).add(line.get_color())
    assert all(len(c) == 1 for c in by_descriptor.values())  # hks: one colour in both runs, both matchers
    assert len({next(iter(c)) for c in by_descriptor.values()}) == 3
    assert lines["a: hks + nn"].get_linestyle() != lines["b: hks + nn"].get_linestyle()
    assert lines["a: hks + nn"].get_marker() != lines["a: hks + spectral"].get_marker()


def test_many_queries_draw_a_stride_and_count_them_all(tmp_path, monkeypatch):
    from shapebench.reports import figures as figures_mod

    kept = _capture(monkeypatch)
    v, f = _blob()
    idx = np.arange(500) % len(v)
    errors = np.where(np.arange(500) % 5 == 0, 0.5, 0.0)  # 100 bad, 400 good
    art = {"source_vertices": v, "source_faces": f, "target_vertices": v, "target_faces": f,
           "source_idx": idx, "target_idx": idx, "errors": errors, "source_name": "a", "target_name": "b"}
    figures_mod.matches_figure(art, "x", tmp_path, "m", dataset="synthetic")
    ax = kept[0].axes[0]
    drawn = sum(len(c.get_segments()) for c in ax.collections if (c.get_gid() or "").startswith("matches-"))
    assert drawn == len(range(0, 500, 4)) <= figures_mod.MAX_DRAWN_MATCHES
    title = next(t.get_text() for t in ax.texts if t.get_gid() == "pair-title-0")
    assert "400 of 500 good; 125 drawn" in title


def test_fits_table_says_how_long_each_fit_trained_and_why_it_stopped():
    from shapebench.reports.run_figures import fits_table

    info = {"seconds": 1800.0, "cpu_seconds": 1500.0,
            "history": [{"step": 0, "load_1m": 1.0}, {"step": 100, "load_1m": 3.0}],
            "metadata": {"steps": 4800, "stopped_by": "converged", "converged": True,
                         "final_change": 0.0031, "torch_threads": 1}}
    old = {"seconds": 60.0, "cpu_seconds": 50.0, "history": [], "metadata": {"steps": 10,
                                                                             "stopped_by": "steps"}}
    table = fits_table([("dn seed 0", info), ("tcnn", old)]).set_index("fit")
    row = table.loc["dn seed 0"]
    assert row["steps"] == 4800 and row["stopped by"] == "converged"
    assert row["converged"] == "yes" and row["last-window change (%)"] == "0.31"
    assert row["wall min"] == "30.0" and row["CPU min"] == "25.0"
    assert row["load (mean, max)"] == "2.0, 3.0" and row["threads"] == 1
    assert table.loc["tcnn", "converged"] == "-"  # no convergence rule: neither yes nor no


def test_timings_of_a_seeds_axis_sum_each_fit_and_keep_totals_off_the_stack(tmp_path, monkeypatch):
    """Three seeds are three fits (summed, each once however many cells reuse it), each
    seed's descriptors of a shape are their own work, and the shards' wall clock (which
    holds the matching) is a tick, not a segment stacked on the matching."""
    from matplotlib.patches import Rectangle

    from shapebench.reports.figures import SHARED_SERIES, timing_table, timings_figure

    rows = []
    for seed, fit_seconds in ((0, 100.0), (1, 300.0), (2, 200.0)):
        for matcher in ("zo", "zo-desc"):
            base = {"dataset": "d", "descriptor": "dn", "matcher": matcher, "seed": seed,
                    "device": "cpu-wall", "run": "", "shape": None}
            rows += [{**base, "stage": "descriptor_fit", "seconds": fit_seconds},
                     {**base, "stage": "matching", "seconds": 10.0},
                     {**base, "stage": "map_shard_total", "seconds": 12.0}]
            rows += [{**base, "stage": "shared:descriptor", "seconds": 1.0 + seed, "shape": h}
                     for h in ("A", "B")]  # the second matcher re-reports the same work
    timings = pd.DataFrame(rows)
    table = timing_table(timings).set_index(["series", "stage"])["seconds"]
    assert table[("dn", "descriptor_fit")] == 600.0  # 100 + 300 + 200, not the largest
    assert table[(SHARED_SERIES, "descriptor")] == 2 * (1.0 + 2.0 + 3.0)  # per shape and seed
    assert table[("dn + zo", "map_shard_total")] == 36.0
    kept = _capture(monkeypatch)
    timings_figure(timings, tmp_path, Palette(["dn"]))
    (ax,) = kept[0].axes
    labels = [t.get_text() for t in ax.get_yticklabels()]
    row = labels.index("dn + zo")
    widths = sum(p.get_width() for p in ax.patches if isinstance(p, Rectangle)
                 and abs(p.get_y() + p.get_height() / 2 - row) < 1e-9)
    assert widths == pytest.approx(30.0)  # the matching alone, not matching + shards


def test_a_seeds_axis_fits_are_named_by_seed_in_order_and_the_title_clears_the_panels(
        tmp_path, monkeypatch):
    """Three fits of one descriptor were three look-alike rows of panels, in the order of
    their ids' hashes, the figure's title drawn over the first panels' titles."""
    import json

    from shapebench.reports.figures import convergence_figure, load_fits

    for fit_id, seed in (("dn__c3", 2), ("dn__a1", 1), ("dn__b2", 0), ("dn__d4", 3),
                         ("dn__e5", 4), ("dn__f6", 5)):  # 12 rows of panels, as 2 x 3 seeds
        folder = tmp_path / "models" / fit_id
        folder.mkdir(parents=True)
        folder.joinpath("fit.json").write_text(json.dumps(
            {"descriptor": "dn", "dataset": "F", "seed": seed,
             "history": [{"step": 100 * i, "loss": 1.0 / i, "lr": 1e-3, "val_geo_error": 0.1 / i,
                          "val_top1": 0.3, "val_top10": 0.8, "val_top50": 0.9}
                         for i in range(1, 6)]}))
    fits = load_fits(tmp_path)
    assert [name for name, _ in fits] == [f"dn seed {i} (F)" for i in range(6)]
    kept = _capture(monkeypatch)
    convergence_figure(fits, tmp_path)
    fig = kept[0]
    renderer = fig.canvas.get_renderer()
    title = fig._suptitle.get_window_extent(renderer)
    top = max(ax.title.get_window_extent(renderer).y1 for ax in fig.axes if ax.get_visible())
    assert title.y0 >= top  # above every panel's title, not over it
