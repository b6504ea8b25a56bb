"""Any folder of meshes plus ``.vts`` files (``folder``): your own dataset, no code needed.

Layout: meshes (``.off``, ``.ply``, ``.obj`` or ``.vert``/``.tri``) in the folder or in
``shapes/``, ``off/``, ``meshes/``, ``vtx_5k/``; ``NAME.vts`` (and optionally
``NAME.sym.vts``) in ``MESHES/corres``, ``corres/``, ``vts/`` or beside the meshes
(:func:`~shapebench.datasets.loaders.find_layout`); optionally ``test_pairs.txt``
(two names a line) and ``dataset.toml``.

Options (keyword arguments, or keys of ``dataset.toml`` in the folder; arguments win):

``name`` (default: the folder's name)
``ground_truth``: ``"auto"`` (default: ``"vts"`` when ``.vts`` files exist, else
    ``"identity"``), ``"vts"``, or ``"identity"`` (shapes of a group share one vertex order).
``index_base``: 0 or 1 (default 1), checked against the files.
``vts_semantics``: ``"samples"`` (default; row k = vertex of template sample k, all files
    of a group equally long) or ``"dense"`` (one row per template vertex; needs
    ``template_size``). See :mod:`shapebench.datasets.vts`.
``template_size``: required rows per ``.vts`` file.
``group_by``: ``"all"`` (default: one group) or ``"prefix"`` (the name without its
    trailing number, as TOSCA classes); pairs across groups have no ground truth.
``symmetric``: read ``NAME.sym.vts`` where present (default true).
``pairs_file``: published pairs, relative to the folder (default ``"test_pairs.txt"``
    when it exists; ``""`` for none).
``splits``: a table of split name -> list of shape names. ``train``/``val`` default to
    empty and ``test`` to every shape in no other given split; ``all`` is always added.

Example ``dataset.toml``::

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
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.loaders import (
    find_layout,
    finish_dataset,
    identity_records,
    list_meshes,
    name_class,
    published_pairs,
    read_shapes,
    require_files,
    split_name,
    vts_records,
)
from shapebench.datasets.registry import DATA_ENV, data_root

CONFIG_FILE = "dataset.toml"
GROUND_TRUTH = ("auto", "vts", "identity")
GROUP_BY = ("all", "prefix")
_OPTION_KEYS = ("name", "ground_truth", "index_base", "vts_semantics", "template_size",
                "group_by", "symmetric", "pairs_file", "splits")
_DEFAULTS: dict[str, Any] = {"ground_truth": "auto", "index_base": 1,
                             "vts_semantics": "samples", "template_size": None,
                             "group_by": "all", "symmetric": True, "pairs_file": None,
                             "splits": None, "name": None}


def locate_folder(root: str | os.PathLike | None = None) -> Path | None:
    """``root`` when it holds meshes (:func:`~shapebench.datasets.loaders.find_layout`)."""
    base = data_root(root)
    if base is None or not base.is_dir():
        return None
    mesh_dir, _ = find_layout(base)
    return base if mesh_dir is not None else None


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


def _folder_splits(names: Sequence[str], given: Mapping[str, Sequence[str]] | None,
                   where: Path) -> dict[str, tuple[str, ...]]:
    splits: dict[str, tuple[str, ...]] = {"all": tuple(names)}
    if not given:
        splits.update(train=(), val=(), test=tuple(names))
        return splits
    known = set(names)
    for split, members in given.items():
        members = [str(m) for m in members]
        unknown = [m for m in members if m not in known]
        if unknown:
            raise DatasetError(f"{where}: split {split!r} names shapes that are not in the "
                               f"folder: {unknown[:5]}")
        splits[str(split)] = tuple(members)
    splits.setdefault("train", ())
    splits.setdefault("val", ())
    if "test" not in splits:
        used = {m for s, ms in given.items() for m in ms}
        splits["test"] = tuple(n for n in names if n not in used)
    return splits


def load_folder(root: str | os.PathLike | None = None, *, name: str | None = None,
                ground_truth: str | None = None, index_base: int | None = None,
                vts_semantics: str | None = None, template_size: int | None = None,
                group_by: str | None = None, symmetric: bool | None = None,
                pairs_file: str | None = None, splits: Mapping[str, Sequence[str]] | None = None,
                validate: bool = True, max_vertices: int | None = None,
                normalize: str | None = None, cache: Any = None,
                progress: bool = True) -> Dataset:
    """Load a folder of meshes with ``.vts`` (or identity) ground truth.

    Parameters
    ----------
    root : str or Path
        The folder (default ``$SHAPEBENCH_DATA``).
    name, ground_truth, index_base, vts_semantics, template_size, group_by, symmetric,
    pairs_file, splits
        See the module docstring; ``None`` means "from ``dataset.toml``, else the
        default".
    validate, max_vertices, normalize, cache, progress
        As for the other loaders.
    """
    folder = data_root(root)
    if folder is None:
        raise DatasetError(f"folder: pass root= (the folder of meshes); ${DATA_ENV} is not set")
    if not folder.is_dir():
        raise DatasetError(f"{folder}: folder not found")
    given = {"name": name, "ground_truth": ground_truth, "index_base": index_base,
             "vts_semantics": vts_semantics, "template_size": template_size,
             "group_by": group_by, "symmetric": symmetric, "pairs_file": pairs_file,
             "splits": splits}
    options = {**_DEFAULTS, **_read_config(folder),
               **{k: v for k, v in given.items() if v is not None}}
    if options["ground_truth"] not in GROUND_TRUTH:
        raise ValueError(f"folder: ground_truth must be one of {GROUND_TRUTH}, "
                         f"got {options['ground_truth']!r}")
    if options["group_by"] not in GROUP_BY:
        raise ValueError(f"folder: group_by must be one of {GROUP_BY}, "
                         f"got {options['group_by']!r}")
    dataset_name = options["name"] or folder.name

    mesh_dir, corres = find_layout(folder)
    if mesh_dir is None:
        raise DatasetError(f"{folder}: no meshes found (looked for .off/.ply/.obj/.vert in the "
                           "folder and in shapes/, off/, meshes/, vtx_5k/)")
    paths = list_meshes(mesh_dir)
    names = [p.stem for p in paths]
    mode = options["ground_truth"]
    if mode == "auto":
        mode = "vts" if corres is not None else "identity"
    if options["group_by"] == "prefix":
        groups = [name_class(n) for n in names]
    else:
        groups = ["all"] * len(names)
    metadata = [{"index": i, "class": g, "number": split_name(n)[1]}
                for i, (n, g) in enumerate(zip(names, groups, strict=True))]

    if mode == "vts":
        vts_dir = corres if corres is not None else mesh_dir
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
                              symmetric_paths=sym_paths)
    else:
        shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc=dataset_name)
        records = identity_records(shapes, groups, metadata, mesh_dir)

    pairs: tuple[tuple[str, str], ...] = ()
    pairs_name = options["pairs_file"]
    if pairs_name is None and (folder / "test_pairs.txt").is_file():
        pairs_name = "test_pairs.txt"
    if pairs_name:
        from shapebench.paths import confined_path

        pairs_path = confined_path(folder, pairs_name, f"{folder}: pairs_file", DatasetError)
        pairs = published_pairs(pairs_path, names)

    info = {"loader": "folder", "ground_truth": mode,
            **{k: options[k] for k in ("index_base", "vts_semantics", "template_size",
                                       "group_by", "pairs_file")}}
    return finish_dataset(dataset_name, records, _folder_splits(names, options["splits"], folder),
                          pairs, folder, info, max_vertices=max_vertices, normalize=normalize,
                          cache=cache, progress=progress)
