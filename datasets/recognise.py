"""Which of the field's benchmarks a folder is the release of, from its files alone.

The release layouts (:mod:`~shapebench.datasets.release`) as predicates on a folder, and
:func:`recognise_benchmark`, which ``shapebench datasets inspect`` and the loaders' option
errors use to name the benchmark a folder holds. Only the file system is read (names,
folders, counts): no mesh is parsed, and only the benchmark records
(:mod:`~shapebench.datasets.field`, standard library) are imported, so the lowest layers
(the registry) may use it. Which predicate names which benchmark, in which order, and the
shape counts that name a release, are the records' ``recognise`` and ``count``.
"""

from __future__ import annotations

import importlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

from shapebench.datasets.field import records

RELEASE_SUFFIXES = (".off", ".obj", ".ply")
MESH_DIR = "off"
SPLIT_DIRS = {"train": "shapes_train", "test": "shapes_test"}
CORRES = "corres"
CROSS = "cross_category_corres"
SMAL_SPLITS = {"cat": ("train_cat.txt", "test_cat.txt"), "plain": ("train.txt", "test.txt")}


def mesh_stems(folder: Path) -> set[str]:
    """Names of the meshes directly in ``folder`` (any of :data:`RELEASE_SUFFIXES`)."""
    if not folder.is_dir():
        return set()
    return {p.stem for p in folder.iterdir()
            if p.suffix.lower() in RELEASE_SUFFIXES and p.is_file()}


def is_sga18_faust_r(folder: Path) -> bool:
    """The SGA18 FAUST_r release: ``vtx_5k/corres/sampleID.vts``."""
    return (folder / "vtx_5k" / "corres" / "sampleID.vts").is_file()


def is_sga18_tosca_r(folder: Path) -> bool:
    """The SGA18 TOSCA_r release: ``vtx_5k/corres/CLASS_sampleID.vts``."""
    corres = folder / "vtx_5k" / "corres"
    return corres.is_dir() and any(corres.glob("*_sampleID.vts"))


def release_mesh_dirs(folder: Path) -> list[str]:
    """The release's mesh folders: ``shapes_train``/``shapes_test`` where present, else
    ``off`` (empty when neither holds meshes)."""
    split_dirs = [d for d in SPLIT_DIRS.values()
                  if (folder / d).is_dir() and mesh_stems(folder / d)]
    if split_dirs:
        return split_dirs
    off = folder / MESH_DIR
    if off.is_dir() and (mesh_stems(off)
                         or any(p.is_dir() for p in off.iterdir())):
        return [MESH_DIR]
    return []


def is_release(folder: Path) -> bool:
    """A folder in the release layout: mesh folder(s) and ``corres/``."""
    return folder.is_dir() and bool(release_mesh_dirs(folder)) and (folder / CORRES).is_dir()


def _count(folder: Path) -> int:
    return sum(len(mesh_stems(folder / d)) for d in release_mesh_dirs(folder))


def is_faust_r_release(folder: Path) -> bool:
    """The ULRSSM-family FAUST_r release: the release layout with 100 shapes."""
    return is_release(folder) and _count(folder) == 100


def is_shrec19(folder: Path) -> bool:
    """SHREC'19_r: the release layout with ``corres/*.map`` pair files."""
    return is_release(folder) and any((folder / CORRES).glob("*.map"))


def is_smal(folder: Path) -> bool:
    """SMAL_r: the release layout with its split lists at the top (and no class folders)."""
    return is_release(folder) and any((folder / f).is_file()
                                      for files in SMAL_SPLITS.values() for f in files) \
        and not is_dt4d(folder)


def is_dt4d(folder: Path) -> bool:
    """DT4D-H: per-class folders ``off/CLASS/``, ``corres/`` and ``test.txt``."""
    return (folder / MESH_DIR).is_dir() and (folder / CORRES).is_dir() and \
        (folder / "test.txt").is_file() and \
        any(p.is_dir() for p in (folder / MESH_DIR).iterdir())


_KID = re.compile(r"kid\d+", re.IGNORECASE)


def is_topkids(folder: Path) -> bool:
    """TOPKIDS: the release layout whose meshes are all named ``kidNN``."""
    if not is_release(folder):
        return False
    names = mesh_stems(folder / MESH_DIR)
    return bool(names) and all(_KID.fullmatch(n) for n in names)


# -- which benchmark is this folder? ----------------------------------------------------------
@dataclass(frozen=True)
class Recognition:
    """What :func:`recognise_benchmark` found: the benchmark and why."""

    name: str
    title: str
    reason: str


def recognise_benchmark(folder: str | os.PathLike) -> Recognition | None:
    """The registered benchmark whose published layout ``folder`` has, or ``None``.

    Features decide first (SGA18's ``vtx_5k/corres/sampleID.vts``; ``.map`` pair files;
    per-class folders with cross-category files; SMAL's split lists; ``kidNN`` shapes),
    then the release folder's published name (``FAUST_a`` ...), then the shape count
    (100: FAUST_r, 71: SCAPE_r). FAUST_r/FAUST_a and SCAPE_r/SCAPE_a share one layout:
    without the folder's name or the published count they are not told apart (``None``).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return None
    if is_sga18_faust_r(folder):
        return Recognition("faust_r", "FAUST_r", "SGA18 layout (vtx_5k/corres/sampleID.vts)")
    if is_sga18_tosca_r(folder):
        return Recognition("tosca_r", "TOSCA_r", "SGA18 layout (vtx_5k/corres/"
                           "CLASS_sampleID.vts)")

    def found(name: str, reason: str) -> Recognition:
        return Recognition(name, records()[name].title, reason)

    tests = sorted((r.recognise["order"], r.name, r.recognise) for r in records().values()
                   if r.recognise)
    for _, name, spec in tests:
        if _predicate(spec["test"])(folder):
            return found(name, spec["reason"])
    if not is_release(folder):
        return None
    layout = "/, ".join(release_mesh_dirs(folder)) + "/ and corres/"
    for bench in records().values():
        if folder.name.lower() in {f.lower() for f in bench.folders}:
            return found(bench.name, f"release layout ({layout}) in a folder named "
                                     f"{folder.name}")
    count = _count(folder)
    for bench in records().values():
        if bench.count is not None and count == bench.count:
            return found(bench.name, f"release layout ({layout}) with {count} shapes")
    return None


def _predicate(target: str):
    """The folder predicate a record's ``recognise.test`` names (``module:function``)."""
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)
