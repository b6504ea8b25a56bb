"""SCAPE (``scape``): the original meshes, or remeshed copies with dense ``.vts`` files.

Two layouts, told apart by whether ``.vts`` files exist (``mode="auto"``):

``"original"``
    ``mesh000.off`` ... ``mesh071.off``: 72 poses of one person, 12,500 vertices in one
    vertex order, so the ground truth is the identity map.
``"remeshed"``
    each shape remeshed independently, with ``corres/NAME.vts`` in ``"dense"``
    semantics (:mod:`shapebench.datasets.vts`): one row per vertex of the original
    12,500-vertex template, giving the remeshed vertex that matches it. ``template_size``
    (default 12,500) is the required file length. ``NAME.sym.vts`` is read when present.

Where the files are: ``root`` (else ``$SHAPEBENCH_DATA``), then below it ``SCAPE``,
``SCAPE_r``, ``scape``; the first folder with meshes (directly or in ``shapes/``,
``off/``, ``meshes/``, ``vtx_5k/``). ``.vts`` files are looked for in ``MESHES/corres``,
``corres``, ``vts`` and beside the meshes. The options ``mesh_dirs``, ``gt_dir`` and
``extensions`` name them instead (:mod:`~shapebench.datasets.layout`), e.g. a release
with ``shapes_train/``, ``shapes_test/`` and ``corres/``::

    load_dataset("scape", root=..., mesh_dirs={"train": "shapes_train",
                 "test": "shapes_test"}, gt_dir="corres", split="folders")

Splits (shape index = the number in the name):

``split="paper"`` (default)
    shapes 20-39 and 50-70 train; five of the rest validation (chosen with ``seed``);
    the remaining ones test.
``split="all"``
    every shape in ``test``.
``split="folders"``
    the splits a ``mesh_dirs`` mapping names (split -> folder).

A split of the chosen scheme that comes out empty (``split="paper"`` on a release
holding only shapes 52-71 has no test shape) is an error when it is used, naming the
split and the shapes found.

Named splits: ``paper_train``, ``paper_val``, ``paper_test``, ``all``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.layout import guessable, resolve_layout
from shapebench.datasets.loaders import (
    by_index,
    find_dataset_dir,
    finish_dataset,
    identity_records,
    name_index,
    read_shapes,
    require_dataset_dir,
    require_files,
    seeded_subset,
    select_split,
    vts_records,
)

SCAPE_SUBDIRS = ("", "SCAPE", "SCAPE_r", "scape")
SCAPE_SUFFIXES = (".off", ".ply", ".obj")
SCAPE_TEMPLATE_VERTICES = 12500
SCAPE_MODES = ("auto", "original", "remeshed")

SCAPE_SPLIT_SCHEMES = {
    "paper": ("paper_train", "paper_val", "paper_test"),
    "all": ("", "", "all"),
}


def _is_scape(folder: Path) -> bool:
    return guessable(folder, SCAPE_SUFFIXES)


def locate_scape(root: str | os.PathLike | None = None) -> Path | None:
    """The SCAPE folder under ``root`` (or ``$SHAPEBENCH_DATA``)."""
    return find_dataset_dir(root, SCAPE_SUBDIRS, _is_scape)


def scape_splits(records, split: str, seed: int,
                 folder_splits: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Named SCAPE splits plus ``train``/``val``/``test`` for the chosen scheme."""
    train_indices = set(range(20, 40)) | set(range(50, 71))
    train = by_index(records, train_indices)
    rest = tuple(r.name for r in records if r.name not in set(train))
    val = seeded_subset(rest, 5, seed)
    named = {
        "all": tuple(r.name for r in records),
        "paper_train": train,
        "paper_val": val,
        "paper_test": tuple(n for n in rest if n not in set(val)),
    }
    schemes = dict(SCAPE_SPLIT_SCHEMES)
    if folder_splits:
        for name, members in folder_splits.items():
            named[f"folder_{name}"] = members
        schemes["folders"] = tuple(f"folder_{role}" if role in folder_splits else ""
                                   for role in ("train", "val", "test"))
    elif split == "folders":
        raise ValueError("scape: split='folders' needs mesh_dirs as a mapping split -> folder")
    return select_split(named, split, schemes, "scape")


def load_scape(root: str | os.PathLike | None = None, *, mode: str = "auto",
               split: str = "paper", seed: int = 0, index_base: int = 1,
               template_size: int = SCAPE_TEMPLATE_VERTICES, symmetric: bool = True,
               mesh_dirs: Any = None, gt_dir: str | None = None,
               extensions: str | list[str] | None = None, validate: bool = True,
               max_vertices: int | None = None, normalize: str | None = None, cache: Any = None,
               progress: bool = True) -> Dataset:
    """Load SCAPE, original or remeshed.

    Parameters
    ----------
    root : str or Path, optional
        See the module docstring for the folders searched.
    mode : {"auto", "original", "remeshed"}
        ``"auto"``: remeshed when ``.vts`` files are found, else original.
    split : {"paper", "all", "folders"}
    seed : int
        Chooses the five validation shapes of the paper split.
    index_base : {0, 1}
        Remeshed only: base of the ``.vts`` files.
    template_size : int
        Remeshed only: rows every ``.vts`` must have (the template's vertex count).
    symmetric : bool
        Remeshed only: read ``NAME.sym.vts`` where present.
    mesh_dirs, gt_dir, extensions
        Where the files are (:mod:`~shapebench.datasets.layout`); default: guessed.
    validate, max_vertices, normalize, cache, progress
        As for the other loaders.
    """
    if mode not in SCAPE_MODES:
        raise ValueError(f"scape: mode must be one of {SCAPE_MODES}, got {mode!r}")
    accept = _is_scape if mesh_dirs is None else (lambda f: True)
    folder = require_dataset_dir(root, SCAPE_SUBDIRS if mesh_dirs is None else ("",), accept,
                                 "scape", "SCAPE meshes",
                                 "meshes in other sub-folders (shapes_train/, shapes_test/ ...) "
                                 "are named with the mesh_dirs option, .vts files with gt_dir")
    layout = resolve_layout(folder, mesh_dirs=mesh_dirs, gt_dir=gt_dir, extensions=extensions,
                            default_extensions=SCAPE_SUFFIXES, dataset="scape")
    paths, names, corres = list(layout.paths), layout.names, layout.gt_dir
    if mode == "auto":
        mode = "remeshed" if corres is not None else "original"
    if mode == "remeshed" and corres is None:
        where = ", ".join(str(d / "corres") for d in layout.mesh_dirs)
        raise DatasetError(f"{folder}: mode='remeshed' but no .vts files were found "
                           f"(looked in {where}, {folder / 'corres'}, {folder / 'vts'} and the "
                           "mesh folders; name the folder with gt_dir)")
    metadata = [{"index": name_index(p.stem, p), "subject": 0, "pose": name_index(p.stem, p)}
                for p in paths]
    groups = ["all"] * len(paths)
    info: dict[str, Any] = {"loader": "scape", "mode": mode, "split": split, "seed": seed,
                            "mesh_dirs": layout.per_folder()}
    if mode == "remeshed":
        vts_paths = [corres / f"{n}.vts" for n in names]
        require_files(vts_paths, "ground-truth .vts file")
        sym_paths = None
        if symmetric:
            sym_paths = [p if p.is_file() else None
                         for p in (corres / f"{n}.sym.vts" for n in names)]
        shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc="scape")
        records = vts_records(shapes, vts_paths, groups, metadata, index_base=index_base,
                              semantics="dense", template_size=template_size,
                              symmetric_paths=sym_paths)
        info.update(index_base=index_base, vts_semantics="dense", template_points=template_size)
    else:
        shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc="scape")
        records = identity_records(shapes, groups, metadata, layout.mesh_dirs[0])
        info["ground_truth"] = "identity"
    splits = scape_splits(records, split, seed, layout.folder_splits)
    return finish_dataset("scape", records, splits, (), folder, info, max_vertices=max_vertices,
                          normalize=normalize, cache=cache, progress=progress)
