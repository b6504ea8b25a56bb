"""HTML and Markdown comparison reports from one or more run directories.

The report only *reads* results (``RUN_DIR/*.parquet``, ``run.json``, the cells'
``similarity.npz``/``matches.npz`` and ``models/*/fit.json``); it never recomputes.
The HTML file is self-contained (figures embedded as base64 PNG, CSS inline, no
external link) and opens offline; the Markdown file links the PNGs in ``figures/``
(SVG versions beside them). Both are filled in from ``templates/report.html`` and
``templates/report.md`` (:class:`string.Template`).

Sections: Runs (configuration and machine), Summary (one table of descriptor metrics
and one of correspondence metrics per dataset; beside the paper for FAUST/SCAPE/TOSCA and
beside the field's published results for its benchmarks), Figures (curves, similarity
maps, matches, training), Timings, Errors, Not included (every planned cell the tables
leave out, and why).

The work is split by concern: :mod:`~shapebench.reports.inputs` (what the runs hold),
:mod:`~shapebench.reports.tables`, :mod:`~shapebench.reports.paper` and
:mod:`~shapebench.reports.published` (tables), :mod:`~shapebench.reports.figures`,
:mod:`~shapebench.reports.run_figures` and :mod:`~shapebench.reports.mesh_sections`
(figures), :mod:`~shapebench.reports.document` (writing); this module assembles them.
"""

from __future__ import annotations

import html
import json
import logging
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd

from shapebench.geometry.jsonable import jsonable
from shapebench.reports.document import RUN_STYLE_TEXT, SECTIONS, Doc, Figure, slug, template
from shapebench.reports.inputs import (
    ReportInputs,
    config_differences,
    differing_params,
    omissions,
    run_names,
    run_row,
)
from shapebench.reports.paper import load_reference, paper_comparison, paper_key, paper_warnings
from shapebench.reports.stats import CI_NOTE
from shapebench.reports.tables import (
    DESCRIPTOR_COLUMNS,
    MATCH_COLUMNS,
    attach_cis,
    console_summary,
    decimals_text,
    descriptor_columns,
    frame_html,
    frame_markdown,
    leaderboard,
    match_columns,
    pairs_table,
    protocol_table,
    summary_table,
    table_html,
    table_markdown,
)
from shapebench.reports.tables import header as _header

logger = logging.getLogger(__name__)

__all__ = ["DESCRIPTOR_COLUMNS", "MATCH_COLUMNS", "ReportInputs", "attach_cis", "config_differences",
           "console_summary", "descriptor_columns", "differing_params", "frame_html",
           "frame_markdown", "leaderboard", "load_reference", "match_columns", "omissions",
           "pairs_table", "paper_comparison", "paper_key", "paper_warnings", "run_names",
           "summary_table", "table_html", "table_markdown", "write_report"]

def _curve_figures(inputs: ReportInputs, curves: pd.DataFrame, pairs: pd.DataFrame, fig_dir: Path,
                   palette, progress) -> list[Figure]:
    """The curve figures every registered metric declares (``MetricInfo.curves``, plugins
    included), in declaration order, those the runs have rows of."""
    from shapebench.evaluation.metrics import report_curves
    from shapebench.reports import figures

    out = []
    for spec in report_curves():
        progress.update(1)
        path = figures.curve_figure(curves, spec.curve, fig_dir, palette,
                                    normalization=spec.normalization, pairs=pairs)
        if not path:
            continue
        caption = spec.caption or f"{spec.title} curves."
        if spec.pair_points:
            caption += (" Error bars: 95% bootstrap CI over pairs where per-pair values are "
                        f"stored ({spec.pair_points}...), side by side.")
        styles = (" Colour: descriptor; line style: run (" + ", ".join(
            f"{RUN_STYLE_TEXT.get(str(st), 'custom')}: {r}" for r, st in palette.runs.items())
            + "); baselines thinner." if palette.runs else " Baselines dashed.")
        markers = (f" Markers: matcher ({palette.marker_legend()})."
                   if palette.markers and curves.loc[curves["curve"] == spec.curve, "matcher"].ne("-").any()
                   else "")
        panels = (" One panel per dataset; above "
                  f"{figures.MAX_SERIES_PER_PANEL} series, one per matcher (end-to-end methods "
                  "together) or per descriptor, the legend once.")
        out.append(Figure(path, caption + panels + styles + markers))
    return out


def _runs_section(doc: Doc, inputs: ReportInputs) -> None:
    doc.heading(2, SECTIONS[0][1], "runs")
    runs_table = pd.DataFrame([run_row(name, res) for name, res in inputs.runs]).set_index("run").T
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


def _paper_block(doc: Doc, inputs: ReportInputs, dataset: str, dtab, mtab, n_pairs: int) -> None:
    name = inputs.dataset_names.get(dataset) or None
    paper = paper_comparison(dataset, dtab, mtab, inputs.descriptor_names,
                             {**inputs.matchers, **inputs.method_names}, dataset_name=name)
    if paper is None:
        return
    doc.heading(4, f"Beside the paper ({paper_key(dataset, name)})", f"paper-{slug(dataset)}")
    doc.para("The paper's numbers (the chen2018 rows of shapebench/reports/references/"
             "published.toml) set only beside the rows of the paper's method (triplet_cnn, each "
             "recipe) and its baselines HKS and RF.", "note")
    shown = paper.assign(**{"paper (%)": paper["paper (%)"].map(lambda v: f"{v:g}"),
                            "here (%)": paper["here (%)"].map(
                                lambda v: "–" if pd.isna(v) else f"{v:.1f}")})
    doc.frame(shown, text=True)
    doc.para("Protocol differences:")
    doc.items(paper_warnings(dataset, n_pairs))


def _published_block(doc: Doc, inputs: ReportInputs, scores: pd.DataFrame, dataset: str,
                     table: pd.DataFrame) -> None:
    """The field's published rows of this dataset's benchmark(s), ranked with ours."""
    from shapebench.reports.figures import series_name
    from shapebench.reports.published import (
        FILE_METHODS,
        benchmarks_of,
        field_benchmarks,
        our_mean_errors,
        published_beside,
        series_supervision,
    )

    name = inputs.dataset_names.get(dataset, dataset)
    for benchmark in (b for b in benchmarks_of(name) if b in field_benchmarks()):
        if not (table["benchmark"] == benchmark).any():
            continue
        ours = our_mean_errors(scores, dataset, series_name)
        external = {label for label, method in inputs.method_names.items()
                    if method in FILE_METHODS}
        supervision = series_supervision(list(ours["series"]), inputs.learned,
                                         set(inputs.method_names), external)
        beside = published_beside(benchmark, ours, supervision, table)
        doc.heading(4, f"Beside the field's published results ({benchmark})",
                    f"published-{slug(dataset)}-{benchmark}")
        protocols = ", ".join(sorted(set(ours["protocol"]))) or "none (no mean error here)"
        doc.para(f"Mean geodesic error x100, lower first: this report's correspondence rows of "
                 f"{dataset} (protocol: {protocols}) ranked with the published rows of "
                 f"{benchmark} (shapebench/reports/references/published.toml). Every published "
                 "row is marked, per protocol of ours, 'same protocol' or 'differs:' with the "
                 "facts that differ (an unknown fact differs; test-time adaptation is named); its "
                 "grade: [P] the method's own code, log or paper, [Q] a later paper quoting it, "
                 "[N] unverified. Supervision: ours are supervised where the descriptor learns "
                 "from ground truth or the method is end-to-end; unknown for maps read from "
                 "files (another codebase's).", "note")
        shown = beside.assign(**{"value (x100)": beside["value (x100)"].map(lambda v: f"{v:.2f}"),
                                 "±": beside["±"].map(lambda v: "" if pd.isna(v) else f"{v:g}")})
        doc.frame(shown, text=True)


def _field_block(doc: Doc, inputs: ReportInputs, scores: pd.DataFrame,
                 datasets: list[str]) -> None:
    """The field's table, when the runs score field benchmarks: benchmarks as columns."""
    from shapebench.reports.figures import series_name
    from shapebench.reports.published import (
        FILE_METHODS,
        field_benchmarks,
        field_table,
        our_mean_errors,
        series_supervision,
    )

    columns = {label: (inputs.dataset_names.get(label, label),
                       inputs.dataset_train.get(label) or inputs.dataset_names.get(label, label))
               for label in datasets if inputs.dataset_names.get(label) in field_benchmarks()}
    if not columns:
        return
    order = field_benchmarks()  # the records' column order, whatever the configs' order
    columns = dict(sorted(columns.items(), key=lambda item: order.index(item[1][0])))
    series = sorted({s for label in columns
                     for s in our_mean_errors(scores, label, series_name)["series"]})
    external = {label for label, method in inputs.method_names.items() if method in FILE_METHODS}
    supervision = series_supervision(series, inputs.learned, set(inputs.method_names), external)
    frame = field_table(scores, columns, series_name, supervision=supervision)
    if frame.empty:
        return
    doc.heading(3, "The field's table", "field-table")
    heads = ", ".join(f"{label} = {b}" + (f" trained on {t}" if t != b else "")
                      for label, (b, t) in columns.items())
    doc.para("Mean geodesic error x100 (÷ √area of the shape the map lands on, under each "
             "row's protocol), lower is better; benchmarks as columns (" + heads + "), "
             "pipelines as rows. Ours: mean ± standard deviation over seeds ('the same in N "
             "seeds' where every seed gave one value: a seed-free pipeline), one row per "
             "protocol ([ulrssm], [attentivefmaps], [shapebench]: the harness's own); one "
             "pipeline's runs share a row (the runs column) unless two give the same column. "
             "Published cells are marked [their protocol; grade] (? where the source does "
             "not state it; grade [P] the method's own code, log or paper, [Q] a later paper "
             "quoting it, [N] unverified): read a published cell beside our row of the same "
             "protocol only.", "note")
    doc.frame(frame, text=True)


def _summary_section(doc: Doc, inputs: ReportInputs, scores: pd.DataFrame, pairs: pd.DataFrame,
                     datasets: list[str], baseline) -> None:
    from shapebench.reports.published import load_published

    doc.heading(2, SECTIONS[1][1], "summary")
    if not datasets:
        planned = sum(len(res.meta.get("cells") or []) for _, res in inputs.runs)
        doc.para(f"No results: no cell of {'these runs' if inputs.several else 'this run'} "
                 f"finished ({planned} planned); 'Not included' below lists them.", "warning")
        return
    doc.para("Means over each cell's evaluated pairs. CMC and correct-match columns in %; ROC AUC, "
             "EER and mean error as fractions. Best per column in bold; ↑ higher is better, ↓ lower "
             "is better; † marks baselines. Correspondence columns: % of matches within that "
             "geodesic error and the mean error, each header naming its normalisation (÷diam: "
             "the target's geodesic diameter, ÷√area: the square root of its area); 'sym' is "
             "symmetry-aware. " + CI_NOTE.replace("'–' where", "No bracket where")
             + " Where a series has several seeds, ± is the standard deviation over seeds.", "note")
    _field_block(doc, inputs, scores, datasets)
    published = load_published()
    all_tables: dict[str, dict[str, pd.DataFrame]] = {"descriptor": {}, "match": {}}
    for dataset in datasets:
        sub = scores[scores["dataset"] == dataset]
        solvers = sorted({s for v in sub.get("geodesic_solver", pd.Series(dtype=str)).dropna()
                          for s in str(v).split(", ") if s})
        n_pairs = pairs[pairs["dataset"] == dataset][["source", "target"]].drop_duplicates()
        doc.heading(3, dataset, f"summary-{slug(dataset)}")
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
        by_protocol = protocol_table(scores, dataset)
        if len(by_protocol):
            doc.heading(4, "Mean error by protocol (x100)", f"protocols-{slug(dataset)}")
            doc.para("The same maps scored under each named protocol of the run "
                     "(shapebench.evaluation.protocols; the columns above are the harness's own protocol, "
                     "shapebench): mean geodesic error x100, each protocol's normalisation.", "note")
            doc.frame(decimals_text(by_protocol), text=True)
        all_tables["descriptor"][dataset], all_tables["match"][dataset] = dtab, mtab
        _paper_block(doc, inputs, dataset, dtab, mtab, len(n_pairs))
        _published_block(doc, inputs, scores, dataset, published)

    if inputs.several:
        doc.heading(3, "Leaderboard across the runs", "leaderboard")
        doc.para("Best value of each descriptor (and matcher) over all runs, per dataset and "
                 "metric, with the run and parameters that gave it. The field's published "
                 "results are ranked with the runs' mean errors in each benchmark's "
                 "'Beside the field's published results' table above, each marked.", "note")
        for kind, columns, heading in (("descriptor", descriptor_columns(), "Descriptors"),
                                       ("match", match_columns(), "Correspondence")):
            board = leaderboard(all_tables[kind], columns)
            if len(board):
                doc.heading(4, heading)
                doc.frame(board.rename(columns={c: _header(c, columns) for c in board.columns}),
                          text=True)


def _figures_section(doc: Doc, inputs: ReportInputs, fig_dir: Path, curve_figs: list[Figure],
                     per_dataset: dict[str, list[Figure]], viewer, conv: Path | None,
                     fits: list[tuple[str, dict]] | None = None) -> None:
    from shapebench.reports.viewer import viewer_block

    doc.heading(2, SECTIONS[2][1], "figures")
    doc.heading(3, "Curves")
    if not curve_figs:
        doc.para("No curves recorded.")
    for fig in curve_figs:
        doc.figure(fig, fig_dir)
    for dataset, items in sorted(per_dataset.items()):
        doc.heading(3, f"{dataset}: similarity maps and matches", f"meshes-{slug(dataset)}")
        sims = [f for f in items if f.path.parent.name == "similarity"]
        matches = [f for f in items if f.path.parent.name == "matches"]
        for fig in sims + matches:
            doc.figure(fig, fig_dir)
        if viewer.views.get(slug(dataset)):
            doc.html.append(viewer_block(slug(dataset), (
                f"Interactive 3D view of {dataset} (this HTML file only): the similarity maps "
                "(reference and first other shape, same colour scale as above, the point in "
                "yellow) and the matches of each series's median pair (green: good, red: not). Meshes above "
                f"{viewer.max_faces} faces are decimated for the page.")))
            doc.md.append("\n_An interactive 3D view of these figures is in report.html._\n\n")
    doc.heading(3, "Training convergence", "training")
    if conv:
        doc.figure(Figure(conv, "Training convergence of the learned descriptors (the paper's Fig. 4): "
                                "losses (training solid, validation dotted) and validation metrics, "
                                "from models/*/fit.json."), fig_dir)
    else:
        doc.para("No learned descriptor with a training history in these runs.")
    if fits:
        from shapebench.reports.run_figures import fits_table

        doc.para("Each fit: its steps, what stopped it (a fit with stop = 'converged' stops "
                 "when its validation geodesic error changed by under 0.5 % over the last 20 % "
                 "of its steps, after two learning-rate decays; a ceiling reached first is "
                 "'no'), its wall and CPU minutes, and the machine's load average at its "
                 "validations.", "note")
        doc.frame(fits_table(fits), text=True)


def _timings_section(doc: Doc, timings: pd.DataFrame, fig_dir: Path, tim: Path | None) -> None:
    from shapebench.reports.figures import timing_table

    doc.heading(2, SECTIONS[3][1], "timings")
    if not tim:
        doc.para("No timings recorded.")
        return
    doc.figure(Figure(tim, "Seconds per stage and series, summed over each cell's pairs; each "
                           "fit (one per seed) counted once, however many cells use it; shared "
                           "per-shape work (spectrum, descriptors, geodesics; where the run "
                           "recorded it per shape) once per shape (a descriptor once per shape "
                           "and seed) under 'shared'; the map shards' wall clock, which holds "
                           "their matching, a dashed tick. CPU wall clock, and GPU time by CUDA "
                           "events (hatched) where a GPU was used."), fig_dir)
    table = timing_table(timings)
    wide = table.pivot_table(index=["dataset", "series", "device"], columns="stage",
                             values="seconds", aggfunc="sum").round(3).reset_index()
    wide.columns.name = None
    doc.frame(wide)


def _errors_section(doc: Doc, errors: pd.DataFrame) -> None:
    from shapebench.reports.figures import series_name

    doc.heading(2, SECTIONS[4][1], "errors")
    if len(errors):
        et = errors.assign(series=errors.apply(series_name, axis=1),
                           message=errors["message"].astype(str).str.slice(0, 300))
        doc.frame(et[["dataset", "series", "stage", "error_type", "message"]], text=True)
    else:
        doc.para("No cell failed.")


def _omitted_section(doc: Doc, inputs: ReportInputs) -> None:
    doc.heading(2, SECTIONS[5][1], "omitted")
    left = omissions(inputs)
    if left.empty:
        doc.para("Every planned cell of the runs is in the tables above.")
        return
    counts = left["reason"].str.split(" ").str[0].value_counts()
    doc.para(f"{len(left)} planned cell(s) are not (or not fully) in the tables above: "
             + ", ".join(f"{n} {reason}" for reason, n in counts.items())
             + ". Corrupt: a file does not match its checksum (a re-run recomputes it); "
             "unfinished: planned but never finished; failed: the cell recorded an error "
             "(see Errors).", "warning")
    frame = left if inputs.several else left.drop(columns="run")
    doc.frame(frame, text=True)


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
    from shapebench.geometry.bars import bar
    from shapebench.reports import figures
    from shapebench.reports.mesh_sections import mesh_figures
    from shapebench.reports.render import render_pool
    from shapebench.reports.viewer import VIEWER_CSS, ViewerData, viewer_data_script

    out_dir = Path(out_dir)
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    inputs = ReportInputs.load(run_dirs)
    t = inputs.tables()
    scores, curves, timings, errors, pairs = (t[k] for k in ("scores", "curves", "timings", "errors",
                                                              "pairs"))
    names = [figures.series_name(r) for frame in (scores, curves, timings) for _, r in
             frame.drop_duplicates(["descriptor", "matcher", "run"]).iterrows()]
    palette = figures.Palette(names, baselines=inputs.baselines, matchers=inputs.matchers,
                              runs=[n for n, _ in inputs.runs] if inputs.several else ())
    baseline = lambda name: figures.is_baseline(name, inputs.baselines)  # noqa: E731
    datasets = sorted(set(scores["dataset"].dropna()) | set(curves["dataset"].dropna()))

    n_cells = sum(min(40, int((g["matcher"] != "-").sum())) + 1 for _, res in inputs.runs
                  for _, g in res.scores.drop_duplicates("cell_id").groupby("dataset"))
    from shapebench.evaluation.metrics import report_curves

    progress = bar(total=len(report_curves()) + n_cells + 2, desc="report", unit="figure",
                   leave=False)
    # figures are drawn to files by forked child processes (render_pool) while the next is built
    with render_pool():
        curve_figs = _curve_figures(inputs, curves, pairs, fig_dir, palette, progress)
        viewer = ViewerData()
        per_dataset = mesh_figures(inputs, fig_dir, palette, progress=progress, viewer=viewer)
        fits: list[tuple[str, dict]] = []
        for run_name, res in inputs.runs:
            for label, info in figures.load_fits(res.path):
                fits.append((f"{run_name}: {label}" if inputs.several else label, info))
        fit_colours = {name: palette.colour((f"{name.split(': ')[0]}: " if inputs.several else "")
                                            + str(info.get("descriptor"))) for name, info in fits}
        conv = figures.convergence_figure(fits, fig_dir, colours=fit_colours) if fits else None
        progress.update(1)
        tim = figures.timings_figure(timings, fig_dir, palette) if len(timings) else None
        progress.update(1)
        progress.close()

    doc = Doc()
    _runs_section(doc, inputs)
    _summary_section(doc, inputs, scores, pairs, datasets, baseline)
    _figures_section(doc, inputs, fig_dir, curve_figs, per_dataset, viewer, conv, fits)
    _timings_section(doc, timings, fig_dir, tim)
    _errors_section(doc, errors)
    _omitted_section(doc, inputs)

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
    page = template("report.html").substitute(
        title=html.escape(title), subtitle=html.escape(subtitle), version=html.escape(__version__),
        toc=toc, body=body, footer=html.escape(footer))
    markdown = template("report.md").substitute(title=title, subtitle=subtitle,
                                                body="".join(doc.md), footer=footer)
    html_path = out_dir / "report.html"
    html_path.write_text(page, encoding="utf-8")
    (out_dir / "report.md").write_text(markdown, encoding="utf-8")
    logger.info("report written to %s", html_path)
    return html_path
