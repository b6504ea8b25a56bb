"""The report's figures of a run's process: training convergence and timings.

Drawn from ``models/*/fit.json`` and ``timings.parquet`` only (never recomputed); each
function writes a PNG and an SVG through :func:`shapebench.reports.figures._save`.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.ticker import MaxNLocator

from shapebench.reports import figures
from shapebench.reports.figures import Palette, new_figure, series_name

logger = logging.getLogger(__name__)


# -- training convergence (Fig. 4) -----------------------------------------------------------
X_KEYS = ("step", "iteration", "epoch", "triplets_seen")
NOT_CURVES = frozenset(X_KEYS) | {"elapsed_s", "time", "seconds", "lr_step", "load_1m"}


def _wall_s(info: Mapping, meta: Mapping, history: Sequence) -> float:
    """Wall seconds of a whole training, across resumes: the fit's own record, else its
    last validation row's clock, else the last run's seconds."""
    if meta.get("train_wall_s"):
        return float(meta["train_wall_s"])
    last = history[-1] if history and isinstance(history[-1], Mapping) else {}
    return float(last.get("elapsed_s") or info.get("seconds", 0))


def _cpu_text(info: Mapping, meta: Mapping) -> str:
    """CPU minutes of the whole training; a resumed fit that recorded only its last run's
    says so."""
    if meta.get("train_cpu_s"):
        return f"{float(meta['train_cpu_s']) / 60:.1f}"
    text = f"{float(info.get('cpu_seconds', 0)) / 60:.1f}"
    return text + " (last run only)" if meta.get("resumed_from_step") else text


def fits_table(fits: Sequence[tuple[str, Mapping]]) -> pd.DataFrame:
    """One row per fit (``models/*/fit.json``): how long it trained and why it stopped.

    Columns: fit, steps, stopped by, converged (the validation curve under 0.5 % change
    over the last 20 % of the steps: ``yes``; a ceiling reached first: ``no``; ``-``: a
    fit without that rule), last-window change (%), wall and CPU minutes of the training
    across resumes (a killed fit resumed counts both runs; CPU minutes of the last run
    where an older fit recorded no more), the machine's load average over the
    validations (mean, max) and torch threads.
    """
    rows = []
    for name, info in fits:
        meta = info.get("metadata") or {}
        history = info.get("history") or []
        loads = [float(r["load_1m"]) for r in history
                 if isinstance(r, Mapping) and r.get("load_1m") is not None]
        converged = meta.get("converged")
        change = meta.get("final_change")
        rows.append({
            "fit": name, "steps": meta.get("steps", ""),
            "stopped by": meta.get("stopped_by", ""),
            "converged": "-" if converged is None else ("yes" if converged else "no"),
            "last-window change (%)": "" if change is None else f"{100 * float(change):.2f}",
            "wall min": f"{_wall_s(info, meta, history) / 60:.1f}",
            "CPU min": _cpu_text(info, meta),
            "load (mean, max)": f"{np.mean(loads):.1f}, {max(loads):.1f}" if loads else "",
            "threads": meta.get("torch_threads", ""),
        })
    return pd.DataFrame(rows)


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _numeric_list(values: Any) -> list[float | None] | None:
    if not isinstance(values, (list, tuple)) or not values:
        return None
    out = [_number(v) for v in values]
    return out if any(v is not None for v in out) else None


def history_curves(history: Any) -> dict[str, tuple[np.ndarray, np.ndarray, str]]:
    """Training curves from a fit's ``history``, whatever its shape.

    Accepted: a list of per-validation rows (dicts with ``step``/``epoch`` and metric
    values, as the triplet CNN writes), a dict of number lists (nested dicts flattened
    as ``outer/inner``), or a bare list of numbers (a loss). Non-numeric and non-finite
    entries are skipped.

    Returns
    -------
    dict
        ``key -> (x (n,) float, y (n,) float, x label)``, only curves with two or more points.
    """
    out: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}

    def add(key: str, x: Sequence, y: Sequence[float | None], xlabel: str) -> None:
        pairs = [(float(a), b) for a, b in zip(x, y, strict=True) if b is not None and a is not None]
        if len(pairs) >= 2:
            xs, ys = zip(*pairs, strict=True)
            out[key] = (np.asarray(xs), np.asarray(ys, dtype=float), xlabel)

    def walk(node: Any, prefix: str) -> None:
        if isinstance(node, Mapping):
            lists = {k: _numeric_list(v) for k, v in node.items()}
            xkey = next((k for k in X_KEYS if lists.get(k)), None)
            for key, value in node.items():
                name = f"{prefix}{key}"
                if isinstance(value, (Mapping, list)) and lists.get(key) is None:
                    walk(value, f"{name}/")
                elif lists.get(key) is not None and key not in NOT_CURVES:
                    y = lists[key]
                    x = lists[xkey] if xkey and len(lists[xkey]) == len(y) else None
                    add(name, x if x is not None else range(1, len(y) + 1), y,
                        xkey if x is not None else "epoch")
        elif isinstance(node, list) and node and all(isinstance(r, Mapping) for r in node):
            keys = [k for k in dict.fromkeys(k for r in node for k in r)]
            xkey = None
            for k in X_KEYS:
                xs = [_number(r.get(k)) for r in node]
                if all(v is not None for v in xs) and all(b > a for a, b in zip(xs, xs[1:], strict=False)):
                    xkey = k
                    break
            x = [_number(r.get(xkey)) for r in node] if xkey else list(range(1, len(node) + 1))
            for key in keys:
                if key in NOT_CURVES:
                    continue
                add(f"{prefix}{key}", x, [_number(r.get(key)) for r in node], xkey or "validation round")
        else:
            values = _numeric_list(node)
            if values is not None:
                add(prefix.rstrip("/") or "loss", range(1, len(values) + 1), values, "epoch")

    walk(history, "")
    return out


def _panel_of(key: str) -> str:
    """Losses share a panel (train and validation together), other metrics get their own."""
    leaf = key.split("/")[-1].lower()
    return "loss" if "loss" in leaf else key


def convergence_figure(fits: Sequence[tuple[str, Mapping]], out_dir: Path,
                       colours: Mapping[str, Any] | None = None) -> Path | None:
    """Training curves of learned descriptors (the paper's Fig. 4) from ``models/*/fit.json``.

    One row per fitted model (each with its own x axis: step, epoch, ...): a panel for
    the losses (training solid, validation dotted), then one per other recorded metric.
    ``colours`` maps a model name to its colour (its descriptor's colour elsewhere).
    """
    models = []
    for name, info in fits:
        curves = history_curves(info.get("history") if isinstance(info, Mapping) else None)
        if curves:
            panels = sorted({_panel_of(k) for k in curves}, key=lambda p: (p != "loss", p))
            models.append((name, curves, panels))
    if not models:
        return None
    # at most PANEL_COLUMNS panels a row (a model's metrics wrap), so that the figure fits
    # the page width with its text at least 9 px high
    ncols = min(figures.PANEL_COLUMNS, max(len(panels) for *_, panels in models))
    nrows = sum(math.ceil(len(panels) / ncols) for *_, panels in models)
    fig = new_figure(figsize=(3.6 * ncols, 2.9 * nrows + 0.4))
    axes = fig.subplots(nrows, ncols, squeeze=False)
    fallback = matplotlib.colormaps["tab10"].colors
    font = figures.FONT
    row = 0
    for m, (name, curves, panels) in enumerate(models):
        colour = (colours or {}).get(name) or fallback[m % len(fallback)]
        for i, panel in enumerate(panels):
            ax = axes[row + i // ncols, i % ncols]
            xlabels = set()
            for key, (x, y, xlabel) in curves.items():
                if _panel_of(key) != panel:
                    continue
                xlabels.add(xlabel)
                validation = "val" in key.lower()
                ax.plot(x, y, color=colour, linestyle=":" if validation else "-", linewidth=1.6,
                        marker="." if len(x) < 30 else None, label=key.replace("_", " "))
            ax.set_title(f"{name}:\n{panel.replace('_', ' ')}", fontsize=font["label"])
            ax.set_xlabel(" / ".join(sorted(xlabels)).replace("_", " "), fontsize=font["label"])
            ax.tick_params(labelsize=font["tick"])
            ax.grid(alpha=0.3)
            ax.legend(fontsize=font["legend"], loc="best")
        used = math.ceil(len(panels) / ncols)
        for i in range(len(panels), used * ncols):
            axes[row + i // ncols, i % ncols].set_visible(False)
        row += used
    # the title a fixed 0.1 in below the top and the panels from 0.45 in: a fraction of
    # the height (suptitle's default y = 0.98) puts it among a tall figure's first panels
    height = fig.get_figheight()
    fig.suptitle("Training convergence of learned descriptors", fontsize=font["title"] + 1,
                 y=1 - 0.1 / height, va="top")
    figures.plain_text(fig)  # before the layout draws any text
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / height))
    return figures._save(fig, out_dir, "convergence")


# -- timings --------------------------------------------------------------------------------
STAGE_TITLES = {"cell_total": "whole cell (wall clock)", "geodesic_rows": "geodesic rows",
                "map_shard_total": "map shards (wall clock, summed)",
                "descriptor_fit": "fit (training)",
                "descriptor_compute": "descriptor computation", "spectrum": "Laplacian spectrum",
                "geodesics": "geodesic distances", "matching": "matching", "metrics": "metrics"}
STAGE_ORDER = ("descriptor_fit", "spectrum", "descriptor_compute", "matching", "geodesics",
               "metrics", "cell_total")


SHARED_SERIES = "shared (once per shape)"
#: Wall clocks of work whose parts are stages of their own (a cell; the shards that
#: matched its pairs, ``matching`` inside them): drawn as ticks, never stacked on their parts
TOTAL_STAGES = ("cell_total", "map_shard_total")


def timing_table(timings: pd.DataFrame) -> pd.DataFrame:
    """Seconds per (dataset, series, stage, device).

    A cell's own stages are summed over its pairs. Shared per-shape work (stages
    ``shared:<kind>`` with a ``shape`` column, e.g. the Laplacian spectrum or geodesic
    rows) is counted once per shape and run (a descriptor's once per shape, descriptor
    and seed: each seed's fit computes its own), under the series :data:`SHARED_SERIES`,
    not charged to whichever cell computed it first. A fit (``descriptor_fit``) is counted
    once per (run, dataset, descriptor, seed), however many cells reuse it, and a
    descriptor's fits of several seeds are summed.
    """
    frame = timings.assign(series=timings.apply(series_name, axis=1))
    if "run" not in frame:
        frame["run"] = ""
    shared = frame["stage"].astype(str).str.startswith("shared:")
    if "shape" in frame:
        shared &= frame["shape"].notna()
        per_shape = frame[shared]
        # a shape's descriptors: one entry per descriptor and seed (one fit each)
        own = per_shape["stage"] == "shared:descriptor"
        what = per_shape["descriptor"].astype(str) + "/" + (
            per_shape["seed"].astype(str) if "seed" in per_shape else "")
        per_shape = per_shape.assign(_what=what.where(own, "")).drop_duplicates(
            ["run", "dataset", "stage", "shape", "_what", "device"]).drop(columns="_what")
        per_shape = per_shape.assign(series=(per_shape["run"].where(per_shape["run"] == "",
                                                                    per_shape["run"] + ": ")
                                             + SHARED_SERIES),
                                     stage=per_shape["stage"].str.slice(len("shared:")))
    else:
        shared &= False
        per_shape = frame.iloc[:0]
    fit = frame["stage"] == "descriptor_fit"
    by_fit = ["run", "dataset", "descriptor", *(["seed"] if "seed" in frame else []), "device"]
    fits = frame[fit & ~shared].groupby(by_fit, as_index=False, dropna=False
                                        ).agg(seconds=("seconds", "max"), series=("series", "first"),
                                              stage=("stage", "first"))
    fits["series"] = fits["series"].str.split(" + ", regex=False).str[0]  # the fit belongs to the descriptor
    rest = frame[~fit & ~shared]
    parts = [p for p in (rest, per_shape, fits) if len(p)]
    if not parts:
        return pd.DataFrame(columns=["dataset", "series", "stage", "device", "seconds"])
    whole = pd.concat(parts, ignore_index=True)
    return whole.groupby(["dataset", "series", "stage", "device"], as_index=False)["seconds"].sum()


def timings_figure(timings: pd.DataFrame, out_dir: Path, palette: Palette | None = None
                   ) -> Path | None:
    """Seconds per series as one horizontal bar per series, stacked by stage.

    One axes for all series (cheap to draw and easy to compare): a bar's segments are
    its stages (colour by stage, legend below); the whole cell's wall clock
    (``cell_total``) is a black tick, and that of the shards that matched its pairs
    beforehand (``map_shard_total``, summed over the shards; ``matching`` is inside it) a
    dashed grey one. GPU time (CUDA events) is a second, hatched bar
    under the series' CPU bar. Series labels are in the descriptor's colour.
    """
    if timings.empty:
        return None
    table = timing_table(timings)
    several = table["dataset"].nunique() > 1
    table["label"] = table["series"] + (" [" + table["dataset"] + "]" if several else "")
    stages = sorted((s for s in table["stage"].unique() if s not in TOTAL_STAGES),
                    key=lambda s: (STAGE_ORDER.index(s) if s in STAGE_ORDER else 99, s))
    stage_colours = dict(zip(stages, matplotlib.colormaps["tab10"].colors * 3, strict=False))
    labels = sorted(table["label"].unique(), reverse=True)
    gpu = any(str(d).startswith("cuda") for d in table["device"])
    fig = new_figure(figsize=(8.5, 1.4 + 0.26 * len(labels) * (2 if gpu else 1)))
    ax = fig.subplots()
    height = 0.4 if gpu else 0.75
    cuda = table["device"].astype(str).str.startswith("cuda")
    for d, (rows, hatch) in enumerate(((table[table["device"] == "cpu-wall"], None),
                                       (table[cuda], "///"))):
        if not len(rows):
            continue
        # seconds (label x stage), one stacked bar per label: one barh call per stage
        wide = rows.pivot_table(index="label", columns="stage", values="seconds", aggfunc="sum"
                                ).reindex(labels).fillna(0.0)
        y = np.arange(len(labels)) + (0.22 - 0.44 * d if gpu else 0.0)
        left = np.zeros(len(labels))
        for stage in stages:
            sec = wide[stage].to_numpy(float) if stage in wide else np.zeros(len(labels))
            if (sec > 0).any():
                ax.barh(y[sec > 0], sec[sec > 0], left=left[sec > 0], height=height,
                        color=stage_colours[stage], hatch=hatch, edgecolor="white", linewidth=0.4)
                left += np.where(sec > 0, sec, 0.0)
        for stage, colour, style in (("cell_total", "black", "solid"),
                                     ("map_shard_total", "0.35", "dashed")):
            if stage in wide:
                total = wide[stage].to_numpy(float)
                keep = total > 0
                ax.vlines(total[keep], y[keep] - height / 2, y[keep] + height / 2, color=colour,
                          linewidth=1.4, linestyles=style)
    ax.set_yticks(np.arange(len(labels)), labels, fontsize=7)
    if palette is not None:
        for tick, label in zip(ax.get_yticklabels(), labels, strict=True):
            tick.set_color(palette.colour(label.split(" [")[0]))
    ax.set_ylim(-0.6, max(len(labels), 3) - 0.4)
    ax.set_xlabel("seconds (a cell's stages summed over its pairs; each fit once; shared work once "
                  "per shape)", fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(6))
    ax.tick_params(axis="x", labelsize=8)
    ax.grid(axis="x", alpha=0.3)
    handles = [Rectangle((0, 0), 1, 1, color=stage_colours[s]) for s in stages]
    names = [STAGE_TITLES.get(s, s.replace("_", " ")) for s in stages]
    handles.append(Line2D([0], [0], color="black", linewidth=1.4))
    names.append("whole cell (wall clock)")
    if (table["stage"] == "map_shard_total").any():
        handles.append(Line2D([0], [0], color="0.35", linewidth=1.4, linestyle="dashed"))
        names.append(STAGE_TITLES["map_shard_total"])
    if gpu:
        handles.append(Rectangle((0, 0), 1, 1, facecolor="0.6", hatch="///", edgecolor="white"))
        names.append("GPU (CUDA events)")
    ax.legend(handles, names, loc="upper center", bbox_to_anchor=(0.5, -0.12 - 2.0 / fig.get_figheight()
                                                                  * 0.1), ncol=4, fontsize=7,
              frameon=False)
    figures.plain_text(fig)  # before the layout draws any text
    fig.tight_layout()
    return figures._save(fig, out_dir, "timings")


def load_fits(run_dir: Path) -> list[tuple[str, dict]]:
    """``(name, fit.json)`` of every fitted learned descriptor of a run, ordered by
    descriptor, dataset and seed; the name is ``"descriptor seed S (dataset)"`` (the
    dataset label the fit was made under)."""
    out = []
    for path in sorted((Path(run_dir) / "models").glob("*/fit.json")):
        try:
            info = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            logger.warning("unreadable %s", path)
            continue
        if not isinstance(info, dict):
            logger.warning("%s: not a JSON object", path)
            continue
        seed = info.get("seed")
        name = (f"{info.get('descriptor')}" + (f" seed {seed}" if seed is not None else "")
                + f" ({info.get('dataset')})")
        out.append((name, info))
    return sorted(out, key=lambda item: (str(item[1].get("descriptor")),
                                         str(item[1].get("dataset")),
                                         _number(item[1].get("seed")) or 0, item[0]))
