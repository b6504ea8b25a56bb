"""Any folder of meshes plus ``.vts`` files (``folder``): your own dataset, no code needed.

Layout: meshes (``.off``, ``.ply``, ``.obj`` or ``.vert``/``.tri``) in the folder(s) the
``mesh_dirs`` option names, else in the folder or in ``shapes/``, ``off/``, ``meshes/``,
``vtx_5k/``; ``NAME.vts`` (and optionally ``NAME.sym.vts``) in the folder ``gt_dir``
names, else in ``MESHES/corres``, ``corres/``, ``vts/`` or beside the meshes
(:mod:`~shapebench.datasets.layout`); optionally ``test_pairs.txt`` (two names a line)
and ``dataset.toml``.

Options (keyword arguments, or keys of ``dataset.toml`` in the folder; arguments win;
every option can be given by arguments, so a read-only data folder needs no file):

``name`` (default: the folder's name)
``mesh_dirs``, ``gt_dir``, ``extensions``: where the files are
    (:mod:`~shapebench.datasets.layout`); ``mesh_dirs`` as a mapping split -> folder(s)
    makes the splits (``{train = "shapes_train", test = "shapes_test"}``).
``ground_truth``: ``"auto"`` (default: ``"vts"`` when ``.vts`` files exist, else
    ``"identity"``), ``"vts"``, or ``"identity"`` (shapes of a group share one vertex order).
``index_base``: 0 or 1 (default 1), checked against the files.
``vts_semantics``: ``"samples"`` (default; row k = vertex of template sample k, all files
    of a template equally long) or ``"dense"`` (one row per template vertex; needs
    ``template_size``). See :mod:`shapebench.datasets.vts`.
``template_size``: required rows per ``.vts`` file.
``group_by``: ``"all"`` (default: one group) or ``"prefix"`` (the name without its
    trailing number, as TOSCA classes).
``template``: ``"group"`` (default: each group's ``.vts`` rows index a template of its
    own, so pairs across groups have no ground truth) or ``"shared"`` (every ``.vts``
    indexes one template, so cross-group pairs have ground truth).
``symmetric``: read ``NAME.sym.vts`` where present (default true).
``pairs_file``: published pairs, relative to the folder (default ``"test_pairs.txt"``
    when it exists; ``""`` for none).
``splits``: a table of split name -> list of shape names, or -> a file of names (one a
    line, relative to the folder). ``train``/``val`` default to empty and ``test`` to
    every shape in no other given split; ``all`` is always added. ``splits = "folders"``
    with a list of ``mesh_dirs``: one split per folder, named by the folder name after
    its last ``_`` (``shapes_train`` -> ``train``).

Example ``dataset.toml`` (or the same keys as options)::

    name = "my_scans"
    index_base = 0
    vts_semantics = "dense"
    template_size = 6890
    [splits]
    train = ["scan_000", "scan_001"]
    test = ["scan_002", "scan_003"]

Where the files are: ``root`` itself (else ``$SHAPEBENCH_DATA``).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.layout import Layout, guessable, read_name_list, resolve_layout
from shapebench.datasets.loaders import (
    finish_dataset,
    identity_records,
    missing_root_error,
    name_class,
    published_pairs,
    read_shapes,
    require_files,
    split_name,
    vts_records,
)
from shapebench.datasets.registry import data_root

CONFIG_FILE = "dataset.toml"
GROUND_TRUTH = ("auto", "vts", "identity")
GROUP_BY = ("all", "prefix")
TEMPLATES = ("group", "shared")
_OPTION_KEYS = ("name", "ground_truth", "index_base", "vts_semantics", "template_size",
                "group_by", "template", "symmetric", "pairs_file", "splits", "mesh_dirs",
                "gt_dir", "extensions")
_DEFAULTS: dict[str, Any] = {"ground_truth": "auto", "index_base": 1,
                             "vts_semantics": "samples", "template_size": None,
                             "group_by": "all", "template": "group", "symmetric": True,
                             "pairs_file": None, "splits": None, "name": None,
                             "mesh_dirs": None, "gt_dir": None, "extensions": None}


def locate_folder(root: str | os.PathLike | None = None) -> Path | None:
    """``root`` when meshes are found in it without options (:mod:`~shapebench.datasets.layout`)."""
    base = data_root(root)
    if base is None or not base.is_dir():
        return None
    return base if guessable(base) else None


def _read_config(folder: Path) -> dict[str, Any]:
    path = folder / CONFIG_FILE
    if not path.is_file():
        return {}
    try:
        config = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise DatasetError(f"{path}: invalid TOML ({exc})") from exc
    unknown = sorted(set(config) - set(_OPTION_KEYS))
    if unknown:
        raise DatasetError(f"{path}: unknown keys {unknown}; allowed: {list(_OPTION_KEYS)}")
    return config


def _folder_splits(layout: Layout, given: Mapping[str, Any] | str | None,
                   where: Path) -> dict[str, tuple[str, ...]]:
    """Splits from the mesh folders and the ``splits`` option (lists or list files)."""
    names = layout.names
    splits: dict[str, tuple[str, ...]] = {"all": tuple(names)}
    if given == "folders":
        if len(layout.mesh_dirs) < 2 and not layout.folder_splits:
            raise ValueError(f"folder: splits='folders' needs several mesh_dirs (got "
                             f"{[str(d) for d in layout.mesh_dirs]})")
        given = {}
        for directory in layout.mesh_dirs:
            split = directory.name.rsplit("_", 1)[-1]
            given.setdefault(split, [])
            given[split] += [p.stem for p in layout.paths if p.parent == directory]
    elif isinstance(given, str):
        raise ValueError(f"folder: splits must be a table of split -> names (or a file of "
                         f"names), or 'folders'; got {given!r}")
    from_options = {**layout.folder_splits}
    for split, members in (given or {}).items():
        if isinstance(members, str):
            members = read_name_list(where / members)
        from_options[str(split)] = tuple(str(m) for m in members)
    if not from_options:
        splits.update(train=(), val=(), test=tuple(names))
        return splits
    known = set(names)
    for split, members in from_options.items():
        unknown = [m for m in members if m not in known]
        if unknown:
            raise DatasetError(f"{where}: split {split!r} names shapes that are not in the "
                               f"folder: {unknown[:5]}")
        splits[split] = members
    splits.setdefault("train", ())
    splits.setdefault("val", ())
    if "test" not in splits:
        used = {m for ms in from_options.values() for m in ms}
        splits["test"] = tuple(n for n in names if n not in used)
    return splits


def load_folder(root: str | os.PathLike | None = None, *, name: str | None = None,
                ground_truth: str | None = None, index_base: int | None = None,
                vts_semantics: str | None = None, template_size: int | None = None,
                group_by: str | None = None, symmetric: bool | None = None,
                pairs_file: str | None = None,
                splits: Mapping[str, Sequence[str] | str] | str | None = None,
                template: str | None = None, mesh_dirs: Any = None, gt_dir: str | None = None,
                extensions: str | Sequence[str] | None = None, validate: bool = True,
                max_vertices: int | None = None, normalize: str | None = None, cache: Any = None,
                progress: bool = True) -> Dataset:
    """Load a folder of meshes with ``.vts`` (or identity) ground truth.

    Parameters
    ----------
    root : str or Path
        The folder (default ``$SHAPEBENCH_DATA``).
    name, ground_truth, index_base, vts_semantics, template_size, group_by, template,
    symmetric, pairs_file, splits, mesh_dirs, gt_dir, extensions
        See the module docstring; ``None`` means "from ``dataset.toml``, else the
        default".
    validate, max_vertices, normalize, cache, progress
        As for the other loaders.
    """
    folder = data_root(root)
    if folder is None:
        raise missing_root_error("folder", "the meshes")
    if not folder.is_dir():
        raise DatasetError(f"{folder}: folder not found")
    given = {"name": name, "ground_truth": ground_truth, "index_base": index_base,
             "vts_semantics": vts_semantics, "template_size": template_size,
             "group_by": group_by, "symmetric": symmetric, "pairs_file": pairs_file,
             "splits": splits, "template": template, "mesh_dirs": mesh_dirs, "gt_dir": gt_dir,
             "extensions": extensions}
    options = {**_DEFAULTS, **_read_config(folder),
               **{k: v for k, v in given.items() if v is not None}}
    if options["ground_truth"] not in GROUND_TRUTH:
        raise ValueError(f"folder: ground_truth must be one of {GROUND_TRUTH}, "
                         f"got {options['ground_truth']!r}")
    if options["group_by"] not in GROUP_BY:
        raise ValueError(f"folder: group_by must be one of {GROUP_BY}, "
                         f"got {options['group_by']!r}")
    if options["template"] not in TEMPLATES:
        raise ValueError(f"folder: template must be one of {TEMPLATES}, "
                         f"got {options['template']!r}")
    dataset_name = options["name"] or folder.name

    layout = resolve_layout(folder, mesh_dirs=options["mesh_dirs"], gt_dir=options["gt_dir"],
                            extensions=options["extensions"], dataset=dataset_name)
    paths, names, corres = list(layout.paths), layout.names, layout.gt_dir
    mode = options["ground_truth"]
    if mode == "auto":
        mode = "vts" if corres is not None else "identity"
    if options["group_by"] == "prefix":
        groups = [name_class(n) for n in names]
    else:
        groups = ["all"] * len(names)
    metadata = [{"index": i, "class": g, "number": split_name(n)[1]}
                for i, (n, g) in enumerate(zip(names, groups, strict=True))]
    shared = options["template"] == "shared"

    if mode == "vts":
        if corres is None:
            raise DatasetError(f"{folder}: ground_truth='vts' but no .vts files were found "
                               "(name their folder with the gt_dir option)")
        vts_dir = corres
        vts_paths = [vts_dir / f"{n}.vts" for n in names]
        require_files(vts_paths, "ground-truth .vts file")
        sym_paths = None
        if options["symmetric"]:
            sym_paths = [p if p.is_file() else None
                         for p in (vts_dir / f"{n}.sym.vts" for n in names)]
        shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc=dataset_name)
        records = vts_records(shapes, vts_paths, groups, metadata,
                              index_base=int(options["index_base"]),
                              semantics=options["vts_semantics"],
                              template_size=options["template_size"],
                              symmetric_paths=sym_paths,
                              templates=["shared"] * len(names) if shared else None)
    else:
        shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc=dataset_name)
        records = identity_records(shapes, ["shared"] * len(names) if shared else groups,
                                   metadata, layout.mesh_dirs[0])
        if shared:
            records = [replace(r, group=g) for r, g in zip(records, groups, strict=True)]

    pairs: tuple[tuple[str, str], ...] = ()
    pairs_name = options["pairs_file"]
    if pairs_name is None and (folder / "test_pairs.txt").is_file():
        pairs_name = "test_pairs.txt"
    if pairs_name:
        from shapebench.core.paths import confined_path

        pairs_path = confined_path(folder, pairs_name, f"{folder}: pairs_file", DatasetError)
        pairs = published_pairs(pairs_path, names)

    info = {"loader": "folder", "ground_truth": mode,
            **{k: options[k] for k in ("index_base", "vts_semantics", "template_size",
                                       "group_by", "template", "pairs_file")},
            "mesh_dirs": layout.per_folder(),
            "gt_dir": str(corres.relative_to(folder)) if corres is not None else None}
    return finish_dataset(dataset_name, records, _folder_splits(layout, options["splits"], folder),
                          pairs, folder, info, max_vertices=max_vertices, normalize=normalize,
                          cache=cache, progress=progress)
