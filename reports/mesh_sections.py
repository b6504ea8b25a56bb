"""The report's mesh figures: similarity maps and matches per dataset, and their 3D scenes.

Read from the cells' ``similarity.npz`` / ``matches.npz`` artifacts (never recomputed) and
drawn by :mod:`shapebench.reports.figures`; each figure also becomes a scene of the
page's interactive viewer (:mod:`shapebench.reports.viewer`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shapebench.reports.document import Figure, slug
from shapebench.reports.inputs import ReportInputs
from shapebench.run.results import load_artifact


def pair_rank(pairs: pd.DataFrame, cell_id: str, source: str, target: str) -> tuple[int, int] | None:
    """``(rank, n)`` of a pair among its cell's pairs in ``pairs.parquet`` by mean geodesic
    error (÷ geodesic diameter), 1 the lowest error; ``None`` when the pair has no row."""
    cell = pairs[(pairs["cell_id"] == cell_id) & (pairs["metric"] == "mean_error/geodesic_diameter")]
    cell = cell.sort_values("value", kind="stable", na_position="last").reset_index(drop=True)
    hit = cell.index[(cell["source"] == str(source)) & (cell["target"] == str(target))]
    return (int(hit[0]) + 1, len(cell)) if len(hit) else None


def pair_label(item: Mapping[str, Any], rank: tuple[int, int] | None) -> str:
    """Row title of a drawn pair: ``"worst pair (rank 3 of 3 by mean error): a → b"``."""
    role = f"{item['role']} pair" if item.get("role") else "the stored pair"
    where = f" (rank {rank[0]} of {rank[1]} by mean error)" if rank else ""
    names = f": {item['source_name']} → {item['target_name']}" if "source_name" in item else ""
    return f"{role}{where}{names}"


def _side_by_side(vertices: Sequence[np.ndarray], hint: str) -> tuple[str, float, list[np.ndarray]]:
    """``(up, azimuth, offsets)`` placing shapes left to right in the first one's view."""
    from shapebench.reports.meshplot import choose_view, view_rotation

    up, azimuth = choose_view(vertices[0], hint)
    right = view_rotation(azimuth, 0.0, up)[0]  # world direction of the screen's x
    width = max(float(np.ptp(np.asarray(v) @ right)) for v in vertices)
    offsets = [-np.asarray(v).mean(axis=0) + i * 1.3 * width * right for i, v in enumerate(vertices)]
    return up, azimuth, offsets


def _similarity_scene(viewer: Any, dataset: str, name: str, art: Mapping[str, Any], hint: str) -> None:
    """A similarity map in the 3D view: the reference and the first other shape."""
    import matplotlib

    from shapebench.reports.figures import SIMILARITY_CMAP
    from shapebench.reports.mesh_figures import similarity_ranks, similarity_targets

    everything = similarity_targets(art)
    items = everything[:2]
    ranks = similarity_ranks(everything)[:2]  # the figure's scale: ranks over the whole row
    cmap = matplotlib.colormaps[SIMILARITY_CMAP]
    up, azimuth, offsets = _side_by_side([i["vertices"] for i in items], hint)
    meshes = []
    for item, rank, offset in zip(items, ranks, offsets, strict=True):
        colours = cmap(rank)[:, :3]
        point = int(item["point"])  # mark the reference point (and its match) in yellow
        near = np.linalg.norm(item["vertices"] - item["vertices"][point], axis=1)
        colours[near <= np.partition(near, min(6, len(near) - 1))[min(6, len(near) - 1)]] = (1.0, 0.85, 0.0)
        shape = viewer.shape(item["vertices"], item["faces"])
        meshes.append({"shape": shape, "offset": offset.round(6).tolist(),
                       "c": viewer.colours(shape, colours)})
    viewer.add(slug(dataset), {"title": f"similarity: {name} ({items[0]['name']} → "
                                          f"{items[-1]['name']})", "up": up,
                                "yaw": float(np.radians(azimuth)), "meshes": meshes, "lines": None})


def _matches_scene(viewer: Any, dataset: str, title: str, art: Mapping[str, Any], threshold: float,
                   hint: str) -> None:
    """A matches figure in the 3D view: source and target side by side, lines between."""
    from shapebench.reports.viewer import lines_payload

    src, tgt = np.asarray(art["source_vertices"]), np.asarray(art["target_vertices"])
    up, azimuth, (off_s, off_t) = _side_by_side([src, tgt], hint)
    s_idx = np.asarray(art["source_idx"], dtype=np.int64)
    t_idx = np.asarray(art["target_idx"], dtype=np.int64)
    errors = np.asarray(art["errors"], dtype=np.float64)
    valid = t_idx >= 0
    colours = np.where((errors[valid] < threshold)[:, None], (0.17, 0.63, 0.17), (0.84, 0.15, 0.16))
    lines = lines_payload(src[s_idx[valid]] + off_s, tgt[t_idx[valid]] + off_t, colours)
    meshes = [{"shape": viewer.shape(src, art["source_faces"]), "offset": off_s.round(6).tolist(),
               "rgb": [204, 204, 209]},
              {"shape": viewer.shape(tgt, art["target_faces"]), "offset": off_t.round(6).tolist(),
               "rgb": [184, 194, 219]}]
    viewer.add(slug(dataset), {"title": f"matches: {title}", "up": up,
                                "yaw": float(np.radians(azimuth)), "meshes": meshes, "lines": lines})


def mesh_figures(inputs: ReportInputs, fig_dir: Path, palette: Any,
                      max_matches: int = 40, progress: Any = None, viewer: Any = None
                      ) -> dict[str, list[Figure]]:
    """Similarity-map and matches figures per dataset, from the cells' npz artifacts.

    Matches are drawn for every matcher and method cell (up to ``max_matches`` per run
    and dataset), a row for each of the cell's best, median and worst pair by mean
    geodesic error, labelled with its rank in ``pairs.parquet``; the 3D view gets the
    median pair.
    """
    from shapebench.reports.figures import series_name
    from shapebench.reports.mesh_figures import (
        MAX_DRAWN_MATCHES,
        match_pairs,
        matches_figure,
        similarity_figure,
    )

    out: dict[str, list[Figure]] = {}
    for run_name, results in inputs.runs:
        scores = inputs.relabel(results.scores, run_name)
        run_pairs = inputs.relabel(results.pairs, run_name)
        if scores.empty:
            continue
        cells = scores.drop_duplicates("cell_id")[["cell_id", "dataset", "descriptor", "matcher"]]
        cells = cells.assign(run=run_name if inputs.several else "")
        prefix = f"{slug(run_name)}_" if inputs.several else ""
        for dataset, group in cells.groupby("dataset"):
            view = inputs.view_name(dataset)
            sims = []
            for _, row in group[group["matcher"] == "-"].sort_values("descriptor").iterrows():
                art = load_artifact(results.path, row["cell_id"], "similarity")
                if art is not None:
                    sims.append((series_name(row), art))
            if progress is not None:
                progress.update(1)
            if sims and viewer is not None:
                for name, art in sims:
                    _similarity_scene(viewer, dataset, name, art, view)
            if sims:
                path = similarity_figure(sims, dataset, fig_dir / "similarity",
                                         stem=f"{prefix}similarity_{slug(dataset)}", palette=palette,
                                         view_hint=view)
                where = f" ({run_name})" if inputs.several else ""
                if path is not None:
                    out.setdefault(dataset, []).append(Figure(path, (
                        f"Similarity maps on {dataset}{where}: distance in descriptor space to the "
                        "reference point (yellow dot; on other shapes its ground-truth match, drawn "
                        "only where that vertex is visible), on a rank scale: each vertex coloured "
                        "by the rank of its distance among all of that descriptor's distances on "
                        "these shapes, from the most similar (blue, 0%) to the least (red, 100%), "
                        "so that equal areas of colour are equal shares of the surface; each "
                        "row's colourbar gives the distance at 0, 25, 50, 75 and 100%. Front and "
                        "back view of each shape, at most four views a row. The paper's Fig. 5.")))
            matched = group[group["matcher"] != "-"]  # every matcher and method
            for _, row in matched.sort_values(["descriptor", "matcher"]).head(max_matches).iterrows():
                if progress is not None:
                    progress.update(1)
                art = load_artifact(results.path, row["cell_id"], "matches")
                if art is None:
                    continue
                name = series_name(row)
                plain = name.split(": ", 1)[-1] if inputs.several else name
                threshold = float(art["threshold"]) if "threshold" in art else 0.15
                items = match_pairs(art)
                ranks = [pair_rank(run_pairs, row["cell_id"], str(item.get("source_name", "")),
                                   str(item.get("target_name", ""))) for item in items]
                path = matches_figure(art, f"{name} on {dataset}", fig_dir / "matches",
                                      f"{prefix}matches_{slug(dataset)}_{slug(plain)}",
                                      threshold=threshold, dataset=view,
                                      pair_labels=[pair_label(i, r) for i, r in zip(items, ranks,
                                                                                    strict=True)])
                if path is None:
                    continue
                shown = next((i for i in items if "median" in i["role"]), items[0])
                if viewer is not None:
                    _matches_scene(viewer, dataset, f"{name}, {pair_label(shown, None)}", shown,
                                   threshold, view)
                roles = ", ".join(i["role"] for i in items if i["role"]) or "one stored pair"
                n = ranks[0][1] if ranks[0] else len(items)
                out.setdefault(dataset, []).append(Figure(path, (
                    f"Matches of {name} on {dataset}, one row per pair ({roles} of the cell's {n} "
                    "pair(s) by mean geodesic error ÷ the target's geodesic diameter, as in the "
                    "per-pair table): source and target in the same view; green when the geodesic "
                    f"error is below {threshold:g} of the target's geodesic diameter, red "
                    "otherwise; hollow circles and dashed lines: endpoints hidden in this view; at "
                    f"most {MAX_DRAWN_MATCHES} lines per pair (an even stride of the queries; the "
                    "row title counts all of them). The paper's Fig. 9.")))
    return out
