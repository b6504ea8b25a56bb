"""Figures from results: training histories of any shape, and the images they give."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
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


def test_curve_figure_one_panel_per_dataset(tmp_path):
    rows = []
    for dataset in ("a", "b"):
        for descriptor in ("hks", "xyz"):
            for x in range(1, 11):
                rows.append({"dataset": dataset, "descriptor": descriptor, "matcher": "-", "curve": "cmc",
                             "x": x, "y": x / 10, "normalization": "", "run": ""})
    curves = pd.DataFrame(rows)
    palette = Palette([series_name(r) for _, r in curves.iterrows()])
    import matplotlib.pyplot as plt

    calls = []
    original = plt.subplots

    def spy(*args, **kwargs):
        fig, axes = original(*args, **kwargs)
        calls.append(axes)
        return fig, axes

    plt.subplots, saved = spy, plt.subplots
    try:
        path = curve_figure(curves, "cmc", tmp_path, palette, normalization=None)
    finally:
        plt.subplots = saved
    assert path.name == "cmc.png" and path.is_file()
    axes = calls[0][0]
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


def test_plain_text_turns_mathtext_off():
    import matplotlib.pyplot as plt

    from shapebench.reports.figures import plain_text

    fig, ax = plt.subplots()
    ax.set_title(HOSTILE_LABEL)
    ax.plot([0, 1], label="$x^2$")
    ax.legend()
    plain_text(fig)
    texts = fig.findobj(lambda a: hasattr(a, "get_parse_math"))
    assert texts and not any(t.get_parse_math() for t in texts)
    plt.close(fig)
