"""The report's mesh figures: similarity maps (the paper's Fig. 5) and matches (Fig. 9).

Drawn from a cell's artifact arrays (``similarity.npz``, ``matches.npz``; never
recomputed) with :mod:`shapebench.reports.meshplot`, and written as palette PNGs through
:func:`shapebench.reports.figures._save`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.axes
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from shapebench.matching.similarity import common_scale
from shapebench.reports import figures
from shapebench.reports.figures import SIMILARITY_CMAP, Palette, new_figure, plain_text
from shapebench.reports.meshplot import choose_view, draw_mesh, project, visible_vertices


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


#: Mesh views per row of a similarity figure (each shape is drawn front and back).
VIEWS_PER_ROW = 4
#: Percentiles marked on a similarity row's colourbar (with the distance at each).
RANK_TICKS = (0, 25, 50, 75, 100)


def similarity_ranks(items: Sequence[Mapping[str, Any]]) -> list[np.ndarray]:
    """Each shape's distances as their rank among all distances of the row, in (0, 1].

    A rank scale spreads the colours evenly over the row's distances, so the structure of
    the similar region shows: with a linear scale saturated at a low percentile most of a
    real human is one colour and the similar regions are specks. Ties get the same rank
    (``searchsorted`` on the pooled sorted distances, right side).
    """
    pooled = np.sort(np.concatenate([np.asarray(i["distances"], dtype=np.float64).ravel()
                                     for i in items]))
    n = max(len(pooled), 1)
    return [np.searchsorted(pooled, np.asarray(i["distances"], dtype=np.float64), side="right") / n
            for i in items]


def similarity_figure(artifacts: Sequence[tuple[str, Mapping[str, np.ndarray]]], dataset: str,
                      out_dir: Path, stem: str | None = None, palette: Palette | None = None,
                      view_hint: str | None = None,
                      percentile: float = SIMILARITY_PERCENTILE) -> Path | None:
    """Similarity maps on the mesh (the paper's Fig. 5): a block of rows per descriptor.

    Each shape (the reference with the reference point, then the other poses with the
    ground-truth match of that point) is drawn in two views, front and back, at most
    :data:`VIEWS_PER_ROW` views a row (a descriptor's shapes wrap onto more rows), sized
    so that the figure fits the report's page width with its text at least 9 px high.
    Colour: the rank of the distance in descriptor space to the reference point's
    descriptor among all of the descriptor's distances on these shapes (blue: the most
    similar; :func:`similarity_ranks`), one colourbar per row stating the scale in % with
    the distance at each marked rank. The point is a small marker at the vertex's
    projected position, drawn only in the views where that vertex is visible. One title
    per shape (over its two views, in the first descriptor's rows; every descriptor's
    rows repeat that layout). ``view_hint`` (default ``dataset``) is the name
    :func:`~shapebench.reports.meshplot.choose_view` keys the up axis on. ``percentile``
    is kept for callers of the former linear scale and ignored.
    """
    if not artifacts:
        return None
    rows = [(name, similarity_targets(art)) for name, art in artifacts]
    n_shapes = max(len(items) for _, items in rows)
    per_row = VIEWS_PER_ROW // 2  # shapes per row
    lines = math.ceil(n_shapes / per_row)  # rows per descriptor
    up, azimuth = choose_view(rows[0][1][0]["vertices"], view_hint or dataset)
    p = project(rows[0][1][0]["vertices"], azimuth, 0.0, up)
    aspect = float(np.clip(np.ptp(p[:, 0]) / max(np.ptp(p[:, 1]), 1e-12), 0.35, 2.5))
    n_cols = 2 * min(per_row, n_shapes)
    # views as large as the page allows (10.6 in at 110 dpi ~ the page's 1200 px), at most
    # 3.2 in high; margins: row labels left, colourbar and its labels right
    view_w = min(3.2 * aspect, (10.6 - 2.4) / n_cols)
    view_h = view_w / aspect
    fig_w = view_w * n_cols + 2.4
    gap = 0.32  # inches between rows: a shape title above each of the first descriptor's rows
    n_lines = len(rows) * lines
    fig_h = n_lines * view_h + (n_lines - 1) * gap + 1.25
    fig = new_figure(figsize=(fig_w, fig_h))
    grid = fig.add_gridspec(n_lines, n_cols + 1, width_ratios=[aspect] * n_cols + [0.07],
                            wspace=0.04, hspace=gap / view_h, top=1 - 0.85 / fig_h,
                            bottom=0.4 / fig_h, left=0.55 / fig_w, right=1 - 1.45 / fig_w)
    cmap = matplotlib.colormaps[SIMILARITY_CMAP]
    norm = Normalize(0.0, 1.0)
    # characters that fit over a shape's two views at fontsize 9 (~0.085 in per character)
    chars = max(int(2 * view_w / 0.085), 8)
    for r, (name, items) in enumerate(rows):
        ranks = similarity_ranks(items)
        pooled = np.concatenate([np.asarray(i["distances"], dtype=np.float64).ravel() for i in items])
        for s, (item, rank) in enumerate(zip(items, ranks, strict=True)):
            line, col = divmod(s, per_row)
            g = r * lines + line
            # each shape seen along its own thinnest axis (TOSCA poses are not aligned)
            item_azimuth = choose_view(item["vertices"], view_hint or dataset)[1]
            pair_axes = []
            for c, view in enumerate((item_azimuth, item_azimuth + 180.0)):
                ax = fig.add_subplot(grid[g, 2 * col + c])
                pair_axes.append(ax)
                proj = draw_mesh(ax, item["vertices"], item["faces"], rank, cmap=cmap,
                                 norm=norm, azimuth=view, up=up)
                seen = visible_vertices(item["vertices"], item["faces"], [item["point"]],
                                        azimuth=view, up=up)[0]
                if seen:
                    ax.plot(*proj[item["point"]], linestyle="none", marker="o", markersize=5,
                            markerfacecolor="yellow", markeredgecolor="black",
                            markeredgewidth=0.8, zorder=5)
                if g == len(rows) * lines - 1 or (r == len(rows) - 1 and s + per_row >= len(items)):
                    ax.text(0.5, -0.02, "front" if c == 0 else "back", transform=ax.transAxes,
                            ha="center", va="top", fontsize=9, color="0.35")
                if col == 0 and c == 0:
                    colour = palette.colour(name) if palette else "black"
                    ax.text(-0.06, 0.5, _short(name, 28), transform=ax.transAxes, rotation=90,
                            ha="right", va="center", fontsize=10, color=colour, fontweight="bold")
            if r == 0:
                left, right = pair_axes[0].get_position(), pair_axes[1].get_position()
                role = "reference" if s == 0 else "ground truth on"
                fig.text((left.x0 + right.x1) / 2, left.y1 + 0.06 / fig_h,
                         _short(f"{role}: {item['name']}", chars), ha="center", va="bottom",
                         fontsize=9, gid=f"shape-title-{s}")
        for line in range(lines):
            cax = fig.add_subplot(grid[r * lines + line, -1])
            bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax)
            bar.set_ticks([q / 100 for q in RANK_TICKS])
            values = np.quantile(pooled, [q / 100 for q in RANK_TICKS]) if pooled.size else \
                np.zeros(len(RANK_TICKS))
            bar.set_ticklabels([f"{q}% ({v:.2g})" for q, v in zip(RANK_TICKS, values, strict=True)])
            bar.set_label("rank of distance (%), (distance)", fontsize=9)
            bar.ax.tick_params(labelsize=9)
    fig.suptitle(f"Similarity maps on {dataset}: rank of the descriptor distance to the reference "
                 "point (yellow dot); blue = most similar", fontsize=10, y=1 - 0.12 / fig_h, va="top")
    plain_text(fig)  # user text literal before anything draws it
    return figures._save(fig, out_dir, stem or f"similarity_{dataset}", svg=False)


# -- matches (Fig. 9) -------------------------------------------------------------------------
def match_pairs(art: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """The pairs of a cell's ``matches`` artifact, best first.

    A run stores its cells' best, median and worst pair by mean geodesic error (see
    ``shapebench.evaluation.cell.ranked_matches``); a run of an older shapebench stored one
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
    return figures._save(fig, out_dir, stem, svg=False)
