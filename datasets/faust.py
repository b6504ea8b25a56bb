"""MPI-FAUST registrations (``faust``) and the FAUST splits shared with ``faust_r``.

Layout: ``tr_reg_000.ply`` ... ``tr_reg_099.ply``, the 100 training registrations
(6,890 vertices each, one vertex order: the ground truth is the identity map). The same
registrations as ``.off`` or ``.obj`` load too (``extensions``; where a name exists in
several formats, ``.ply`` wins, then ``.off``, then ``.obj``).

Where the files are: ``root`` (else ``$SHAPEBENCH_DATA``), then below it
``MPI-FAUST/training/registrations``, ``training/registrations``,
``FAUST/training/registrations``, ``registrations``; the first folder holding
``tr_reg_*`` meshes is used. ``mesh_dirs`` names the folder(s) instead
(:mod:`~shapebench.datasets.layout`).

Splits (shape index = the number in the name; subject = index // 10, pose = index % 10):

``split="paper"`` (default)
    subjects 1-7 train, 8 validation, 9-10 test: shapes 0-69 / 70-79 / 80-99.
``split="ren"``
    the standard FAUST_r split: 0-79 train, 80-99 test, no validation.
``split="all"``
    every shape in ``test`` (no training).

All of them are also present as named splits (``paper_train``, ``paper_val``,
``paper_test``, ``ren_train``, ``ren_test``, ``all``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, MeshRecord
from shapebench.datasets.layout import normalize_extensions, resolve_layout
from shapebench.datasets.loaders import (
    by_index,
    find_dataset_dir,
    finish_dataset,
    identity_records,
    list_meshes,
    name_index,
    read_shapes,
    require_dataset_dir,
    select_split,
)

FAUST_SUBDIRS = ("", "MPI-FAUST/training/registrations", "training/registrations",
                 "FAUST/training/registrations", "registrations")

FAUST_SUFFIXES = (".ply", ".off", ".obj")

FAUST_SPLIT_SCHEMES = {
    "paper": ("paper_train", "paper_val", "paper_test"),
    "ren": ("ren_train", "", "ren_test"),
    "all": ("", "", "all"),
}


def faust_metadata(name: str, where: Path | str) -> dict[str, Any]:
    """``index``, ``subject`` (index // 10) and ``pose`` (index % 10) of a FAUST name."""
    index = name_index(name, where)
    return {"index": index, "subject": index // 10, "pose": index % 10}


def faust_splits(records: list[MeshRecord], split: str, dataset: str) -> dict:
    """Named FAUST splits plus ``train``/``val``/``test`` for the chosen scheme."""
    named = {
        "all": tuple(r.name for r in records),
        "paper_train": by_index(records, range(0, 70)),
        "paper_val": by_index(records, range(70, 80)),
        "paper_test": by_index(records, range(80, 100)),
        "ren_train": by_index(records, range(0, 80)),
        "ren_test": by_index(records, range(80, 100)),
    }
    return select_split(named, split, FAUST_SPLIT_SCHEMES, dataset)


def _is_faust(folder: Path, extensions=FAUST_SUFFIXES) -> bool:
    return bool(list_meshes(folder, extensions, pattern="tr_reg_*"))


def locate_faust(root: str | os.PathLike | None = None) -> Path | None:
    """The folder holding ``tr_reg_*`` meshes under ``root`` (or ``$SHAPEBENCH_DATA``)."""
    return find_dataset_dir(root, FAUST_SUBDIRS, _is_faust)


def load_faust(root: str | os.PathLike | None = None, *, split: str = "paper",
               mesh_dirs: Any = None, extensions: str | list[str] | None = None,
               validate: bool = True, max_vertices: int | None = None,
               normalize: str | None = None, cache: Any = None,
               progress: bool = True) -> Dataset:
    """Load the MPI-FAUST training registrations.

    Parameters
    ----------
    root : str or Path, optional
        See the module docstring for the folders searched.
    split : {"paper", "ren", "all"}
    mesh_dirs : str or list of str, optional
        The folder(s) of ``tr_reg_*`` meshes, relative to ``root`` (default: searched).
    extensions : str or list of str, optional
        Mesh formats, in order of preference (default ``.ply``, ``.off``, ``.obj``).
    validate : bool
        Validate every mesh on reading.
    max_vertices, normalize, cache, progress
        Optional preprocessing (:func:`shapebench.datasets.preprocess.preprocess_dataset`).

    Returns
    -------
    Dataset
        One group (``"all"``); identity ground truth; no published pairs.
    """
    exts = normalize_extensions(extensions, FAUST_SUFFIXES)
    if mesh_dirs is None:
        folder = require_dataset_dir(root, FAUST_SUBDIRS, lambda f: _is_faust(f, exts), "faust",
                                     f"tr_reg_* {'/'.join(exts)} files")
    else:
        folder = require_dataset_dir(root, ("",), lambda f: True, "faust", "the mesh_dirs")
    layout = resolve_layout(folder, mesh_dirs="" if mesh_dirs is None else mesh_dirs,
                            extensions=exts, pattern="tr_reg_*", dataset="faust")
    paths = list(layout.paths)
    shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc="faust")
    metadata = [faust_metadata(p.stem, p) for p in paths]
    records = identity_records(shapes, ["all"] * len(shapes), metadata, folder)
    splits = faust_splits(records, split, "faust")
    info = {"loader": "faust", "split": split, "ground_truth": "identity",
            "formats": sorted({p.suffix.lower() for p in paths})}
    return finish_dataset("faust", records, splits, (), folder, info, max_vertices=max_vertices,
                          normalize=normalize, cache=cache, progress=progress)
