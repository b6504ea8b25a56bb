"""The report's figures, drawn from results only (never recomputed).

Each function takes the tables of one or more runs (see :mod:`shapebench.results`) or a
cell's artifact arrays and writes a PNG and an SVG file, returning the PNG path. A
:class:`Palette` gives one colour per descriptor (or method) across all figures; the
matcher changes the marker, baselines are dashed.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.axes
import matplotlib.axis
import matplotlib.text
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure as MplFigure
from matplotlib.ticker import FixedFormatter, FuncFormatter

from shapebench.matching.similarity import common_scale
from shapebench.reports.meshplot import choose_view, draw_mesh, project, visible_vertices

logger = logging.getLogger(__name__)

CURVE_TITLES = {"cmc": "CMC", "roc": "ROC", "geodesic_error": "Correspondence",
                "geodesic_error_sym": "Correspondence (symmetry-aware)"}
_NORM_TEXT = {"geodesic_diameter": "geodesic diameter", "sqrt_area": "√area"}
# Markers by matcher and line styles by run, assigned in sorted order of the names present
# (no name is special): the first matcher draws no marker.
MARKERS = (None, "o", "s", "^", "D", "v", "P", "X", "*")
MARKER_TEXT = {None: "none", "o": "●", "s": "■", "^": "▲", "D": "◆", "v": "▼", "P": "+", "X": "×",
               "*": "★"}
RUN_STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3)))
SIMILARITY_CMAP = "RdBu_r"
DPI = 110
#: Width (CSS px) of the report page's content at 1400 px window width (templates/report.html:
#: body max-width 1240 px less its padding); a wider PNG is shown scaled down to it.
PAGE_WIDTH_PX = 1200


# -- series names and colours -----------------------------------------------------------
def series_name(row: pd.Series | Mapping) -> str:
    """Legend label of a result row: descriptor, ``descriptor + matcher``, or method;
    prefixed ``run: `` when several runs are compared."""
    descriptor, matcher = row["descriptor"], row["matcher"]
    run = row.get("run")
    if descriptor == "-":
        name = str(matcher)
    elif matcher == "-":
        name = str(descriptor)
    else:
        name = f"{descriptor} + {matcher}"
    return f"{run}: {name}" if isinstance(run, str) and run else name


def _base(name: str) -> str:
    """The descriptor (or method) of a series name, without run, parameters and matcher:
    ``"b: wks[k=60] + nn"`` -> ``"wks"``."""
    return re.sub(r"\[[^\]]*\]$", "", name.split(": ", 1)[-1].split(" + ")[0])


def run_of(name: str) -> str:
    """The run prefix of a series name (``""`` for a single run)."""
    return name.split(": ", 1)[0] if ": " in name else ""


def matcher_of(name: str) -> str:
    """The matcher of a ``descriptor + matcher`` series name (``""`` otherwise)."""
    return name.split(" + ", 1)[1] if " + " in name else ""


def is_baseline(name: str, baselines: Iterable[str] = ()) -> bool:
    return _base(name) in set(baselines)


class Palette:
    """A fixed colour per descriptor (or method), consistent across figures and runs.

    Parameters
    ----------
    names : series names (see :func:`series_name`) that will be drawn
    baselines : labels of baseline descriptors/methods (drawn dashed in a single run,
        thinner when several runs are compared: there the line style is the run's)
    matchers : matcher label -> matcher name (markers follow the name), default the label
    runs : run names in order: one line style per run (:data:`RUN_STYLES`)

    The colour follows the descriptor alone (:func:`_base`: no run, no parameters), so
    the same descriptor of two runs has one colour and two line styles.
    """

    def __init__(self, names: Iterable[str], baselines: Iterable[str] = (),
                 matchers: Mapping[str, str] | None = None, runs: Sequence[str] = ()) -> None:
        names = list(names)
        keys = sorted({self.key(n) for n in names})
        colours = list(matplotlib.colormaps["tab10"].colors)
        colours += [c for i, c in enumerate(matplotlib.colormaps["tab20"].colors) if i % 2]
        self.colours = {k: colours[i % len(colours)] for i, k in enumerate(keys)}
        self.baselines = frozenset(baselines)
        self.matchers = dict(matchers or {})
        kinds = sorted({self.matchers.get(m, m) for m in (matcher_of(n) for n in names) if m})
        self.markers = {k: MARKERS[i % len(MARKERS)] for i, k in enumerate(kinds)}
        self.runs = {r: RUN_STYLES[i % len(RUN_STYLES)] for i, r in enumerate(runs) if r}

    @staticmethod
    def key(name: str) -> str:
        """Colour follows the descriptor or method; matcher and run change marker and style."""
        return _base(name)

    def colour(self, name: str) -> tuple:
        return self.colours.get(self.key(name), (0.2, 0.2, 0.2))

    def marker(self, name: str) -> str | None:
        matcher = matcher_of(name)
        return self.markers.get(self.matchers.get(matcher, matcher)) if matcher else None

    def marker_legend(self) -> str:
        """``"none: nn, ●: spectral"``: the markers in use (for captions)."""
        return ", ".join(f"{MARKER_TEXT[m]}: {k}" for k, m in self.markers.items())

    def style(self, name: str) -> dict[str, Any]:
        """Keyword arguments of ``Axes.plot`` for a series."""
        baseline = is_baseline(name, self.baselines)
        style: dict[str, Any] = {"color": self.colour(name), "linewidth": 1.8, "linestyle": "-"}
        if self.runs:
            style["linestyle"] = self.runs.get(run_of(name), "-")
            if baseline:
                style["linewidth"] = 1.1
        elif baseline:
            style["linestyle"] = "--"
        marker = self.marker(name)
        if marker:
            style.update(marker=marker, markevery=0.1, markersize=4)
        return style


def new_figure(**kwargs: Any) -> MplFigure:
    """A figure drawn by Agg, outside pyplot (no global figure list, no backend switch:
    importing this module changes none of matplotlib's settings)."""
    fig = MplFigure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def literal(text: str) -> str:
    """``text`` as matplotlib shows it literally: every ``$`` escaped (``\\$``), so no
    part of it is read as mathtext; matplotlib turns ``\\$`` back into ``$`` when it
    draws a text that has no unescaped dollar."""
    return str(text).replace("$", r"\$")


def plain_text(fig: MplFigure) -> None:
    """Make every text of ``fig`` literal: labels come from users, never mathtext.

    A label such as ``$\\notacommand{x}$`` would otherwise crash matplotlib's mathtext
    parser (or render as math). Each text's string is escaped (:func:`literal`) once, and
    so are fixed tick labels (the timings' series names); tick labels that an axis's own
    formatter writes (the log axis's ``10^-4``) are left to it, so they still render as
    math, and nothing global is changed. Call it before anything draws the figure
    (``tight_layout``); :func:`_save` calls it too (escaping is done once per text). The
    axes of a mesh (axis off) draw no tick labels: their ticks are not visited (visiting
    them would create them, most of this function's time in a report).
    """
    stack: list[Any] = [fig]
    while stack:
        artist = stack.pop()
        if isinstance(artist, matplotlib.text.Text):
            if not getattr(artist, "_sb_literal", False):
                artist.set_text(literal(artist.get_text()))
                artist._sb_literal = True
            continue
        if isinstance(artist, matplotlib.axis.Axis):
            for which, ticks in (("major", "majorTicks"), ("minor", "minorTicks")):
                formatter = getattr(artist, f"get_{which}_formatter")()
                # labels given as text (set_ticks(..., labels), set_ticklabels): escaped as
                # the formatter writes them; numeric formatters are the axis's own
                if isinstance(formatter, (FixedFormatter, FuncFormatter)) and not getattr(
                        formatter, "_sb_literal", False):
                    escaped = FuncFormatter(lambda x, pos=None, f=formatter: literal(f(x, pos)))
                    escaped._sb_literal = True
                    getattr(artist, f"set_{which}_formatter")(escaped)
                    # and the tick labels already written from it (a layout reads them)
                    stack.extend(t for tick in getattr(artist, ticks) for t in (tick.label1, tick.label2))
            stack.extend([artist.label, artist.offsetText])
            continue
        if isinstance(artist, matplotlib.axes.Axes) and not artist.axison:
            stack.extend(c for c in artist.get_children() if not isinstance(c, matplotlib.axis.Axis))
        else:
            stack.extend(artist.get_children())


def _save(fig: MplFigure, out_dir: Path, stem: str, svg: bool = True) -> Path:
    """Write ``stem.png`` (and ``stem.svg``), all user text literal (:func:`plain_text`).

    Mesh figures (``svg=False``) skip the SVG (their meshes are rasterized in it anyway,
    and drawing thousands of faces twice more is most of a report's time) and are
    written as 256-colour palette PNGs (an adaptive octree palette: indistinguishable
    from the RGBA image for shaded meshes, a third of its size and faster to encode).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    plain_text(fig)
    # bbox_inches="tight" would lay out and draw the figure twice per file: compute the
    # tight box once and give it to both files; mesh figures lay themselves out instead
    if svg:
        bbox = fig.get_tightbbox(FigureCanvasAgg(fig).get_renderer()).padded(0.1)
        fig.savefig(png, dpi=DPI, bbox_inches=bbox)
        fig.savefig(out_dir / f"{stem}.svg", dpi=DPI, bbox_inches=bbox)
    else:
        from PIL import Image

        fig.set_dpi(DPI)
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        image = Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB")
        image.quantize(256, method=Image.Quantize.FASTOCTREE).save(png, dpi=(DPI, DPI))
    return png


#: Text sizes (points) of the curve and run figures: at :data:`DPI` and the page width the
#: report shows them at (see :mod:`shapebench.reports.document`), at least 9 px high.
FONT = {"title": 10, "label": 9, "tick": 9, "legend": 9}


def _shared_legend(fig: MplFigure, axes: Sequence[matplotlib.axes.Axes], below: bool = False
                   ) -> None:
    """One legend for all panels (never over a curve): right of the figure, or below it
    in columns (``below``, for grids of panels, so the figure does not grow wider)."""
    handles: dict[str, Any] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(label, handle)
    if not handles:
        return
    if below:
        bottom = min(ax.get_position().y0 for ax in axes if ax.get_visible())
        fig.legend(list(handles.values()), list(handles), loc="upper center",
                   bbox_to_anchor=(0.5, bottom - 0.55 / fig.get_figheight()),
                   ncol=min(4, len(handles)), fontsize=FONT["legend"], frameon=False)
    else:
        fig.legend(list(handles.values()), list(handles), loc="center left",
                   bbox_to_anchor=(1.0, 0.5), fontsize=FONT["legend"], frameon=False)


# -- curves (Figs. 6-8) -------------------------------------------------------------------
_PAIR_POINT = re.compile(r"^(cmc|correct)@([0-9.]+)(?:/(.+))?$")


def curve_intervals(pairs: pd.DataFrame, curve: str, normalization: str | None
                    ) -> pd.DataFrame:
    """Bootstrap CIs over pairs at the curve's points that have per-pair values.

    ``cmc@k`` gives the CMC curve at ``x = k``; ``correct@r/<normalization>`` the
    correspondence curve at ``x = r``. Returns columns dataset, series, x, low, high
    and mean, low, high (fractions, like the curves' ``y``); empty for other curves.
    """
    from shapebench.reports.stats import bootstrap_ci

    kind = {"cmc": "cmc", "geodesic_error": "correct"}.get(curve)
    rows = []
    if kind is None or pairs is None or pairs.empty:
        return pd.DataFrame(columns=["dataset", "series", "x", "mean", "low", "high"])
    for metric, group in pairs.groupby("metric"):
        m = _PAIR_POINT.match(str(metric))
        if not m or m.group(1) != kind or (kind == "correct" and m.group(3) != normalization):
            continue
        group = group.assign(series=group.apply(series_name, axis=1))
        for (dataset, series), g in group.groupby(["dataset", "series"]):
            low, high = bootstrap_ci(g["value"].to_numpy(float))
            if np.isfinite(low):
                rows.append({"dataset": dataset, "series": series, "x": float(m.group(2)),
                             "mean": float(g["value"].mean()), "low": low, "high": high})
    return pd.DataFrame(rows, columns=["dataset", "series", "x", "mean", "low", "high"])


#: Above this many series a curve panel is split into small multiples (:func:`curve_panels`).
MAX_SERIES_PER_PANEL = 8
PANEL_COLUMNS = 3  # panels per row of a curve figure


def _strip_params(label: str) -> str:
    return re.sub(r"\[[^\]]*\]$", "", label)


def curve_panels(rows: pd.DataFrame, max_series: int = MAX_SERIES_PER_PANEL
                 ) -> list[tuple[str, list[str]]]:
    """The panels of one dataset's curves: ``[(panel title, series names)]``.

    ``rows`` has one row per series (``series``, ``descriptor``, ``matcher``, ``run``).
    Up to ``max_series`` series share one panel (title ``""``). Above that, one panel per
    matcher (the end-to-end methods together in one), or per descriptor when there is
    one matcher (or none: descriptor curves); a panel still too full is split by run,
    then into chunks of ``max_series``.
    """
    rows = rows.drop_duplicates("series").sort_values("series")
    if len(rows) <= max_series:
        return [("", list(rows["series"]))]
    matched = rows[(rows["descriptor"] != "-") & (rows["matcher"] != "-")]
    by_matcher = matched["matcher"].map(_strip_params).nunique() > 1

    def key(row: pd.Series) -> str:
        if by_matcher:
            return ("end-to-end methods" if row["descriptor"] == "-" else
                    f"matcher {_strip_params(str(row['matcher']))}")
        return _base(str(row["series"]))

    groups: dict[str, list[str]] = {}
    for _, row in rows.iterrows():
        groups.setdefault(key(row), []).append(str(row["series"]))
    panels: list[tuple[str, list[str]]] = []
    for title, names in sorted(groups.items()):
        if len(names) > max_series and len({run_of(n) for n in names}) > 1:
            by_run: dict[str, list[str]] = {}
            for n in names:
                by_run.setdefault(run_of(n), []).append(n)
            parts = [(f"{title}, run {r}", ns) for r, ns in sorted(by_run.items())]
        else:
            parts = [(title, names)]
        for part_title, ns in parts:
            chunks = [ns[i:i + max_series] for i in range(0, len(ns), max_series)]
            panels += [(part_title if len(chunks) == 1 else f"{part_title} ({i + 1}/{len(chunks)})", c)
                       for i, c in enumerate(chunks)]
    return panels


def _legend_label(name: str, panel: str) -> str:
    """A series' legend text in a panel that already names its matcher."""
    if panel.startswith("matcher ") and " + " in name:
        return name.rsplit(" + ", 1)[0]
    return name


def curve_figure(curves: pd.DataFrame, curve: str, out_dir: Path, palette: Palette,
                 normalization: str | None = "geodesic_diameter", pairs: pd.DataFrame | None = None
                 ) -> Path | None:
    """Panels of ``curve`` ("cmc", "roc", "geodesic_error", ...): per dataset, and small
    multiples (:func:`curve_panels`) where more than :data:`MAX_SERIES_PER_PANEL` series
    would share one.

    A series' curve is the mean of its rows at each ``x`` (one row per x per cell). The
    panels share their axes, a descriptor has its colour in every panel (and run), and
    the legend is drawn once (in small multiples the panel names the matcher, so the
    legend names the descriptors). With ``pairs``, an error bar (in the series' colour,
    centred on the mean of the pair values) shows the 95 % bootstrap CI over pairs at
    each point where the run stored per-pair values (see :func:`curve_intervals`), the
    bars of a panel's series side by side (offset along x, never over each other);
    between those points nothing is drawn rather than an interpolated band.
    """
    frame = curves[curves["curve"] == curve]
    if normalization is not None and "normalization" in frame:
        frame = frame[frame["normalization"].fillna("") == normalization]
    if frame.empty:
        return None
    frame = frame.assign(series=frame.apply(series_name, axis=1))
    if "run" not in frame:
        frame = frame.assign(run="")
    bands = curve_intervals(pairs, curve, normalization) if pairs is not None else None
    panels = [(dataset, title, names) for dataset in sorted(frame["dataset"].unique())
              for title, names in curve_panels(frame[frame["dataset"] == dataset])]
    multiples = any(title for _, title, _ in panels)
    ncols = min(PANEL_COLUMNS, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig = new_figure(figsize=(3.9 * ncols, 3.3 * nrows))
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
    x_max = float(frame["x"].max())
    positive = frame.loc[frame["x"] > 0, "x"]
    low = 10 ** math.floor(math.log10(positive.min())) if len(positive) else 1e-4
    heading = CURVE_TITLES.get(curve, curve)
    if curve.startswith("geodesic") and normalization:
        heading += f" (÷ {_NORM_TEXT.get(normalization, normalization)})"
    for i, (dataset, title, names) in enumerate(panels):
        ax = axes.flat[i]
        sub = frame[frame["dataset"] == dataset]
        for j, name in enumerate(names):
            g = sub[sub["series"] == name].groupby("x", as_index=False)["y"].mean().sort_values("x")
            x, y = g["x"].to_numpy(float), 100 * g["y"].to_numpy(float)
            if curve == "roc":  # fpr = 0 cannot be drawn on a log axis
                keep = x > 0
                x, y = x[keep], y[keep]
            style = palette.style(name)
            if multiples:  # the panel is the matcher: no marker for it
                for k in ("marker", "markevery", "markersize"):
                    style.pop(k, None)
            ax.plot(x, y, label=_legend_label(name, title), **style)
            if bands is not None and len(bands):
                b = bands[(bands["dataset"] == dataset) & (bands["series"] == name)].sort_values("x")
                if len(b):
                    mid = 100 * b["mean"].to_numpy()
                    shift = (j - (len(names) - 1) / 2) * 0.012 * x_max
                    ax.errorbar(b["x"].to_numpy(float) + shift, mid,
                                yerr=[mid - 100 * b["low"].to_numpy(), 100 * b["high"].to_numpy() - mid],
                                fmt="none", ecolor=style["color"], elinewidth=1.2, capsize=2.5,
                                alpha=0.8, zorder=4)
        ax.set_title(f"{heading}: {dataset}" + (f"\n{title}" if title else ""), fontsize=FONT["title"])
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=FONT["tick"])
        if curve == "roc":
            grid = np.logspace(math.log10(low), 0, 50)
            ax.plot(grid, 100 * grid, color="0.6", linestyle=":", linewidth=1, label="chance")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    ax0 = axes.flat[0]
    ax0.set_ylim(0, 101)
    if curve == "cmc":
        xlabel, ylabel = "k (nearest neighbours in descriptor space)", "hit rate (%)"
        ax0.set_xlim(left=0)
    elif curve == "roc":
        ax0.set_xscale("log")
        ax0.set_xlim(low, 1)
        xlabel, ylabel = "false positive rate (log scale)", "true positive rate (%)"
    else:
        norm = (normalization or "?").replace("_", " ").replace("sqrt area", "√area")
        xlabel, ylabel = f"geodesic error radius (÷ {norm})", "% correct correspondences"
        ax0.set_xlim(0, x_max)
    for i in range(len(panels)):
        ax = axes.flat[i]
        r, c = divmod(i, ncols)
        below_empty = r + 1 < nrows and (r + 1) * ncols + c >= len(panels)
        if r == nrows - 1 or below_empty:
            ax.set_xlabel(xlabel, fontsize=FONT["label"])
            ax.xaxis.set_tick_params(labelbottom=True)
        if c == 0:
            ax.set_ylabel(ylabel, fontsize=FONT["label"])
    # no tight_layout (a layout pass over every text): the saved area is the figure's
    # tight box anyway (see _save), and this spacing keeps panels' labels apart
    fig.subplots_adjust(wspace=0.12, hspace=0.55 if multiples else 0.4)
    _shared_legend(fig, list(axes.flat[:len(panels)]), below=len(panels) > 1)
    stem = curve if curve in ("cmc", "roc") else f"{curve}_{normalization}"
    plain_text(fig)  # user text literal before anything draws it
    return _save(fig, out_dir, stem)


# -- similarity maps (Fig. 5) ---------------------------------------------------------------
def similarity_targets(art: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """The shapes of a similarity artifact, the reference first.

    Each item has ``name``, ``vertices``, ``faces``, ``distances`` and ``point`` (the
    reference vertex, or its ground-truth match on another pose).
    """
    items = [{"name": str(art.get("source_name", "reference")), "vertices": art["source_vertices"],
              "faces": art["source_faces"], "distances": art["source_distances"],
              "point": int(art["reference"])}]
    prefixes = ["target"] + sorted((k[: -len("_distances")] for k in art
                                    if k.startswith("target") and k.endswith("_distances")
                                    and k != "target_distances"), key=lambda p: int(p[6:] or 0))
    for prefix in prefixes:
        if f"{prefix}_distances" not in art:
            continue
        point_key = "target_reference" if prefix == "target" else f"{prefix}_reference"
        items.append({"name": str(art.get(f"{prefix}_name", prefix)),
                      "vertices": art[f"{prefix}_vertices"], "faces": art[f"{prefix}_faces"],
                      "distances": art[f"{prefix}_distances"], "point": int(art[point_key])})
    return items


SIMILARITY_PERCENTILE = 20.0


def similarity_scale(items: Sequence[Mapping[str, Any]], percentile: float = SIMILARITY_PERCENTILE
                     ) -> float:
    """The top of a row's colour scale: ``percentile`` of the distances over all its shapes.

    A robust scale: the few vertices far from the reference in descriptor space do not
    flatten the map (values above are drawn saturated).
    """
    return common_scale([i["distances"] for i in items], "percentile", percentile)


def _short(text: str, n: int) -> str:
    return text if len(text) <= n else text[: max(n - 1, 1)] + "…"


def similarity_figure(artifacts: Sequence[tuple[str, Mapping[str, np.ndarray]]], dataset: str,
                      out_dir: Path, stem: str | None = None, palette: Palette | None = None,
                      view_hint: str | None = None,
                      percentile: float = SIMILARITY_PERCENTILE) -> Path | None:
    """Similarity maps on the mesh (the paper's Fig. 5): one row per descriptor.

    Columns: the reference shape with the reference point, then the other poses with
    the ground-truth match of that point, each in two views (front and back). Colour:
    distance in descriptor space to the reference point's descriptor, from 0 (blue) to
    the ``percentile`` of the row's distances (red; farther is saturated red), one
    scale per row, stated on its colourbar. The point is a small marker at the vertex's
    projected position, drawn only in the views where that vertex is visible. One title
    per shape, centred over its two views and shortened to the width it has.
    ``view_hint`` (default ``dataset``) is the name
    :func:`~shapebench.reports.meshplot.choose_view` keys the up axis on.
    """
    if not artifacts:
        return None
    rows = [(name, similarity_targets(art)) for name, art in artifacts]
    n_shapes = max(len(items) for _, items in rows)
    up, azimuth = choose_view(rows[0][1][0]["vertices"], view_hint or dataset)
    p = project(rows[0][1][0]["vertices"], azimuth, 0.0, up)
    aspect = float(np.clip(np.ptp(p[:, 0]) / max(np.ptp(p[:, 1]), 1e-12), 0.35, 2.5))
    panel_h = 2.3
    widths = [aspect] * (2 * n_shapes) + [0.08]
    fig_w = panel_h * aspect * 2 * n_shapes + 1.6
    fig = new_figure(figsize=(fig_w, panel_h * len(rows) + 1.1))
    fig_h = panel_h * len(rows) + 1.1
    grid = fig.add_gridspec(len(rows), 2 * n_shapes + 1, width_ratios=widths, wspace=0.04,
                            hspace=0.22, top=1 - 0.75 / fig_h, bottom=0.3 / fig_h,
                            left=0.5 / fig_w, right=1 - 0.7 / fig_w)
    cmap = matplotlib.colormaps[SIMILARITY_CMAP]
    # characters that fit over a shape's two views at fontsize 8 (~0.075 in per character)
    chars = max(int(2 * panel_h * aspect / 0.075), 8)
    for r, (name, items) in enumerate(rows):
        norm = Normalize(0.0, similarity_scale(items, percentile))
        for s, item in enumerate(items):
            # each shape seen along its own thinnest axis (TOSCA poses are not aligned)
            item_azimuth = choose_view(item["vertices"], view_hint or dataset)[1]
            pair_axes = []
            for c, view in enumerate((item_azimuth, item_azimuth + 180.0)):
                ax = fig.add_subplot(grid[r, 2 * s + c])
                pair_axes.append(ax)
                proj = draw_mesh(ax, item["vertices"], item["faces"], item["distances"], cmap=cmap,
                                 norm=norm, azimuth=view, up=up)
                seen = visible_vertices(item["vertices"], item["faces"], [item["point"]],
                                        azimuth=view, up=up)[0]
                if seen:
                    ax.plot(*proj[item["point"]], linestyle="none", marker="o", markersize=4.5,
                            markerfacecolor="yellow", markeredgecolor="black",
                            markeredgewidth=0.8, zorder=5)
                if r == len(rows) - 1:
                    ax.text(0.5, -0.02, "front" if c == 0 else "back", transform=ax.transAxes,
                            ha="center", va="top", fontsize=7, color="0.35")
                if s == 0 and c == 0:
                    colour = palette.colour(name) if palette else "black"
                    ax.text(-0.08, 0.5, _short(name, 40), transform=ax.transAxes, rotation=90,
                            ha="right", va="center", fontsize=9, color=colour, fontweight="bold")
            if r == 0:
                left, right = pair_axes[0].get_position(), pair_axes[1].get_position()
                role = "reference" if s == 0 else "ground truth on"
                fig.text((left.x0 + right.x1) / 2, grid.top + 0.01,
                         _short(f"{role}: {item['name']}", chars), ha="center", va="bottom",
                         fontsize=8, gid=f"shape-title-{s}")
        cax = fig.add_subplot(grid[r, -1])
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax)
        bar.set_ticks([0.0, norm.vmax])
        bar.set_ticklabels(["0", f"{norm.vmax:.3g}"])
        bar.set_label(f"distance (0 to {percentile:g}th pct.)", fontsize=7)
        bar.ax.tick_params(labelsize=7)
    fig.suptitle(f"Similarity maps on {dataset}: descriptor distance to the reference point "
                 "(yellow dot); blue = similar", fontsize=10)
    plain_text(fig)  # user text literal before anything draws it
    return _save(fig, out_dir, stem or f"similarity_{dataset}", svg=False)


# -- matches (Fig. 9) -------------------------------------------------------------------------
def match_pairs(art: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """The pairs of a cell's ``matches`` artifact, best first.

    A run stores its cells' best, median and worst pair by mean geodesic error (see
    ``shapebench.protocol.ranked_matches``); a run of an older shapebench stored one
    pair (keys ``source_vertices``, ...), returned alone with role ``""``. Each item has
    ``role``, ``mean_error`` (÷ geodesic diameter), ``source_name``, ``target_name``,
    ``source_vertices``/``_faces``, ``target_vertices``/``_faces``, ``source_idx``,
    ``target_idx`` and ``errors``.
    """
    if "roles" not in art:
        item = dict(art)
        errors = np.asarray(art["errors"], dtype=np.float64)
        item.setdefault("role", "")
        item.setdefault("mean_error", float(np.mean(errors[np.isfinite(errors)]))
                        if np.isfinite(errors).any() else float("nan"))
        return [item]
    names = [str(n) for n in art["mesh_names"]]
    out = []
    for i, role in enumerate(art["roles"]):
        s, t = int(art["pair_source"][i]), int(art["pair_target"][i])
        out.append({"role": str(role), "mean_error": float(art["pair_mean_error"][i]),
                    "source_name": names[s], "target_name": names[t],
                    "source_vertices": art[f"mesh{s}_vertices"], "source_faces": art[f"mesh{s}_faces"],
                    "target_vertices": art[f"mesh{t}_vertices"], "target_faces": art[f"mesh{t}_faces"],
                    "source_idx": art[f"pair{i}_source_idx"], "target_idx": art[f"pair{i}_target_idx"],
                    "errors": art[f"pair{i}_errors"]})
    return out


def _pair_layout(item: Mapping[str, Any], dataset: str | None) -> dict[str, Any]:
    """The canonical view of a pair (the source's) and where the target goes beside it."""
    src_v, tgt_v = item["source_vertices"], item["target_vertices"]
    up, azimuth = choose_view(src_v, dataset)
    ps, pt = project(src_v, azimuth, 0.0, up), project(tgt_v, azimuth, 0.0, up)
    width = max(float(np.ptp(ps[:, 0])), float(np.ptp(pt[:, 0])))
    height = max(float(np.ptp(ps[:, 1])), float(np.ptp(pt[:, 1])))
    gap = 0.35 * width
    return {"up": up, "azimuth": azimuth, "width": width, "height": height, "gap": gap,
            "offset": float(ps[:, 0].max() - pt[:, 0].min()) + gap}


MAX_DRAWN_MATCHES = 150  # lines per pair in a matches figure (more are an unreadable mass)


def _draw_pair(ax: matplotlib.axes.Axes, item: Mapping[str, Any], layout: Mapping[str, Any], threshold: float,
               y: float = 0.0) -> tuple[int, np.ndarray]:
    """Source and target of one pair side by side on ``ax`` (shifted by ``y``), a line
    per match (see :func:`matches_figure`); returns the number of good matches and the
    drawing's box ``[[xmin, ymin], [xmax, ymax]]``."""
    from matplotlib.collections import LineCollection

    up, azimuth = layout["up"], layout["azimuth"]
    src_v, tgt_v = item["source_vertices"], item["target_vertices"]
    src = draw_mesh(ax, src_v, item["source_faces"], up=up, azimuth=azimuth, autoscale=False,
                    offset=(0.0, y))
    tgt = draw_mesh(ax, tgt_v, item["target_faces"], up=up, azimuth=azimuth, autoscale=False,
                    base_color=(0.72, 0.76, 0.86), offset=(layout["offset"], y))
    errors_all = np.asarray(item["errors"], dtype=np.float64)
    n_good = int(((np.asarray(item["target_idx"]) >= 0) & (errors_all < threshold)).sum())
    # at most MAX_DRAWN_MATCHES lines, an even stride through the queries (all are counted)
    step = max(1, math.ceil(len(errors_all) / MAX_DRAWN_MATCHES))
    source_idx = np.asarray(item["source_idx"], dtype=np.int64)[::step]
    target_idx = np.asarray(item["target_idx"], dtype=np.int64)[::step]
    errors = errors_all[::step]
    valid = target_idx >= 0
    good = valid & (errors < threshold)
    seen = visible_vertices(src_v, item["source_faces"], source_idx, azimuth=azimuth, up=up)
    seen_t = np.zeros_like(seen)
    seen_t[valid] = visible_vertices(tgt_v, item["target_faces"], target_idx[valid], azimuth=azimuth,
                                     up=up)
    colours = np.where(good[:, None], matplotlib.colors.to_rgba_array("tab:green"),
                       matplotlib.colors.to_rgba_array("tab:red"))
    segments = np.stack([src[source_idx], tgt[np.where(valid, target_idx, 0)]], axis=1)
    front = seen & seen_t
    # one collection for the lines between visible endpoints, one (thin, dashed) for the rest
    for keep, width, alpha, style in ((valid & front, 0.9, 0.85, "solid"),
                                      (valid & ~front, 0.5, 0.45, (0, (3, 2)))):
        if keep.any():
            lines = LineCollection(segments[keep], colors=colours[keep], linewidths=width,
                                   alpha=alpha, linestyles=style, zorder=3)
            lines.set_gid("matches-front" if style == "solid" else "matches-hidden")
            ax.add_collection(lines)
    ends = [(src[source_idx], seen), (tgt[target_idx[valid]], seen_t[valid])]
    for points, visible in ends:
        ax.plot(*points[visible].T, linestyle="none", marker="o", markersize=2.5, color="k", zorder=4)
        ax.plot(*points[~visible].T, linestyle="none", marker="o", markersize=3.5,
                markerfacecolor="none", markeredgecolor="0.25", markeredgewidth=0.6, zorder=4)
    pts = np.vstack([src, tgt])
    return n_good, np.array([pts.min(axis=0), pts.max(axis=0)])


def matches_figure(art: Mapping[str, np.ndarray], title: str, out_dir: Path, stem: str,
                   threshold: float = 0.15, dataset: str | None = None,
                   pair_labels: Sequence[str] | None = None) -> Path:
    """Correspondences drawn between two shapes (the paper's Fig. 9), one row per pair.

    The pairs are those of the cell's artifact (:func:`match_pairs`: its best, median
    and worst pair by mean geodesic error), each row titled with its role, the pair and
    its mean error (``pair_labels`` replaces the role and pair text). In a row, source
    (left) and target (right) are drawn side by side in the same canonical view (the
    source's, :func:`~shapebench.reports.meshplot.choose_view`). A line joins each
    query point to its predicted match: green when the geodesic error (÷ the target's
    geodesic diameter) is below ``threshold``, red otherwise; with more than
    :data:`MAX_DRAWN_MATCHES` queries, an even stride of them is drawn (the title counts
    all: "467 of 500 good; 150 drawn"). Endpoints seen in this
    view are filled dots and their lines solid; an endpoint hidden behind the surface is
    a hollow circle and its line thin and dashed.
    """
    items = match_pairs(art)
    layouts = [_pair_layout(item, dataset) for item in items]
    # all rows on one axes (an axes per row costs more than its meshes), each row's
    # title (two lines) in a band above it, in data units of the tallest pair
    band = 0.3 * max(lay["height"] for lay in layouts)
    fig = new_figure()
    ax = fig.subplots()
    boxes, y = [], 0.0
    for item, layout in zip(items, layouts, strict=True):
        good, box = _draw_pair(ax, item, layout, threshold, y=y - layout["height"] / 2)
        boxes.append((item, good, box))
        y = float(box[0, 1]) - band
    lo = np.min([b[0] for *_, b in boxes], axis=0)
    hi = np.max([b[1] for *_, b in boxes], axis=0)
    pad = 0.04 * float(max(hi - lo))
    top = boxes[0][2][1, 1] + band
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, top)
    for i, (item, good, box) in enumerate(boxes):
        names = (pair_labels[i] if pair_labels is not None else
                 (f"{item['role']}: " if item["role"] else "")
                 + (f"{item['source_name']} → {item['target_name']}" if "source_name" in item else ""))
        head_text, _, pair_text = names.partition(": ")
        first = head_text if pair_text else ""
        n = len(item["errors"])
        drawn = f"; {len(range(0, n, max(1, math.ceil(n / MAX_DRAWN_MATCHES))))} drawn" \
            if n > MAX_DRAWN_MATCHES else ""
        second = f"{pair_text or head_text}{', ' if names else ''}mean error {item['mean_error']:.3f}; " \
                 f"{good} of {n} good{drawn}"
        ax.text((lo[0] + hi[0]) / 2, box[1, 1] + 0.15 * band, f"{first}\n{second}" if first else second,
                ha="center", va="bottom", fontsize=8, gid=f"pair-title-{i}")
    data_w, data_h = float(hi[0] - lo[0] + 2 * pad), float(top - lo[1] + pad)
    head = 0.55  # inches for the figure's title
    row_h = data_h / len(items)
    fig_w = float(np.clip(2.9 * data_w / max(row_h, 1e-12), 5.5, 9.0 if len(items) > 1 else 12.0))
    fig_h = fig_w * data_h / data_w + head
    fig.set_size_inches(fig_w, fig_h)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=1 - head / fig_h)
    fig.suptitle(f"{title}\ngreen: geodesic error < {threshold:g}; hollow: endpoint hidden in "
                 "this view", fontsize=9, y=1 - 0.05 / fig_h, va="top")
    plain_text(fig)  # user text literal before anything draws it
    return _save(fig, out_dir, stem, svg=False)


from shapebench.reports.run_figures import (  # noqa: E402 - they draw with the helpers above
    convergence_figure,
    history_curves,
    load_fits,
    timing_table,
    timings_figure,
)

__all__ = ["Palette", "match_pairs", "similarity_scale", "convergence_figure", "curve_figure",
           "history_curves", "is_baseline", "load_fits", "matches_figure", "series_name",
           "similarity_figure", "similarity_targets", "timing_table", "timings_figure"]
