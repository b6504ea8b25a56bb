"""Original TOSCA meshes (``tosca``) and the TOSCA splits shared with ``tosca_r``.

Layout: one file per shape, ``CLASSn.off`` or TOSCA's text pair ``CLASSn.vert`` +
``CLASSn.tri`` (1-based triangles), e.g. ``wolf0.off``, ``centaur1.vert``. The class is
the name without its trailing number. Shapes of a class share one vertex order, so the
ground truth is the identity map within a class (the shapes of a class must have the
same vertex count; different faces are logged as a warning). Classes share no ground
truth.

Where the files are: ``root`` (else ``$SHAPEBENCH_DATA``), then below it
``TOSCA_hires``, ``TOSCA``, ``tosca``, ``toscahires-asci``; the first folder holding
``.off`` or ``.vert`` meshes is used.

Splits (also used by ``tosca_r``):

``split="all"`` (default)
    every shape in ``test``.
``split="michael"``
    the paper's human test set: all ``michael`` shapes in ``test``, no training.
``split=CLASS`` (e.g. ``"cat"``, ``"centaur"``: the paper's per-class splits)
    that class split into ``train`` (``floor(n * train_fraction)`` shapes, at least
    one) and ``test`` (the rest), chosen with ``seed``.
``split="humans"``
    the human classes present (``david``, ``michael``, ``victoria``) in ``test``, no
    training: where a model fitted on another dataset (FAUST) is evaluated (``fit_on``).
``split="animals"``
    every other class at once: the union of their ``CLASS_train`` halves in ``train``
    and of their ``CLASS_test`` halves in ``test`` (one model for all animals; pairs
    stay within a class, where the ground truth is).

Named splits: ``all``, ``humans``, ``animals``, ``animals_train``, ``animals_test``,
each class by name, and ``CLASS_train``/``CLASS_test`` for every class except ``michael``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, MeshRecord
from shapebench.datasets.loaders import (
    find_dataset_dir,
    finish_dataset,
    has_meshes,
    identity_records,
    list_meshes,
    name_class,
    read_shapes,
    require_dataset_dir,
    seeded_subset,
    select_split,
    split_name,
)

TOSCA_SUBDIRS = ("", "TOSCA_hires", "TOSCA", "tosca", "toscahires-asci")
TOSCA_SUFFIXES = (".off", ".vert")
#: Classes the paper uses whole, for testing only.
TEST_ONLY_CLASSES = ("michael",)
#: The human classes of TOSCA (the rest are animals, and the centaur).
HUMAN_CLASSES = ("david", "michael", "victoria")


def tosca_metadata(name: str) -> dict[str, Any]:
    """``class`` (name prefix) and ``pose`` (trailing number, or ``None``)."""
    _, pose = split_name(name)
    return {"class": name_class(name), "pose": pose}


def tosca_splits(records: list[MeshRecord], split: str, seed: int, train_fraction: float,
                 dataset: str) -> dict:
    """Named TOSCA splits plus ``train``/``val``/``test`` for the chosen scheme."""
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"{dataset}: train_fraction must lie in (0, 1), got {train_fraction}")
    named: dict[str, tuple[str, ...]] = {"all": tuple(r.name for r in records)}
    schemes: dict[str, tuple[str, str, str]] = {"all": ("", "", "all")}
    classes: dict[str, list[str]] = {}
    for record in records:
        classes.setdefault(record.group, []).append(record.name)
    for index, (cls, members) in enumerate(classes.items()):
        named[cls] = tuple(members)
        if cls in TEST_ONLY_CLASSES:
            schemes[cls] = ("", "", cls)
            continue
        n_train = max(1, int(len(members) * train_fraction)) if len(members) > 1 else 0
        train = seeded_subset(members, n_train, seed + index)
        named[f"{cls}_train"] = train
        named[f"{cls}_test"] = tuple(m for m in members if m not in train)
        schemes[cls] = (f"{cls}_train", "", f"{cls}_test")
    humans = [c for c in classes if c in HUMAN_CLASSES]
    animals = [c for c in classes if c not in HUMAN_CLASSES]
    if humans:
        named["humans"] = tuple(n for c in humans for n in classes[c])
        schemes["humans"] = ("", "", "humans")
    if animals:
        for role in ("train", "test"):
            named[f"animals_{role}"] = tuple(n for c in animals for n in named[f"{c}_{role}"])
        named["animals"] = named["animals_train"] + named["animals_test"]
        schemes["animals"] = ("animals_train", "", "animals_test")
    return select_split(named, split, schemes, dataset)


def _is_tosca(folder: Path) -> bool:
    return has_meshes(folder, TOSCA_SUFFIXES)


def locate_tosca(root: str | os.PathLike | None = None) -> Path | None:
    """The folder of TOSCA meshes under ``root`` (or ``$SHAPEBENCH_DATA``)."""
    return find_dataset_dir(root, TOSCA_SUBDIRS, _is_tosca)


def load_tosca(root: str | os.PathLike | None = None, *, split: str = "all", seed: int = 0,
               train_fraction: float = 0.5, validate: bool = True,
               max_vertices: int | None = None, normalize: str | None = None,
               cache: Any = None, progress: bool = True) -> Dataset:
    """Load original TOSCA meshes (identity ground truth within a class).

    Parameters
    ----------
    root : str or Path, optional
        See the module docstring for the folders searched.
    split : str
        ``"all"``, ``"michael"`` or a class name (see the module docstring).
    seed, train_fraction
        Per-class train/test splits.
    validate : bool
        Validate every mesh on reading (TOSCA meshes have boundary loops, which are fine).
    max_vertices, normalize, cache, progress
        Optional preprocessing (:func:`shapebench.datasets.preprocess.preprocess_dataset`).
    """
    folder = require_dataset_dir(root, TOSCA_SUBDIRS, _is_tosca, "tosca",
                                 ".off or .vert/.tri meshes")
    paths = list_meshes(folder, TOSCA_SUFFIXES)
    shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc="tosca")
    metadata = [tosca_metadata(p.stem) for p in paths]
    groups = [m["class"] for m in metadata]
    records = identity_records(shapes, groups, metadata, folder)
    splits = tosca_splits(records, split, seed, train_fraction, "tosca")
    info = {"loader": "tosca", "split": split, "seed": seed, "train_fraction": train_fraction,
            "ground_truth": "identity"}
    return finish_dataset("tosca", records, splits, (), folder, info, max_vertices=max_vertices,
                          normalize=normalize, cache=cache, progress=progress)
