"""The report's figures, drawn from results only (never recomputed).

Each function takes the tables of one or more runs (see :mod:`shapebench.run.results`) or a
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
from matplotlib.figure import Figure as MplFigure
from matplotlib.ticker import FixedFormatter, Formatter, FuncFormatter

from shapebench.evaluation.metrics import Curve
from shapebench.reports import render

logger = logging.getLogger(__name__)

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


class LiteralFormatter(Formatter):
    """Tick labels of ``inner`` (a fixed or function formatter), written literally
    (:func:`literal`). A class, not a closure, so that a figure still pickles (as
    matplotlib figures do: a user may pickle one, e.g. to redraw it elsewhere)."""

    _sb_literal = True

    def __init__(self, inner: Formatter) -> None:
        self.inner = inner

    def __call__(self, x: float, pos: int | None = None) -> str:
        return literal(self.inner(x, pos))

    def set_locs(self, locs: Sequence[float]) -> None:
        self.inner.set_locs(locs)

    def get_offset(self) -> str:
        return literal(self.inner.get_offset())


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
                    getattr(artist, f"set_{which}_formatter")(LiteralFormatter(formatter))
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
    plain_text(fig)
    render.save(fig, _draw_files, out_dir, stem, svg)  # now, or in a render pool's child
    return out_dir / f"{stem}.png"


def _draw_files(fig: MplFigure, out_dir: Path, stem: str, svg: bool) -> None:
    """Draw ``fig`` into its files (see :func:`_save`)."""
    png = out_dir / f"{stem}.png"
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


def curve_spec(curve: str, normalization: str | None) -> Curve:
    """The registered metrics' declaration of a curve figure (:func:`shapebench.evaluation.metrics.
    report_curves`); a curve no metric declares gets plain labels from its name."""
    from shapebench.evaluation.metrics import report_curves

    for spec in report_curves():
        if spec.curve == curve and (spec.normalization or None) == (normalization or None):
            return spec
    name = curve.replace("_", " ")
    norm = f" (÷ {_NORM_TEXT.get(normalization, normalization)})" if normalization else ""
    return Curve(curve, f"{name}{norm}", "x", f"{name} (%)", normalization, f"{name} curves{norm}.")


def curve_intervals(pairs: pd.DataFrame, curve: str, normalization: str | None,
                    spec: Curve | None = None) -> pd.DataFrame:
    """Bootstrap CIs over pairs at the curve's points that have per-pair values.

    The curve's declaration (``spec``, default :func:`curve_spec`) names the per-pair
    metrics that are points of it: with ``pair_points = "cmc@"``, ``cmc@k`` gives the CMC
    curve at ``x = k``; with ``"correct@"``, ``correct@r/<normalization>`` the
    correspondence curve at ``x = r``. Returns columns dataset, series, x, low, high
    and mean, low, high (fractions, like the curves' ``y``); empty for other curves.
    """
    from shapebench.reports.stats import bootstrap_ci

    spec = spec or curve_spec(curve, normalization)
    rows = []
    if not spec.pair_points or pairs is None or pairs.empty:
        return pd.DataFrame(columns=["dataset", "series", "x", "mean", "low", "high"])
    point = re.compile(rf"^{re.escape(spec.pair_points)}([0-9.eE+-]+)(?:/(.+))?$")
    for metric, group in pairs.groupby("metric"):
        m = point.match(str(metric))
        if not m or (m.group(2) or None) != (normalization or None):
            continue
        try:
            x = float(m.group(1))
        except ValueError:
            continue
        group = group.assign(series=group.apply(series_name, axis=1))
        for (dataset, series), g in group.groupby(["dataset", "series"]):
            low, high = bootstrap_ci(g["value"].to_numpy(float))
            if np.isfinite(low):
                rows.append({"dataset": dataset, "series": series, "x": x,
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
    spec = curve_spec(curve, normalization)
    frame = curves[curves["curve"] == curve]
    if normalization is not None and "normalization" in frame:
        frame = frame[frame["normalization"].fillna("") == normalization]
    if frame.empty:
        return None
    frame = frame.assign(series=frame.apply(series_name, axis=1))
    if "run" not in frame:
        frame = frame.assign(run="")
    bands = curve_intervals(pairs, curve, normalization, spec) if pairs is not None else None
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
    heading = spec.title
    for i, (dataset, title, names) in enumerate(panels):
        ax = axes.flat[i]
        sub = frame[frame["dataset"] == dataset]
        for j, name in enumerate(names):
            g = sub[sub["series"] == name].groupby("x", as_index=False)["y"].mean().sort_values("x")
            x, y = g["x"].to_numpy(float), 100 * g["y"].to_numpy(float)
            if spec.log_x:  # x = 0 cannot be drawn on a log axis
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
        # the curve's name once, over the figure; a panel names its dataset and group
        ax.set_title(f"{dataset}, {title}" if title else (dataset if len(panels) > 1 else
                                                          f"{heading}: {dataset}"),
                     fontsize=FONT["title"])
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=FONT["tick"])
        if spec.chance:
            grid = np.logspace(math.log10(low), 0, 50) if spec.log_x else np.linspace(0, 1, 50)
            ax.plot(grid, 100 * grid, color="0.6", linestyle=":", linewidth=1, label="chance")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    ax0 = axes.flat[0]
    ax0.set_ylim(0, 101)
    xlabel, ylabel = spec.xlabel, spec.ylabel
    if spec.log_x:
        ax0.set_xscale("log")
        ax0.set_xlim(low, max(1.0, x_max))
    else:
        ax0.set_xlim(min(0.0, float(frame["x"].min())), x_max)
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
    if len(panels) > 1:
        top = max(ax.get_position().y1 for ax in axes.flat[:len(panels)])
        fig.suptitle(heading, fontsize=FONT["title"] + 1, y=top + 0.55 / fig.get_figheight(),
                     va="bottom")
    _shared_legend(fig, list(axes.flat[:len(panels)]), below=len(panels) > 1)
    stem = curve if normalization is None else f"{curve}_{normalization}"
    plain_text(fig)  # user text literal before anything draws it
    return _save(fig, out_dir, stem)


# Figures drawn in their own modules, importable from here as before (loaded on first use,
# so that either module may be imported first).
_ELSEWHERE = {
    "shapebench.reports.run_figures": ("SHARED_SERIES", "convergence_figure", "history_curves",
                                       "load_fits", "timing_table", "timings_figure"),
    "shapebench.reports.mesh_figures": ("MAX_DRAWN_MATCHES", "SIMILARITY_PERCENTILE",
                                        "match_pairs", "matches_figure", "similarity_figure",
                                        "similarity_scale", "similarity_targets"),
}


def __getattr__(name: str) -> Any:
    import importlib

    for module, names in _ELSEWHERE.items():
        if name in names:
            return getattr(importlib.import_module(module), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DPI", "FONT", "MAX_SERIES_PER_PANEL", "PAGE_WIDTH_PX", "Palette", "curve_figure",
           "curve_intervals", "curve_panels", "curve_spec", "is_baseline", "literal", "new_figure",
           "plain_text", "series_name"]
