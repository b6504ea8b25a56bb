"""What a loader would load from a folder, before anything is computed.

:func:`inspect_dataset` looks at a data folder the way a loader would (the same
options), and reports what a user needs to get a new dataset right in one try: the mesh
folders and formats, where the ground truth is and what kind it is, the ``.vts`` row
counts (template size) and the index base the files themselves show, then, from the
loaded dataset, templates, groups, splits (empty ones flagged), pairs, and meshes that
are non-manifold or disconnected. It reads files only: no descriptor, spectrum or
geodesic is computed. A load that fails is reported, not raised, next to what the files
show, so the message and the evidence come together.

``shapebench datasets inspect ROOT [--loader NAME] [-o key=value ...]`` prints it.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from shapebench.datasets.base import DatasetError
from shapebench.datasets.layout import LAYOUT_OPTIONS, resolve_layout
from shapebench.datasets.registry import data_root, get_entry, load_dataset, locate_dataset
from shapebench.datasets.vts import read_int_lines

logger = logging.getLogger(__name__)


def _vts_scan(gt_dir: Path, names: list[str]) -> dict[str, Any]:
    """Row counts and raw index range of the ``.vts`` files of ``names`` in ``gt_dir``."""
    files = sorted(p for p in gt_dir.glob("*.vts") if not p.name.endswith(".sym.vts"))
    sample_files = [p.name for p in files if p.stem.endswith("sampleID")]
    by_name = {p.stem: p for p in files}
    lengths: dict[int, int] = {}
    lo, hi, zero, missing = None, None, False, []
    for name in names:
        path = by_name.get(name)
        if path is None and "/" in name and (gt_dir / f"{name}.vts").is_file():
            path = gt_dir / f"{name}.vts"  # per-class folders (DT4D-H): corres/CLASS/NAME.vts
            files.append(path)
        if path is None:
            missing.append(name)
            continue
        try:
            raw = read_int_lines(path)
        except DatasetError as exc:
            return {"error": str(exc)}
        lengths[int(raw.size)] = lengths.get(int(raw.size), 0) + 1
        present = raw[raw != -1]
        if present.size:
            lo = int(present.min()) if lo is None else min(lo, int(present.min()))
            hi = int(present.max()) if hi is None else max(hi, int(present.max()))
            zero = zero or bool((present == 0).any())
    if lo is None:
        base = "unknown (no indices)"
    elif zero:
        base = "0 (a 0 appears)"
    else:
        base = "1 (no 0 in any file)" if lo >= 1 else "unknown"
    sym_files = len(list(gt_dir.glob("*.sym.vts"))) + sum(
        (gt_dir / f"{n}.sym.vts").is_file() for n in names if "/" in n)
    return {"folder": str(gt_dir), "files": len(files) - len(sample_files),
            "sym_files": sym_files, "sample_files": sample_files,
            "rows": {str(k): v for k, v in sorted(lengths.items())}, "index_min": lo,
            "index_max": hi, "index_base_found": base, "missing": missing}


def _mesh_checks(dataset) -> dict[str, list[str]]:
    """Shapes with non-manifold edges or several connected components."""
    from shapebench.geometry.validate import validate_mesh

    nonmanifold, disconnected = [], []
    for record in dataset:
        report = validate_mesh(record.shape, strict=False)
        if report.n_nonmanifold_edges:
            n = report.n_nonmanifold_edges
            nonmanifold.append(f"{record.name} ({n} edge{'s' if n > 1 else ''} in 3+ faces)")
        if report.n_components > 1:
            disconnected.append(f"{record.name} ({report.n_components} components)")
    return {"non_manifold": nonmanifold, "disconnected": disconnected}


def inspect_dataset(root: str | Path | None, loader: str | None = "folder",
                    **options: Any) -> dict[str, Any]:
    """Describe what ``load_dataset(loader, root=root, **options)`` would load.

    Parameters
    ----------
    root : str or Path, optional
    loader : str or None
        A registered dataset name; ``None``: the benchmark the folder's layout is the
        release of (:func:`~shapebench.datasets.release.recognise_benchmark`), else
        ``"folder"``.
    **options
        Loader options.

    Returns
    -------
    dict
        ``folder``, ``loader``, ``benchmark`` (the recognised benchmark: ``name``,
        ``title``, ``reason``; or ``None``), ``layout`` (mesh folders and counts, or
        ``error``), ``ground_truth_files`` (``.vts`` scan, or ``None``), ``dataset``
        (counts, or ``None``), ``error`` (the loader's message, or ``None``), ``meshes``
        (non-manifold and disconnected shapes) and ``problems`` (lines worth a look).
    """
    from shapebench.datasets.recognise import is_release, recognise_benchmark
    from shapebench.datasets.release import read_release

    base = data_root(root)
    found = recognise_benchmark(base) if base is not None and base.is_dir() else None
    if loader is None:
        loader = found.name if found is not None else "folder"
    get_entry(loader)  # an unknown loader name fails here, with suggestions
    listing = locate_dataset(loader, base)
    folder = Path(listing.path) if listing.path else base
    if folder is not None and folder != base and folder.is_dir():
        found = recognise_benchmark(folder)
    out: dict[str, Any] = {"folder": str(folder) if folder else None, "loader": loader,
                           "options": dict(options), "benchmark": None, "layout": None,
                           "ground_truth_files": None, "dataset": None, "error": None,
                           "meshes": None, "problems": []}
    if found is not None:
        out["benchmark"] = {"name": found.name, "title": found.title, "reason": found.reason}
        if found.name != loader:
            out["problems"].append(f"this folder is the {found.title} release: load it with "
                                   f"--loader {found.name}")
    layout_options = {k: options[k] for k in LAYOUT_OPTIONS if k in options}
    if folder is not None and folder.is_dir() and found is not None and not layout_options \
            and is_release(folder) and loader != "folder":
        try:
            release = read_release(folder, loader)
        except DatasetError as exc:
            out["layout"] = {"error": str(exc)}
        else:
            counts = {d: sum(folder / d in p.parents for p in release.paths)
                      for d in release.mesh_dirs}
            out["layout"] = {"mesh_dirs": counts, "guessed": "release",
                             "formats": sorted({p.suffix.lower() for p in release.paths}),
                             "splits_from_folders": {k: len(v) for k, v in
                                                     release.folder_splits.items()}}
            if any((release.corres / f"{n}.vts").is_file() for n in release.names):
                out["ground_truth_files"] = _vts_scan(release.corres, list(release.names))
    elif folder is not None and folder.is_dir():
        try:
            layout = resolve_layout(folder, dataset=loader, **layout_options)
        except (DatasetError, ValueError) as exc:
            out["layout"] = {"error": str(exc)}
        else:
            out["layout"] = {"mesh_dirs": layout.per_folder(), "guessed": layout.guessed,
                             "formats": sorted({p.suffix.lower() for p in layout.paths}),
                             "splits_from_folders": {k: len(v) for k, v in
                                                     layout.folder_splits.items()}}
            if layout.gt_dir is not None:
                out["ground_truth_files"] = _vts_scan(layout.gt_dir, layout.names)
    try:
        dataset = load_dataset(loader, root=base, **options)
    except (DatasetError, ValueError, TypeError, KeyError, OSError) as exc:
        out["error"] = f"{type(exc).__name__}: {exc.args[0] if exc.args else exc}"
        return out
    n_vertices = [r.shape.n_vertices for r in dataset]
    templates = {t: {"shapes": len(m), "points": int(dataset[m[0]].n_template)}
                 for t, m in dataset.templates.items()}
    cross = sum(dataset[a].group != dataset[b].group for a, b in dataset.test_pairs)
    test_pairs = len(dataset.all_pairs("test")) if dataset.splits.get("test") else 0
    if len(templates) > 6:  # one per shape (SHREC'19_r, TOPKIDS): say so, not each
        sizes = sorted({v["points"] for v in templates.values()})
        templates = {f"{len(templates)} templates": {"shapes": len(dataset),
                                                     "points": f"{sizes[0]}-{sizes[-1]}"}}
    info = dict(dataset.info)
    out["dataset"] = {
        "name": dataset.name, "root": dataset.root, "shapes": len(dataset),
        "vertices": [min(n_vertices), max(n_vertices)],
        "ground_truth": info.get("ground_truth", "vts"),
        "vts_semantics": info.get("vts_semantics"), "index_base": info.get("index_base"),
        "templates": templates, "groups": {g: len(m) for g, m in dataset.groups.items()},
        "splits": {s: len(m) for s, m in dataset.splits.items()},
        "published_pairs": len(dataset.test_pairs), "cross_class_published_pairs": cross,
        "test_split_pairs": test_pairs, "pair_scope": dataset.pair_scope,
        "template_links": len(dataset.template_links),
        "symmetric": sum(r.symmetric_to_vertex is not None for r in dataset),
        "info": info,
    }
    out["meshes"] = _mesh_checks(dataset)
    for split in ("train", "test"):
        if split in dataset.empty_splits():
            use = ("learned descriptors cannot be fitted on it" if split == "train"
                   else "its pairs cannot be evaluated")
            out["problems"].append(f"split {split!r} is empty: {use}")
    if out["meshes"]["non_manifold"]:
        out["problems"].append(f"{len(out['meshes']['non_manifold'])} non-manifold meshes: "
                               "fast marching falls back to the heat method on them")
    if out["meshes"]["disconnected"]:
        out["problems"].append(f"{len(out['meshes']['disconnected'])} disconnected meshes: "
                               "geodesics across components are infinite")
    return out


def _short(items: list[str], limit: int = 4) -> str:
    if not items:
        return "none"
    more = f" ... ({len(items)} in all)" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def format_inspection(report: dict[str, Any]) -> str:
    """The text ``shapebench datasets inspect`` prints."""
    lines = [f"{report['folder']}  (loader {report['loader']})"]
    found = report.get("benchmark")
    lines.append(f"  benchmark        {found['name']} ({found['title']}: {found['reason']})"
                 if found else "  benchmark        none recognised")
    layout = report["layout"]
    if layout is None:
        lines.append("  mesh folders     folder not found")
    elif "error" in layout:
        lines.append(f"  mesh folders     {layout['error']}")
    else:
        folders = ", ".join(f"{k} {v}" for k, v in layout["mesh_dirs"].items())
        how = {True: "guessed", False: "from mesh_dirs"}.get(layout["guessed"],
                                                             layout["guessed"])
        lines.append(f"  mesh folders     {folders} ({'/'.join(layout['formats'])}; {how})")
        if layout["splits_from_folders"]:
            lines.append("  folder splits    " + ", ".join(
                f"{k} {v}" for k, v in layout["splits_from_folders"].items()))
    gt = report["ground_truth_files"]
    if gt is None:
        lines.append("  .vts files       none found")
    elif "error" in gt:
        lines.append(f"  .vts files       {gt['error']}")
    else:
        samples = ", ".join(gt["sample_files"]) or "no sampleID file"
        lines.append(f"  .vts files       {gt['files']} in {gt['folder']} ({gt['sym_files']} "
                     f".sym.vts; {samples})")
        rows = ", ".join(f"{n} rows x {k}" for n, k in gt["rows"].items()) or "none"
        lines.append(f"  .vts rows        {rows}")
        lines.append(f"  index base found {gt['index_base_found']}; raw indices "
                     f"{gt['index_min']}..{gt['index_max']}")
        if gt["missing"]:
            lines.append(f"  without .vts     {_short(gt['missing'])}")
    data = report["dataset"]
    if data is None:
        lines.append(f"  loads            NO: {report['error']}")
        lines += [f"  note             {problem}" for problem in report["problems"]]
        return "\n".join(lines) + "\n"
    lo, hi = data["vertices"]
    lines += [
        f"  loads            yes: {data['name']}, {data['shapes']} shapes ({lo}-{hi} vertices)",
        f"  ground truth     {data['ground_truth']}"
        + (f", semantics {data['vts_semantics']}" if data["vts_semantics"] else "")
        + (f", index_base {data['index_base']}" if data["index_base"] is not None else ""),
        "  templates        " + ", ".join(f"{t} ({v['shapes']} shapes, {v['points']} points)"
                                          for t, v in data["templates"].items()),
        "  groups           " + ", ".join(f"{g} {n}" for g, n in data["groups"].items()),
        "  splits           " + ", ".join(f"{s} {n}" for s, n in data["splits"].items()),
        f"  pairs            published {data['published_pairs']} "
        f"({data['cross_class_published_pairs']} cross-class); test split "
        f"{data['test_split_pairs']} (ordered, "
        + ("same template)" if data["pair_scope"] == "template"
           else f"linked by {data['template_links']} template links)"),
        f"  symmetric map    {data['symmetric']} of {data['shapes']} shapes",
        f"  non-manifold     {_short(report['meshes']['non_manifold'])}",
        f"  disconnected     {_short(report['meshes']['disconnected'])}",
    ]
    for problem in report["problems"]:
        lines.append(f"  note             {problem}")
    return "\n".join(lines) + "\n"
