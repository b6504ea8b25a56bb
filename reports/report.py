"""HTML and Markdown comparison reports from one or more run directories.

The report only *reads* results (``RUN_DIR/*.parquet``, ``run.json``, the cells'
``similarity.npz``/``matches.npz`` and ``models/*/fit.json``); it never recomputes.
The HTML file is self-contained (figures embedded as base64 PNG, CSS inline, no
external link) and opens offline; the Markdown file links the PNGs in ``figures/``
(SVG versions beside them). Both are filled in from ``templates/report.html`` and
``templates/report.md`` (:class:`string.Template`).

Sections: Runs (configuration and machine), Summary (one table of descriptor metrics
and one of correspondence metrics per dataset; beside the paper for FAUST/SCAPE/TOSCA),
Figures (curves, similarity maps, matches, training), Timings, Errors.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from string import Template
from typing import Any

import numpy as np
import pandas as pd

from shapebench.geometry.jsonable import jsonable
from shapebench.metrics import BUILTINS as BUILTIN_METRICS
from shapebench.metrics import Column, report_columns
from shapebench.reports.stats import CI_NOTE
from shapebench.results import RunResults, load_artifact, load_run

logger = logging.getLogger(__name__)

# Columns of the summary tables: (metric, label, higher is better, normalization, unit),
# from the metrics' own column info (shapebench.metrics), plugins included.
def descriptor_columns() -> tuple[Column, ...]:
    """Columns of the descriptor tables: every registered descriptor metric's."""
    return report_columns("descriptor")


def match_columns() -> tuple[Column, ...]:
    """Columns of the correspondence tables: every registered correspondence metric's."""
    return report_columns("match")


_GD = "geodesic_diameter"

#: The built-in metrics' columns (a run without metric plugins shows these).
DESCRIPTOR_COLUMNS = report_columns("descriptor", list(BUILTIN_METRICS))
MATCH_COLUMNS = report_columns("match", list(BUILTIN_METRICS))

REFERENCE = "chen2018.toml"  # the paper's published numbers (reports/references/)


def load_reference(name: str = REFERENCE) -> dict[str, Any]:
    """The published numbers and protocol notes of a paper, from ``references/<name>``."""
    import tomllib

    text = resources.files("shapebench.reports").joinpath("references", name).read_text(encoding="utf-8")
    return tomllib.loads(text)


RUN_STYLE_TEXT = {"-": "solid", "--": "dashed", ":": "dotted", "-.": "dash-dot",
                  "(0, (5, 1, 1, 1))": "long dash-dot", "(0, (1, 3))": "sparse dots"}
SECTIONS = (("runs", "Runs: configuration and machine"), ("summary", "Summary"),
            ("figures", "Figures"), ("timings", "Timings"), ("errors", "Errors"))


def paper_key(dataset: str) -> str | None:
    """``"FAUST"``, ``"SCAPE"`` or ``"TOSCA"`` when the dataset's name contains one."""
    name = dataset.lower()
    for key in ("faust", "scape", "tosca"):
        if key in name:
            return key.upper()
    return None


# -- inputs ------------------------------------------------------------------------------
def run_names(paths: Sequence[Path]) -> list[str]:
    """Short, unique names of run directories (folder name, with its parent if needed)."""
    base = [p.name or str(p) for p in paths]
    names = [f"{p.parent.name}/{n}" if base.count(n) > 1 else n for p, n in zip(paths, base, strict=True)]
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 and names.count(name) == 1 else f"{name}#{seen[name]}")
    return out


def _is_baseline_descriptor(name: str) -> bool:
    """Whether a registered descriptor declares ``info.kind == "baseline"`` (an unknown or
    unloadable one is not a baseline)."""
    try:
        from shapebench.descriptors.registry import get_descriptor_class

        return get_descriptor_class(name, check_requirements=False).info.kind == "baseline"
    except Exception:  # noqa: BLE001 - a plugin missing here only loses its dashes
        return False


def _param_text(value: Any) -> str:
    return json.dumps(jsonable(value), sort_keys=True) if isinstance(value, (list, dict)) else str(value)


def differing_params(specs: Mapping[str, Mapping[str, Any]]) -> dict[str, str]:
    """``run -> "[k=60]"``: the parameters of one label that differ between runs.

    ``specs`` maps a run to the label's spec in that run's configuration (``name`` and
    ``params``). A run whose spec agrees with every other gets ``""``.
    """
    if len(specs) < 2:
        return {run: "" for run in specs}
    flat = {run: {"name": spec.get("name"), **{str(k): _param_text(v) for k, v in
                                               (spec.get("params") or {}).items()}}
            for run, spec in specs.items()}
    keys = sorted(set().union(*flat.values()))
    differ = [k for k in keys if len({f.get(k, "default") for f in flat.values()}) > 1]
    out = {}
    for run, f in flat.items():
        parts = [f"{k}={f.get(k, 'default')}" for k in differ]
        out[run] = f"[{','.join(parts)}]" if parts else ""
    return out


@dataclass
class ReportInputs:
    """The runs of a report, and what their configurations say about the series.

    With several runs, a descriptor, method or matcher label whose parameters differ
    between the runs is shown with them (``wks[k=60]``; see :meth:`relabel`). Baselines
    are the configurations' ``methods`` (correspondence baselines) and descriptors whose
    class declares ``kind = "baseline"``.
    """

    runs: list[tuple[str, RunResults]]
    baselines: set[str] = field(default_factory=set)
    matchers: dict[str, str] = field(default_factory=dict)
    descriptor_names: dict[str, str] = field(default_factory=dict)  # label -> registry name
    dataset_names: dict[str, str] = field(default_factory=dict)  # label -> loader name
    labels: dict[tuple[str, str, str], str] = field(default_factory=dict)  # (run, column, label)
    method_names: dict[str, str] = field(default_factory=dict)  # method label -> registry name

    @classmethod
    def load(cls, run_dirs: Sequence[str | Path]) -> ReportInputs:
        paths = [Path(p) for p in run_dirs]
        if not paths:
            raise ValueError("write_report: no run directory given")
        runs = list(zip(run_names(paths), (load_run(p) for p in paths), strict=True))
        out = cls(runs)
        specs: dict[tuple[str, str], dict[str, Mapping]] = {}  # (column, label) -> run -> spec
        kinds: dict[str, bool] = {}
        for run_name, res in runs:
            cfg = res.meta.get("config") or {}
            for section, column in (("descriptors", "descriptor"), ("methods", "matcher"),
                                    ("matchers", "matcher")):
                for spec in cfg.get(section) or []:
                    label = spec.get("label") or spec.get("name")
                    specs.setdefault((column, label), {})[run_name] = spec
                    if section == "descriptors":
                        out.descriptor_names[label] = spec.get("name", label)
                        name = str(spec.get("name", label))
                        if name not in kinds:
                            kinds[name] = _is_baseline_descriptor(name)
                        if kinds[name]:
                            out.baselines.add(label)
                    elif section == "methods":
                        out.baselines.add(label)
                        out.method_names[label] = spec.get("name", label)
                    else:
                        out.matchers[label] = spec.get("name")
            for spec in cfg.get("datasets") or []:
                out.dataset_names[spec.get("label") or spec.get("name")] = spec.get("name", "")
        if len(runs) > 1:
            for (column, label), by_run in specs.items():
                for run_name, suffix in differing_params(by_run).items():
                    if suffix:
                        out.labels[(run_name, column, label)] = f"{label}{suffix}"
        return out

    def relabel(self, frame: pd.DataFrame, run_name: str) -> pd.DataFrame:
        """``frame`` with its descriptor/matcher labels carrying the differing parameters."""
        if not self.labels or frame.empty:
            return frame
        frame = frame.copy()
        for column in ("descriptor", "matcher"):
            if column in frame:
                frame[column] = frame[column].map(
                    lambda v, c=column: self.labels.get((run_name, c, v), v))
        return frame

    @property
    def several(self) -> bool:
        return len(self.runs) > 1

    def tables(self) -> dict[str, pd.DataFrame]:
        """The runs' tables concatenated, with a ``run`` column ("" for a single run)."""
        out = {}
        for name in ("scores", "curves", "timings", "errors", "pairs"):
            frames = []
            for run_name, results in self.runs:
                frame = self.relabel(getattr(results, name).copy(), run_name)
                frame["run"] = run_name if self.several else ""
                frames.append(frame)
            out[name] = pd.concat(frames, ignore_index=True)
        return out

    def view_name(self, dataset: str) -> str:
        """Dataset label and loader name together (the mesh views key on the name)."""
        return f"{dataset} {self.dataset_names.get(dataset, '')}".strip()


# -- tables ------------------------------------------------------------------------------
def summary_table(scores: pd.DataFrame, dataset: str, columns: tuple, kind: str) -> pd.DataFrame:
    """One row per series, one column per metric (as stored in ``scores``).

    ``kind="descriptor"`` takes descriptor cells (no matcher), ``"match"`` matcher and
    method cells. A value is the ``value`` of the score row of that series, metric and
    normalization (the mean if a series somehow has several).
    """
    from shapebench.reports.figures import series_name
    from shapebench.reports.stats import seed_spread

    frame = scores[scores["dataset"] == dataset]
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    cells: dict[str, dict[str, dict[Any, list[float]]]] = {}
    for metric, label, _, normalization, _ in columns:
        sub = frame[frame["metric"] == metric]
        if normalization is not None and "normalization" in sub:
            sub = sub[sub["normalization"].fillna("") == normalization]
        for _, row in sub.iterrows():
            seed = row.get("seed") if "seed" in row and not pd.isna(row.get("seed")) else None
            (cells.setdefault(series_name(row), {}).setdefault(label, {})
             .setdefault(seed, []).append(float(row["value"])))
    spread = {(s, k): seed_spread(v) for s, d in cells.items() for k, v in d.items()}
    table = pd.DataFrame.from_dict({s: {k: spread[(s, k)][0] for k in d} for s, d in cells.items()},
                                   orient="index")
    ordered = [label for _, label, *_ in columns if label in table.columns]
    table = table[ordered].sort_index() if len(table) else table
    # mean +- std over seeds, where a series has several (learned descriptors)
    table.attrs["seeds"] = {key: (std, n) for key, (_, std, n) in spread.items() if n > 1}
    return table


def attach_cis(table: pd.DataFrame, pairs: pd.DataFrame, dataset: str, columns: tuple, kind: str
               ) -> pd.DataFrame:
    """Store the bootstrap CIs over pairs of ``table``'s cells in ``table.attrs["ci"]``."""
    from shapebench.reports.figures import series_name
    from shapebench.reports.stats import pair_cis, pair_metric

    frame = pairs[pairs["dataset"] == dataset]
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    metrics = {label: pair_metric(metric, normalization) for metric, label, _, normalization, _ in columns}
    table.attrs["ci"] = pair_cis(frame, metrics, series_name)
    return table


def pairs_table(pairs: pd.DataFrame, dataset: str, kind: str) -> pd.DataFrame:
    """Per-pair values of one dataset, one row per series and pair, worst pair first.

    Matching rows are sorted by mean geodesic error (descending), descriptor rows by
    CMC (ascending); the columns are the stored per-pair metrics.
    """
    from shapebench.reports.figures import series_name

    frame = pairs[pairs["dataset"] == dataset]
    frame = frame[frame["matcher"] == "-"] if kind == "descriptor" else frame[frame["matcher"] != "-"]
    if frame.empty:
        return pd.DataFrame()
    frame = frame.assign(series=frame.apply(series_name, axis=1))
    wide = frame.pivot_table(index=["series", "source", "target"], columns="metric", values="value",
                             aggfunc="mean").reset_index()
    wide.columns.name = None
    metrics = [c for c in wide.columns if c not in ("series", "source", "target")]
    errors = sorted(c for c in metrics if c.startswith("mean_error"))
    hits = sorted((c for c in metrics if c.startswith(("cmc@", "correct@"))),
                  key=lambda c: (not c.startswith("cmc@10"), c))
    if errors:
        wide = wide.sort_values(errors[0], ascending=False, kind="stable")
    elif hits:
        wide = wide.sort_values(hits[0], ascending=True, kind="stable")
    return wide.reset_index(drop=True)


def _best(table: pd.DataFrame, columns: tuple) -> dict[str, float]:
    best = {}
    for _, label, higher, *_ in columns:
        if label in table and table[label].notna().any():
            best[label] = table[label].max() if higher else table[label].min()
    return best


def _units(columns: tuple) -> dict[str, str]:
    return {label: unit for _, label, _, _, unit in columns}


def _fmt(value: float, unit: str) -> str:
    if pd.isna(value):
        return "–"
    return f"{100 * value:.1f}" if unit == "%" else f"{value:.3f}"


def _header(label: str, columns: tuple) -> str:
    for _, lab, higher, _, unit in columns:
        if lab == label:
            return f"{label}{' (%)' if unit == '%' else ''} {'↑' if higher else '↓'}"
    return label


def _spread_text(value: float, unit: str) -> str:
    return f"{100 * value:.1f}" if unit == "%" else f"{value:.3f}"


def _table_cells(table: pd.DataFrame, columns: tuple, bold: Callable[[str], str],
                 is_baseline: Callable[[str], bool]) -> list[tuple[str, list[str]]]:
    """Cell texts: ``value [± std over seeds] [low, high]`` (bootstrap CI over pairs),
    the best value of a column in bold."""
    best, units = _best(table, columns), _units(columns)
    cis, seeds = table.attrs.get("ci", {}), table.attrs.get("seeds", {})
    rows = []
    for name, row in table.iterrows():
        cells = []
        for col in table.columns:
            unit = units.get(col, "")
            text = _fmt(row[col], unit)
            if col in best and not pd.isna(row[col]) and np.isclose(row[col], best[col]):
                text = bold(text)
            if (name, col) in seeds and not pd.isna(row[col]):
                std, n = seeds[(name, col)]
                text += f" ± {_spread_text(std, unit)} ({n} seeds)"
            low, high, _ = cis.get((name, col), (np.nan, np.nan, 0))
            if not pd.isna(row[col]) and not pd.isna(low):
                text += f" [{_spread_text(low, unit)}, {_spread_text(high, unit)}]"
            cells.append(text)
        rows.append((f"{name} †" if is_baseline(str(name)) else str(name), cells))
    return rows


def table_html(table: pd.DataFrame, columns: tuple, is_baseline: Callable[[str], bool] = lambda _: False
               ) -> str:
    """The summary table as HTML: best per column in bold, arrows for the better direction."""
    if table.empty:
        return "<p><em>no results</em></p>"
    head = "".join(f"<th>{html.escape(_header(c, columns))}</th>" for c in table.columns)
    body = "".join(
        f"<tr><th>{html.escape(name)}</th>{''.join(f'<td>{c}</td>' for c in cells)}</tr>"
        for name, cells in _table_cells(table, columns, lambda t: f"<b>{t}</b>", is_baseline))
    return f"<table><thead><tr><th>series</th>{head}</tr></thead><tbody>{body}</tbody></table>"


def table_markdown(table: pd.DataFrame, columns: tuple,
                   is_baseline: Callable[[str], bool] = lambda _: False) -> str:
    """The summary table as a Markdown pipe table (best in bold)."""
    if table.empty:
        return "_no results_\n"
    lines = ["| series | " + " | ".join(_header(c, columns) for c in table.columns) + " |",
             "|---|" + "---:|" * len(table.columns)]
    for name, cells in _table_cells(table, columns, lambda t: f"**{t}**", is_baseline):
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def frame_html(frame: pd.DataFrame, text: bool = False) -> str:
    """A DataFrame as an HTML table (``text``: left-aligned cells, for non-numeric tables)."""
    return frame.to_html(index=False, border=0, na_rep="–", escape=True,
                         classes="text" if text else None)


def frame_markdown(frame: pd.DataFrame) -> str:
    """A DataFrame as a Markdown pipe table (no optional dependency)."""
    def cell(v: Any) -> str:
        text = "–" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v)
        return text.replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(map(str, frame.columns)) + " |",
             "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def paper_comparison(dataset: str, descriptor_table: pd.DataFrame, match_table: pd.DataFrame,
                     descriptor_names: Mapping[str, str] | None = None,
                     matcher_names: Mapping[str, str] | None = None,
                     reference: Mapping[str, Any] | None = None) -> pd.DataFrame | None:
    """The paper's published figures, each beside the rows of the paper's own method.

    A figure (see ``references/chen2018.toml``) names a ``method`` (registry name:
    ``triplet_cnn``, ``hks``, ``rf``) and optionally a ``matcher``; it is set beside every
    series here whose descriptor (or method) has that registry name and whose matcher
    matches, one row each (e.g. both triplet_cnn recipes), and nowhere else.
    ``descriptor_names``/``matcher_names`` map labels to registry names (default: the
    label itself). Returns ``None`` when the dataset is not one the paper used; columns:
    ``figure``, ``paper (%)``, ``here (%)``, ``series here``.
    """
    from shapebench.reports.figures import _base, matcher_of

    key = paper_key(dataset)
    reference = reference if reference is not None else load_reference()
    if key is None or key not in reference.get("datasets", {}):
        return None
    names = dict(descriptor_names or {})
    matchers = dict(matcher_names or {})

    def registry(label: str, mapping: Mapping[str, str]) -> str:
        return str(mapping.get(label, label))

    rows = []
    for fig in (f for f in reference.get("figures", []) if f["dataset"] == key):
        column = fig["column"]
        table = match_table if column in {c[1] for c in match_columns()} else descriptor_table
        picks = []
        for series in table.index:
            matcher = matcher_of(series)
            if matcher:  # "descriptor + matcher"
                ok = registry(_base(series), names) == fig["method"] and (
                    "matcher" not in fig or registry(_base(matcher), matchers) == fig["matcher"])
            else:  # a descriptor alone, or a method (rf, cn) in the correspondence table
                own = matchers if table is match_table else names
                ok = registry(_base(series), own) == fig["method"] and "matcher" not in fig
            if ok and column in table and not pd.isna(table.loc[series, column]):
                picks.append(series)
        for series in picks:
            rows.append({"figure": fig["label"], "paper (%)": float(fig["value"]),
                         "here (%)": 100 * float(table.loc[series, column]), "series here": series})
        if not picks:
            what = fig["method"] + (f" + {fig['matcher']}" if "matcher" in fig else "")
            rows.append({"figure": fig["label"], "paper (%)": float(fig["value"]), "here (%)": np.nan,
                         "series here": f"no {what} series in this run"})
    return pd.DataFrame(rows)


def paper_warnings(dataset: str, n_pairs: int, reference: Mapping[str, Any] | None = None) -> list[str]:
    """Why the run's numbers are not the paper's: fewer pairs, other protocol and data."""
    reference = reference if reference is not None else load_reference()
    info = reference.get("datasets", {}).get(paper_key(dataset) or "", {})
    out = []
    if info and n_pairs < int(info.get("pairs", 0)):
        out.append(f"Warning: this run evaluated {n_pairs} pair(s) of {dataset}; the paper's test set "
                   f"has {info['test_shapes']} shapes, i.e. {info['pairs']} pairs (the paper does "
                   "not list its pairs). Differences smaller than the confidence intervals in the "
                   "tables above say nothing.")
    return out + list(reference.get("protocol_notes", [])) + list(info.get("notes", []))


# -- figures -----------------------------------------------------------------------------
@dataclass
class Figure:
    path: Path
    caption: str


def _img_tag(fig: Figure) -> str:
    data = base64.b64encode(fig.path.read_bytes()).decode("ascii")
    alt = html.escape(fig.caption)
    return (f'<figure><img alt="{alt}" src="data:image/png;base64,{data}"/>'
            f"<figcaption>{alt}</figcaption></figure>")


def _md_img(fig: Figure, fig_dir: Path) -> str:
    rel = fig.path.relative_to(fig_dir).as_posix()
    alt = fig.caption.split(":")[0].replace("[", "(").replace("]", ")")
    svg = f" (SVG: `figures/{rel[:-4]}.svg`)" if fig.path.with_suffix(".svg").is_file() else ""
    return f"\n![{alt}](figures/{rel})\n\n_{fig.caption}_{svg}\n"


def _slug(text: str) -> str:
    """A file-name-safe form of a series or dataset name (``"hks + nn"`` -> ``"hks_nn"``)."""
    return re.sub(r"[^A-Za-z0-9.-]+", "_", text).strip("_") or "x"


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
    from matplotlib.colors import Normalize

    from shapebench.reports.figures import SIMILARITY_CMAP, similarity_scale, similarity_targets

    items = similarity_targets(art)[:2]
    norm = Normalize(0.0, similarity_scale(similarity_targets(art)))
    cmap = matplotlib.colormaps[SIMILARITY_CMAP]
    up, azimuth, offsets = _side_by_side([i["vertices"] for i in items], hint)
    meshes = []
    for item, offset in zip(items, offsets, strict=True):
        colours = cmap(norm(np.asarray(item["distances"], dtype=np.float64)))[:, :3]
        point = int(item["point"])  # mark the reference point (and its match) in yellow
        near = np.linalg.norm(item["vertices"] - item["vertices"][point], axis=1)
        colours[near <= np.partition(near, min(6, len(near) - 1))[min(6, len(near) - 1)]] = (1.0, 0.85, 0.0)
        shape = viewer.shape(item["vertices"], item["faces"])
        meshes.append({"shape": shape, "offset": offset.round(6).tolist(),
                       "c": viewer.colours(shape, colours)})
    viewer.add(_slug(dataset), {"title": f"similarity: {name} ({items[0]['name']} → "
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
    viewer.add(_slug(dataset), {"title": f"matches: {title}", "up": up,
                                "yaw": float(np.radians(azimuth)), "meshes": meshes, "lines": lines})


def _artifact_figures(inputs: ReportInputs, fig_dir: Path, palette: Any,
                      max_matches: int = 40, progress: Any = None, viewer: Any = None
                      ) -> dict[str, list[Figure]]:
    """Similarity-map and matches figures per dataset, from the cells' npz artifacts.

    Matches are drawn for every matcher and method cell (up to ``max_matches`` per run
    and dataset), a row for each of the cell's best, median and worst pair by mean
    geodesic error, labelled with its rank in ``pairs.parquet``; the 3D view gets the
    median pair.
    """
    from shapebench.reports.figures import (
        MAX_DRAWN_MATCHES,
        SIMILARITY_PERCENTILE,
        match_pairs,
        matches_figure,
        series_name,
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
        prefix = f"{_slug(run_name)}_" if inputs.several else ""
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
                                         stem=f"{prefix}similarity_{_slug(dataset)}", palette=palette,
                                         view_hint=view)
                where = f" ({run_name})" if inputs.several else ""
                if path is not None:
                    out.setdefault(dataset, []).append(Figure(path, (
                        f"Similarity maps on {dataset}{where}: distance in descriptor space to the "
                        "reference point (yellow dot; on other shapes its ground-truth match, drawn "
                        "only where that vertex is visible), from 0 (blue) to the "
                        f"{SIMILARITY_PERCENTILE:g}th percentile of the row's distances (red, "
                        "saturated beyond; the value is on each row's colourbar); front and back "
                        "view of each shape. The paper's Fig. 5.")))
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
                                      f"{prefix}matches_{_slug(dataset)}_{_slug(plain)}",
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


# -- assembly ----------------------------------------------------------------------------
def _template(name: str) -> Template:
    return Template(resources.files("shapebench.reports").joinpath("templates", name)
                    .read_text(encoding="utf-8"))


def _flatten(prefix: str, value: Any, out: dict[str, str]) -> None:
    """Leaves of a configuration by key path: ``descriptors[wks].params.k`` (list items
    that are tables are keyed by their ``label``, else ``name``, else position)."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        for i, item in enumerate(value):
            key = item.get("label") or item.get("name") or i
            _flatten(f"{prefix}[{key}]", item, out)
    else:
        out[prefix] = json.dumps(jsonable(value), sort_keys=True)


def config_differences(inputs: ReportInputs) -> pd.DataFrame:
    """Configuration entries that differ between the runs: one row per key path, one
    column per run ("–" where a run lacks that entry)."""
    flat = []
    for _, res in inputs.runs:
        out: dict[str, str] = {}
        _flatten("", res.meta.get("config") or {}, out)
        flat.append(out)
    keys = sorted(set().union(*flat))
    rows = [{"setting": k, **{name: f.get(k, "–") for (name, _), f in zip(inputs.runs, flat, strict=True)}}
            for k in keys if len({f.get(k) for f in flat}) > 1]
    return pd.DataFrame(rows)


def leaderboard(tables: Mapping[str, pd.DataFrame], columns: tuple) -> pd.DataFrame:
    """The best value of each series over all runs, per metric, with the run that gave it.

    ``tables`` maps a dataset to its summary table (series ``"run: label + matcher"``).
    Series of different runs that differ only in their parameters (``wks[k=30]``,
    ``wks[k=60]``) are one row. Columns: dataset, series, then one per metric with text
    ``"82.3 (b: wks[k=60])"``.
    """
    from shapebench.reports.figures import _base, matcher_of

    units = _units(columns)
    higher = {label: h for _, label, h, *_ in columns}
    rows = []
    for dataset, table in tables.items():
        if table.empty:
            continue
        keys = {name: _base(name) + (" + " + _base(matcher_of(name)) if matcher_of(name) else "")
                for name in table.index}
        for key in sorted(set(keys.values())):
            sub = table.loc[[n for n, k in keys.items() if k == key]]
            row: dict[str, Any] = {"dataset": dataset, "series": key}
            for col in table.columns:
                values = sub[col].dropna()
                if not len(values):
                    row[col] = "–"
                    continue
                best = values.idxmax() if higher.get(col, True) else values.idxmin()
                row[col] = f"{_fmt(values[best], units.get(col, ''))} ({best.split(' + ')[0]})"
            rows.append(row)
    return pd.DataFrame(rows)


def console_summary(run_dirs: Sequence[str | Path] | RunResults) -> str:
    """The report's two summary tables per dataset as plain text (for the end of ``run``).

    Descriptors (CMC, ROC) and correspondences (correct-match rates, mean error) are
    separate tables, so no cell is empty for want of a metric; a value the run lacks is
    "–". CMC and correct-match columns in %.
    """
    if isinstance(run_dirs, RunResults):
        scores = run_dirs.scores.assign(run="")
    else:
        scores = ReportInputs.load(run_dirs).tables()["scores"]
    blocks = []
    for dataset in sorted(set(scores["dataset"].dropna())):
        for title, columns, kind in (("descriptors", descriptor_columns(), "descriptor"),
                                     ("correspondences", match_columns(), "match")):
            table = summary_table(scores, dataset, columns, kind)
            if table.empty:
                continue
            units = _units(columns)
            text = pd.DataFrame({_header(c, columns): [_fmt(v, units.get(c, "")) for v in table[c]]
                                 for c in table.columns}, index=table.index)
            text.index.name = None
            blocks.append(f"{dataset}: {title}\n{text.to_string()}")
    return "\n\n".join(blocks) + ("\n" if blocks else "")


def _run_row(name: str, res: RunResults) -> dict[str, Any]:
    meta = res.meta
    machine = meta.get("machine") or {}
    return {"run": name, "path": str(res.path), "shapebench": meta.get("shapebench"),
            "git": (meta.get("git_commit") or "unknown")[:10], "seed": meta.get("seed"),
            "started": meta.get("started"), "finished": meta.get("finished") or "not finished",
            "wall s": meta.get("wall_seconds"), "jobs": meta.get("jobs"), "cores": machine.get("cores"),
            "GPU": machine.get("gpu") or "none", "python": machine.get("python"),
            "platform": machine.get("platform")}


class _Doc:
    """HTML and Markdown written side by side."""

    def __init__(self) -> None:
        self.html: list[str] = []
        self.md: list[str] = []

    def heading(self, level: int, text: str, anchor: str | None = None) -> None:
        ident = f' id="{anchor}"' if anchor else ""
        self.html.append(f"<h{level}{ident}>{html.escape(text)}</h{level}>")
        self.md.append(f"\n{'#' * level} {text}\n\n")

    def para(self, text: str, cls: str = "") -> None:
        attr = f' class="{cls}"' if cls else ""
        self.html.append(f"<p{attr}>{html.escape(text)}</p>")
        self.md.append(f"{text}\n\n")

    def details(self, summary: str, frame: pd.DataFrame) -> None:
        """A table folded away (``<details>``) in both documents."""
        self.html.append(f'<details class="pairs"><summary>{html.escape(summary)}</summary>'
                         f"{frame_html(frame)}</details>")
        self.md.append(f"<details><summary>{summary}</summary>\n\n{frame_markdown(frame)}\n"
                       "</details>\n\n")

    def frame(self, frame: pd.DataFrame, text: bool = False) -> None:
        self.html.append(frame_html(frame, text))
        self.md.append(frame_markdown(frame) + "\n")


def write_report(run_dirs: Sequence[str | Path], out_dir: str | Path, title: str = "shapebench report"
                 ) -> Path:
    """Write ``report.html``, ``report.md`` and ``figures/`` (PNG + SVG) into ``out_dir``.

    Parameters
    ----------
    run_dirs : paths of run directories (several are compared side by side: their series
        are prefixed with the run's name)
    out_dir : where the report goes (created)
    title : the report's title

    Returns
    -------
    Path of ``report.html``.
    """
    from shapebench import __version__
    from shapebench.reports.figures import (
        Palette,
        convergence_figure,
        curve_figure,
        is_baseline,
        load_fits,
        series_name,
        timing_table,
        timings_figure,
    )

    out_dir = Path(out_dir)
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    inputs = ReportInputs.load(run_dirs)
    t = inputs.tables()
    scores, curves, timings, errors, pairs = (t[k] for k in ("scores", "curves", "timings", "errors",
                                                              "pairs"))
    names = [series_name(r) for frame in (scores, curves, timings) for _, r in
             frame.drop_duplicates(["descriptor", "matcher", "run"]).iterrows()]
    palette = Palette(names, baselines=inputs.baselines, matchers=inputs.matchers,
                      runs=[n for n, _ in inputs.runs] if inputs.several else ())
    baseline = lambda name: is_baseline(name, inputs.baselines)  # noqa: E731
    datasets = sorted(set(scores["dataset"].dropna()) | set(curves["dataset"].dropna()))

    # ---- figures ------------------------------------------------------------------------
    curve_figs: list[Figure] = []
    from tqdm.auto import tqdm

    n_cells = sum(min(40, int((g["matcher"] != "-").sum())) + 1 for _, res in inputs.runs
                  for _, g in res.scores.drop_duplicates("cell_id").groupby("dataset"))
    progress = tqdm(total=5 + n_cells + 2, desc="report", unit="figure", leave=False, disable=None)
    for curve, normalization, caption in (
            ("cmc", None, "CMC curves: % of ground-truth points whose true match is among the k "
                          "nearest target vertices in descriptor space (the paper's Fig. 6)."),
            ("roc", None, "ROC curves of descriptor distances, log false positive axis "
                          "(chance dotted)."),
            ("geodesic_error", _GD, "Correspondence quality: % of matches within a geodesic radius, "
                                    "errors ÷ the target's geodesic diameter (the paper's Figs. 7-8)."),
            ("geodesic_error", "sqrt_area", "Correspondence quality with errors ÷ √area of the target."),
            ("geodesic_error_sym", _GD, "Symmetry-aware correspondence quality (the better of the map "
                                        "and its left-right flip per pair), ÷ geodesic diameter.")):
        progress.update(1)
        path = curve_figure(curves, curve, fig_dir, palette, normalization=normalization,
                            pairs=pairs)
        if path:
            if curve in ("cmc", "geodesic_error"):
                caption += (" Error bars: 95% bootstrap CI over pairs where per-pair values are "
                            "stored (CMC@1/10/50, ≤0.25).")
            styles = (" Colour: descriptor; line style: run (" + ", ".join(
                f"{RUN_STYLE_TEXT.get(str(st), 'custom')}: {r}" for r, st in palette.runs.items())
                + "); baselines thinner." if palette.runs else " Baselines dashed.")
            markers = (f" Markers: matcher ({palette.marker_legend()})."
                       if curve.startswith("geodesic") and palette.markers else "")
            curve_figs.append(Figure(path, caption + " One panel per dataset." + styles + markers))
    from shapebench.reports.viewer import VIEWER_CSS, ViewerData, viewer_block, viewer_data_script

    viewer = ViewerData()
    per_dataset = _artifact_figures(inputs, fig_dir, palette, progress=progress, viewer=viewer)
    fits: list[tuple[str, dict]] = []
    for run_name, res in inputs.runs:
        for label, info in load_fits(res.path):
            fits.append((f"{run_name}: {label}" if inputs.several else label, info))
    fit_colours = {name: palette.colour((f"{name.split(': ')[0]}: " if inputs.several else "")
                                        + str(info.get("descriptor"))) for name, info in fits}
    conv = convergence_figure(fits, fig_dir, colours=fit_colours) if fits else None
    progress.update(1)
    tim = timings_figure(timings, fig_dir, palette) if len(timings) else None
    progress.update(1)
    progress.close()

    # ---- document -----------------------------------------------------------------------
    doc = _Doc()
    doc.heading(2, SECTIONS[0][1], "runs")
    runs_table = pd.DataFrame([_run_row(name, res) for name, res in inputs.runs]).set_index("run").T
    runs_table.columns.name = None
    doc.frame(runs_table.rename_axis("setting").reset_index(), text=True)
    if inputs.several:
        diff = config_differences(inputs)
        doc.heading(3, "Configuration differences between the runs")
        if len(diff):
            doc.frame(diff, text=True)
        else:
            doc.para("The runs have the same configuration.")
    for name, res in inputs.runs:
        cfg = json.dumps(jsonable(res.meta.get("config") or {}), indent=2)
        machine = json.dumps(jsonable(res.meta.get("machine") or {}), indent=2)
        doc.html.append(f"<details><summary>configuration of {html.escape(name)}</summary><pre>"
                        f"{html.escape(cfg)}</pre></details><details><summary>machine of "
                        f"{html.escape(name)}</summary><pre>{html.escape(machine)}</pre></details>")
        doc.md.append(f"<details><summary>configuration of {name}</summary>\n\n```json\n{cfg}\n```\n"
                      f"\n</details>\n\n<details><summary>machine of {name}</summary>\n\n```json\n"
                      f"{machine}\n```\n\n</details>\n\n")

    doc.heading(2, SECTIONS[1][1], "summary")
    doc.para("Means over each cell's evaluated pairs. CMC and correct-match columns in %; ROC AUC, "
             "EER and mean error as fractions. Best per column in bold; ↑ higher is better, ↓ lower "
             "is better; † marks baselines. Correspondence columns: % of matches within that "
             "geodesic error, errors divided by the target's geodesic diameter; 'sym' is "
             "symmetry-aware. " + CI_NOTE.replace("'–' where", "No bracket where")
             + " Where a series has several seeds, ± is the standard deviation over seeds.", "note")
    all_tables: dict[str, dict[str, pd.DataFrame]] = {"descriptor": {}, "match": {}}
    for dataset in datasets:
        sub = scores[scores["dataset"] == dataset]
        solvers = sorted({s for v in sub.get("geodesic_solver", pd.Series(dtype=str)).dropna()
                          for s in str(v).split(", ") if s})
        n_pairs = pairs[pairs["dataset"] == dataset][["source", "target"]].drop_duplicates()
        doc.heading(3, dataset, f"summary-{_slug(dataset)}")
        doc.para(f"{len(n_pairs)} evaluated pair(s); geodesic solver: {', '.join(solvers) or 'n/a'}.",
                 "note")
        dtab = attach_cis(summary_table(scores, dataset, descriptor_columns(), "descriptor"), pairs,
                          dataset, descriptor_columns(), "descriptor")
        mtab = attach_cis(summary_table(scores, dataset, match_columns(), "match"), pairs, dataset,
                          match_columns(), "match")
        for heading, tab, columns, kind in (("Descriptors", dtab, descriptor_columns(), "descriptor"),
                                            ("Correspondence", mtab, match_columns(), "match")):
            doc.heading(4, heading)
            doc.html.append(table_html(tab, columns, baseline))
            doc.md.append(table_markdown(tab, columns, baseline) + "\n")
            per_pair = pairs_table(pairs, dataset, kind)
            if len(per_pair):
                doc.details(f"per-pair values ({heading.lower()}, {dataset}): {len(per_pair)} rows, "
                            "worst pair first", per_pair.round(4))
        all_tables["descriptor"][dataset], all_tables["match"][dataset] = dtab, mtab
        paper = paper_comparison(dataset, dtab, mtab, inputs.descriptor_names,
                                 {**inputs.matchers, **inputs.method_names})
        if paper is not None:
            doc.heading(4, f"Beside the paper ({paper_key(dataset)})", f"paper-{_slug(dataset)}")
            doc.para("The paper's numbers (from shapebench/reports/references/chen2018.toml) set "
                     "only beside the rows of the paper's method (triplet_cnn, each recipe) and its "
                     "baselines HKS and RF.", "note")
            shown = paper.assign(**{"paper (%)": paper["paper (%)"].map(lambda v: f"{v:g}"),
                                    "here (%)": paper["here (%)"].map(
                                        lambda v: "–" if pd.isna(v) else f"{v:.1f}")})
            doc.frame(shown, text=True)
            notes = paper_warnings(dataset, len(n_pairs))
            doc.para("Protocol differences:")
            doc.html.append("<ul>" + "".join(
                (f'<li class="warning">{html.escape(n)}</li>' if n.startswith("Warning") else
                 f"<li>{html.escape(n)}</li>") for n in notes) + "</ul>")
            doc.md.append("".join(f"- {'**' + n + '**' if n.startswith('Warning') else n}\n"
                                  for n in notes) + "\n")

    if inputs.several:
        doc.heading(3, "Leaderboard across the runs", "leaderboard")
        doc.para("Best value of each descriptor (and matcher) over all runs, per dataset and "
                 "metric, with the run and parameters that gave it.", "note")
        for kind, columns, heading in (("descriptor", descriptor_columns(), "Descriptors"),
                                       ("match", match_columns(), "Correspondence")):
            board = leaderboard(all_tables[kind], columns)
            if len(board):
                doc.heading(4, heading)
                doc.frame(board.rename(columns={c: _header(c, columns) for c in board.columns}),
                          text=True)

    doc.heading(2, SECTIONS[2][1], "figures")
    doc.heading(3, "Curves")
    doc.html.append('<div class="figure-grid">' + "".join(_img_tag(f) for f in curve_figs) + "</div>")
    doc.md.extend(_md_img(f, fig_dir) for f in curve_figs)
    for dataset, items in sorted(per_dataset.items()):
        doc.heading(3, f"{dataset}: similarity maps and matches", f"meshes-{_slug(dataset)}")
        sims = [f for f in items if f.path.parent.name == "similarity"]
        matches = [f for f in items if f.path.parent.name == "matches"]
        doc.html.extend(_img_tag(f) for f in sims)
        if matches:
            doc.html.append('<div class="figure-grid">' + "".join(_img_tag(f) for f in matches)
                            + "</div>")
        doc.md.extend(_md_img(f, fig_dir) for f in sims + matches)
        if viewer.views.get(_slug(dataset)):
            doc.html.append(viewer_block(_slug(dataset), (
                f"Interactive 3D view of {dataset} (this HTML file only): the similarity maps "
                "(reference and first other shape, same colour scale as above, the point in "
                "yellow) and the matches of each series's median pair (green: good, red: not). Meshes above "
                f"{viewer.max_faces} faces are decimated for the page.")))
            doc.md.append("\n_An interactive 3D view of these figures is in report.html._\n\n")
    doc.heading(3, "Training convergence", "training")
    if conv:
        fig = Figure(conv, "Training convergence of the learned descriptors (the paper's Fig. 4): "
                           "losses (training solid, validation dotted) and validation metrics, from "
                           "models/*/fit.json.")
        doc.html.append(_img_tag(fig))
        doc.md.append(_md_img(fig, fig_dir))
    else:
        doc.para("No learned descriptor with a training history in these runs.")

    doc.heading(2, SECTIONS[3][1], "timings")
    if tim:
        fig = Figure(tim, "Seconds per stage and series, summed over each cell's pairs; a fit "
                          "counted once per fitted descriptor, shared per-shape work (spectrum, "
                          "geodesics; where the run recorded it per shape) once per shape under "
                          "'shared'. CPU wall clock, and GPU time by CUDA events (hatched) where a "
                          "GPU was used.")
        doc.html.append(_img_tag(fig))
        doc.md.append(_md_img(fig, fig_dir))
        table = timing_table(timings)
        wide = table.pivot_table(index=["dataset", "series", "device"], columns="stage",
                                 values="seconds", aggfunc="sum").round(3).reset_index()
        wide.columns.name = None
        doc.frame(wide)
    else:
        doc.para("No timings recorded.")

    doc.heading(2, SECTIONS[4][1], "errors")
    if len(errors):
        et = errors.assign(series=errors.apply(series_name, axis=1),
                           message=errors["message"].astype(str).str.slice(0, 300))
        doc.frame(et[["dataset", "series", "stage", "error_type", "message"]], text=True)
    else:
        doc.para("No cell failed.")

    # ---- write --------------------------------------------------------------------------
    run_list = ", ".join(str(res.path) for _, res in inputs.runs)
    subtitle = (f"{len(inputs.runs)} run(s): {', '.join(n for n, _ in inputs.runs)}; "
                f"{len(datasets)} dataset(s): {', '.join(datasets) or 'none'}")
    footer = (f"Generated by shapebench {__version__} on {datetime.now(UTC).isoformat(timespec='seconds')}"
              f" from {run_list}. The report reads the runs' results; it recomputes nothing.")
    toc_items = "".join(f'<li><a href="#{a}">{html.escape(t)}</a></li>' for a, t in SECTIONS)
    toc = f'<nav class="toc"><strong>Contents</strong><ul>{toc_items}</ul></nav>'
    body = "\n".join(doc.html)
    if viewer.views:  # the scenes and the viewer's code, once, after every viewer block
        body += f"\n<style>{VIEWER_CSS}</style>\n" + viewer_data_script(viewer.payload())
    page = _template("report.html").substitute(
        title=html.escape(title), subtitle=html.escape(subtitle), version=html.escape(__version__),
        toc=toc, body=body, footer=html.escape(footer))
    markdown = _template("report.md").substitute(title=title, subtitle=subtitle,
                                                 body="".join(doc.md), footer=footer)
    html_path = out_dir / "report.html"
    html_path.write_text(page, encoding="utf-8")
    (out_dir / "report.md").write_text(markdown, encoding="utf-8")
    logger.info("report written to %s", html_path)
    return html_path
