"""The field's benchmarks by name, read from their releases as published.

The deep functional-map codebases (ULRSSM and its family: DeepShapeMatchingKit,
HybridFMaps, DeepFAFM; DUO-FM, AttentiveFMaps) ship their benchmarks in one layout, read
here by one reader (:func:`read_release`) shared by every benchmark::

    NAME/off/SHAPE.off                 meshes (ULRSSM); or
    NAME/shapes_train/SHAPE.off        meshes split by folder, and
    NAME/shapes_test/SHAPE.off
    NAME/corres/SHAPE.vts              row k = vertex (1-based) of template point k
    NAME/corres/SHAPE.sym.vts          the same for the left-right flipped template (optional)

``.obj`` and ``.ply`` meshes load too (AttentiveFMaps' SMAL_r and DT4D-H are ``.obj``);
``.off`` wins where a name exists in several formats. The benchmarks (registry name, the
release folder, its published split and test pairs; sources are the publishers' files):

``faust_r`` (``FAUST_r``; :mod:`~shapebench.datasets.faust_r` also reads the SGA18 release)
    100 shapes, train the first 80 by file order, test the last 20
    (ULRSSM ``datasets/shape_dataset.py::SingleFaustDataset``; AttentiveFMaps
    ``data/faust.py``: ``TRAIN_IDX = 0..79``, ``TEST_IDX = 80..99``). In a
    ``shapes_train``/``shapes_test`` release the folders are the split.
``scape_r`` (``SCAPE_r``)
    71 shapes (``mesh000`` ... ``mesh071`` without ``mesh051``, which no SCAPE release
    has), train the first 51, test the last 20 (``SingleScapeDataset``; AttentiveFMaps
    ``data/scape.py``; the GeomFmaps authors in LIX-shape-analysis/GeomFmaps issue #8:
    "0, ..., 50 train, 52, ..., 71 test").
``faust_a``, ``scape_a`` (``FAUST_a``, ``SCAPE_a``: anisotropic remeshings)
    The 20 test shapes (``tr_reg_080`` ... ``tr_reg_099``; ``mesh052`` ... ``mesh071``)
    in ``shapes_test/`` with ``corres/`` (nicolasdonati/DUO-FM ``data/FAUST_a``,
    ``data/SCAPE_a``); ULRSSM reads them from ``off/`` (``options/test/faust_a.yaml``,
    ``scape_a.yaml``: ``PairDataset`` over the whole folder). Every shape is a test shape;
    no training split.
``shrec19_r``, ``smal_r``, ``dt4d_h``, ``topkids``
    :mod:`~shapebench.datasets.release_pairs` (benchmarks with per-pair ground truth, pair
    lists or per-class templates), on this module's reader.

Checked against a published release (DUO-FM's ``data/``): FAUST_a, SCAPE_a and SMAL_r's
file names and folders. Uncertain (checked against the publishers' code only, not a
release): the FAUST_r / SCAPE_r ``off/`` names, the DT4D-H names, SHREC'19_r's layout
(DUO-FM's ``groundtruth/`` and ``test_pairs.txt`` variant is not read), and TOPKIDS'
``.vts`` file names (read by position, as ULRSSM does; a file whose name ends in a number
must end in its positional shape's).

Where the files are: ``root`` (else ``$SHAPEBENCH_DATA``) itself, or the release folder
under it by its published name (``FAUST_a``, ``SHREC19_r`` ...: :attr:`Benchmark.folders`).
The layouts' predicates and :func:`~shapebench.datasets.recognise.recognise_benchmark`
(which benchmark a folder's layout is the release of; ``shapebench datasets inspect``
shows it) are in :mod:`~shapebench.datasets.recognise`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.datasets.base import Dataset, DatasetError, MeshRecord
from shapebench.datasets.field import records
from shapebench.datasets.loaders import (
    find_dataset_dir,
    finish_dataset,
    list_meshes,
    read_shapes,
    require_dataset_dir,
    require_files,
    vts_records,
)
from shapebench.datasets.recognise import (
    CORRES,
    MESH_DIR,
    RELEASE_SUFFIXES,
    SPLIT_DIRS,
    is_release,
    recognise_benchmark,
    release_mesh_dirs,
)
from shapebench.datasets.vts import check_index_base

logger = logging.getLogger(__name__)


# -- the shared reader --------------------------------------------------------------------
@dataclass(frozen=True)
class Release:
    """The files of one release folder.

    Attributes
    ----------
    folder : Path
    names : tuple of str
        Shape names in release order (``CLASS/SHAPE`` for per-class folders).
    paths : tuple of Path
        The mesh file of each name.
    folder_splits : dict split -> tuple of names
        ``train``/``test`` from ``shapes_train``/``shapes_test`` (empty for ``off/``).
    corres : Path
        The ground-truth folder.
    mesh_dirs : tuple of str
        The mesh folders read, relative to ``folder``.
    """

    folder: Path
    names: tuple[str, ...]
    paths: tuple[Path, ...]
    folder_splits: dict[str, tuple[str, ...]] = field(default_factory=dict)
    corres: Path | None = None
    mesh_dirs: tuple[str, ...] = ()


def read_release(folder: Path, dataset: str, names: Sequence[str] | None = None) -> Release:
    """List a release's meshes (and check its ground-truth folder exists).

    Parameters
    ----------
    folder : Path
    dataset : str
        For messages.
    names : sequence of str, optional
        The shapes to read, as named by the release's lists (``CLASS/SHAPE`` allowed):
        each is ``off/NAME`` with one of :data:`RELEASE_SUFFIXES`. Default: every mesh of
        the mesh folders, in natural order per folder (``shapes_train`` first).

    Raises
    ------
    DatasetError
        No mesh folder, a listed shape without a mesh, a name in two folders, or no
        ``corres/`` folder.
    """
    corres = folder / CORRES
    if not corres.is_dir():
        raise DatasetError(f"{dataset}: {corres}: ground-truth folder not found (the release "
                           f"layout has {CORRES}/ beside {MESH_DIR}/ or shapes_train/, "
                           "shapes_test/)")
    if names is not None:
        paths = []
        for name in names:
            found = [folder / MESH_DIR / f"{name}{s}" for s in RELEASE_SUFFIXES]
            found = [p for p in found if p.is_file()]
            if not found:
                raise DatasetError(f"{dataset}: {folder / MESH_DIR / name}.off: mesh of listed "
                                   f"shape {name!r} not found")
            paths.append(found[0])
        return Release(folder, tuple(names), tuple(paths), {}, corres, (MESH_DIR,))
    dirs = release_mesh_dirs(folder)
    if not dirs:
        raise DatasetError(f"{dataset}: {folder}: no meshes in {MESH_DIR}/ or "
                           f"{'/, '.join(SPLIT_DIRS.values())}/ (the release layout)")
    paths, seen, splits = [], {}, {}
    off = folder / MESH_DIR
    if dirs == [MESH_DIR] and not list_meshes(off, RELEASE_SUFFIXES):  # per-class folders
        classes = sorted((p for p in off.iterdir() if p.is_dir()), key=lambda p: p.name)
        paths = [path for c in classes for path in list_meshes(c, RELEASE_SUFFIXES)]
        names = tuple(f"{p.parent.name}/{p.stem}" for p in paths)
        return Release(folder, names, tuple(paths), {}, corres, (MESH_DIR,))
    for sub in dirs:
        found = list_meshes(folder / sub, RELEASE_SUFFIXES)
        for path in found:
            if path.stem in seen:
                raise DatasetError(f"{dataset}: shape {path.stem!r} is in two mesh folders: "
                                   f"{seen[path.stem]} and {path}")
            seen[path.stem] = path
        paths += found
        for split, name in SPLIT_DIRS.items():
            if sub == name:
                splits[split] = tuple(p.stem for p in found)
    return Release(folder, tuple(p.stem for p in paths), tuple(paths), splits, corres,
                   tuple(dirs))


def _sym_paths(corres: Path, names: Sequence[str], symmetric: bool) -> list[Path | None] | None:
    if not symmetric:
        return None
    paths = [corres / f"{n}.sym.vts" for n in names]
    return [p if p.is_file() else None for p in paths]


def release_vts_records(release: Release, dataset: str, *, index_base: int, symmetric: bool,
                        groups: Sequence[str], templates: Sequence[str],
                        metadata: Sequence[dict], validate: bool, progress: bool,
                        cache: Any) -> list[MeshRecord]:
    """Records with ``corres/NAME.vts`` ground truth ("samples" semantics: every file of a
    template equally long), named as the release names them."""
    vts_paths = [release.corres / f"{n}.vts" for n in release.names]
    require_files(vts_paths, "ground-truth .vts file")
    shapes = read_shapes(release.paths, validate=validate, progress=progress, cache=cache,
                         desc=dataset)
    records = vts_records(shapes, vts_paths, groups, metadata, index_base=index_base,
                          semantics="samples",
                          symmetric_paths=_sym_paths(release.corres, release.names, symmetric),
                          templates=templates)
    return [r if r.name == n else replace(r, name=n)
            for r, n in zip(records, release.names, strict=True)]


def identity_template_records(release: Release, dataset: str, *, validate: bool,
                              progress: bool, cache: Any) -> list[MeshRecord]:
    """Records whose template is the shape itself (identity ``template_to_vertex``), for
    releases whose ground truth is per pair (SHREC'19_r, TOPKIDS)."""
    shapes = read_shapes(release.paths, validate=validate, progress=progress, cache=cache,
                         desc=dataset)
    return [MeshRecord(n, s, np.arange(s.n_vertices), None, "all", {"index": i}, n)
            for i, (n, s) in enumerate(zip(release.names, shapes, strict=True))]


def order_split(names: Sequence[str], n_train: int, n_test: int, dataset: str,
                where: Path) -> dict[str, tuple[str, ...]]:
    """The published split by file order: the first ``n_train`` shapes train, the last
    ``n_test`` test; the release must hold exactly ``n_train + n_test`` shapes."""
    if len(names) != n_train + n_test:
        raise DatasetError(f"{dataset}: {where}: {len(names)} shapes, but the published split "
                           f"({n_train} train / {n_test} test by file order) needs "
                           f"{n_train + n_test}; pass split='all' to evaluate every shape")
    return {"train": tuple(names[:n_train]), "test": tuple(names[n_train:])}


def _splits(names: Sequence[str], published: dict[str, tuple[str, ...]],
            split: str) -> dict[str, tuple[str, ...]]:
    """``train``/``val``/``test`` for ``split`` ("published" or "all"), plus named
    ``published_train``/``published_test`` and ``all``."""
    out = {"all": tuple(names), "published_train": published.get("train", ()),
           "published_test": published.get("test", ())}
    if split == "all":
        out.update(train=(), val=(), test=tuple(names))
    else:
        out.update(train=out["published_train"], val=(), test=out["published_test"])
    return out


def locate_release(benchmark: str, accept) -> Any:
    """A ``locate(root=None) -> Path | None`` for ``benchmark``: ``root`` (else
    ``$SHAPEBENCH_DATA``) or its release folder by published name, where ``accept`` holds."""
    def locate(root: str | os.PathLike | None = None) -> Path | None:
        def ok(folder: Path) -> bool:
            if not accept(folder):
                return False
            found = recognise_benchmark(folder)
            return found is None or found.name == benchmark or folder.name in \
                records()[benchmark].folders
        return find_dataset_dir(root, ("", *records()[benchmark].folders), ok)
    return locate


def require_release(root, benchmark: str, accept, expects: str) -> Path:
    """The release folder of ``benchmark`` (:func:`locate_release`), else a
    :class:`DatasetError` naming where it looked and the layout it ``expects``."""
    folder = locate_release(benchmark, accept)(root)
    if folder is not None:
        return folder
    bench = records()[benchmark]
    return require_dataset_dir(root, ("", *bench.folders), lambda f: False, benchmark, expects,
                               hint=f"the {bench.title} release layout: {expects}")


_LAYOUT = "off/ (or shapes_train/, shapes_test/) and corres/*.vts"


# -- FAUST_r, FAUST_a, SCAPE_r, SCAPE_a ---------------------------------------------------
def _load_vts_benchmark(benchmark: str, root, split: str, order: tuple[int, int] | None,
                        index_base: int, symmetric: bool, validate: bool, max_vertices,
                        normalize, cache, progress, folder: Path | None = None) -> Dataset:
    check_index_base(index_base)
    if split not in ("published", "all"):
        raise ValueError(f"{benchmark}: unknown split {split!r}; choose one of "
                         "['all', 'published']")
    if folder is None:
        folder = require_release(root, benchmark, is_release, _LAYOUT)
    release = read_release(folder, benchmark)
    names = list(release.names)
    if release.folder_splits:
        published = {"train": release.folder_splits.get("train", ()),
                     "test": release.folder_splits.get("test", ())}
        how = "folders"
    elif order is not None and (split != "all" or len(names) == sum(order)):
        published = order_split(names, *order, benchmark, folder / MESH_DIR)
        how = f"file order {order[0]}/{order[1]}"
    else:
        published = {"train": (), "test": tuple(names)}
        how = "every shape a test shape"
    metadata = [{"index": i} for i in range(len(names))]
    records = release_vts_records(release, benchmark, index_base=index_base,
                                  symmetric=symmetric, groups=["all"] * len(names),
                                  templates=["all"] * len(names), metadata=metadata,
                                  validate=validate, progress=progress, cache=cache)
    info = {"loader": benchmark, "layout": "release", "mesh_dirs": list(release.mesh_dirs),
            "split": split, "published_split": how, "index_base": index_base,
            "vts_semantics": "samples", "template_points": int(records[0].n_template),
            "published_pairs": 0}
    return finish_dataset(benchmark, records, _splits(names, published, split), (),
                          folder, info, max_vertices=max_vertices, normalize=normalize,
                          cache=cache, progress=progress)


def load_faust_r_release(folder: Path, *, split: str, index_base: int, symmetric: bool,
                         validate: bool, max_vertices, normalize, cache, progress) -> Dataset:
    """FAUST_r in the release layout (``faust_r`` calls it; see the module docstring).

    ``split`` takes the FAUST schemes of :mod:`~shapebench.datasets.faust` (``"paper"``,
    ``"ren"``, ``"all"``); ``"ren"`` is the published 80/20 split, which in a
    ``shapes_train``/``shapes_test`` release is its folders.
    """
    from shapebench.datasets.faust import faust_metadata, faust_splits

    check_index_base(index_base)
    release = read_release(folder, "faust_r")
    names = list(release.names)
    if len(names) != 100:
        raise DatasetError(f"faust_r: {folder}: {len(names)} shapes, the FAUST_r release has "
                           "100 (80 train / 20 test); a FAUST_a release loads as 'faust_a'")
    metadata = [faust_metadata(n, p) for n, p in zip(names, release.paths, strict=True)]
    records = release_vts_records(release, "faust_r", index_base=index_base,
                                  symmetric=symmetric, groups=["all"] * 100,
                                  templates=["all"] * 100, metadata=metadata,
                                  validate=validate, progress=progress, cache=cache)
    splits = faust_splits(records, split, "faust_r")
    if release.folder_splits:  # the release's folders are its published split
        splits["ren_train"] = release.folder_splits.get("train", ())
        splits["ren_test"] = release.folder_splits.get("test", ())
        if split == "ren":
            splits["train"], splits["test"] = splits["ren_train"], splits["ren_test"]
    info = {"loader": "faust_r", "layout": "release", "mesh_dirs": list(release.mesh_dirs),
            "split": split, "published_split": "ren (80/20 by file order)",
            "index_base": index_base, "vts_semantics": "samples",
            "template_points": {"all": int(records[0].n_template)}, "published_pairs": 0}
    return finish_dataset("faust_r", records, splits, (), folder, info,
                          max_vertices=max_vertices, normalize=normalize, cache=cache,
                          progress=progress)


def load_faust_a(root: str | os.PathLike | None = None, *, split: str = "published",
                 index_base: int = 1, symmetric: bool = True, validate: bool = True,
                 max_vertices: int | None = None, normalize: str | None = None,
                 cache: Any = None, progress: bool = True) -> Dataset:
    """Load FAUST_a (module docstring): ``corres/*.vts`` 1-based, optional ``.sym.vts``.

    Parameters
    ----------
    root : str or Path, optional
        The release folder, or a folder holding ``FAUST_a/``.
    split : {"published", "all"}
        ``"published"``: ``shapes_train``/``shapes_test`` where the release has them,
        else every shape a test shape; ``"all"``: every shape a test shape.
    index_base, symmetric, validate, max_vertices, normalize, cache, progress
        As for :func:`shapebench.datasets.faust_r.load_faust_r`.
    """
    return _load_vts_benchmark("faust_a", root, split, None, index_base, symmetric, validate,
                               max_vertices, normalize, cache, progress)


def load_scape_a(root: str | os.PathLike | None = None, *, split: str = "published",
                 index_base: int = 1, symmetric: bool = True, validate: bool = True,
                 max_vertices: int | None = None, normalize: str | None = None,
                 cache: Any = None, progress: bool = True) -> Dataset:
    """Load SCAPE_a; as :func:`load_faust_a`."""
    return _load_vts_benchmark("scape_a", root, split, None, index_base, symmetric, validate,
                               max_vertices, normalize, cache, progress)


def load_scape_r(root: str | os.PathLike | None = None, *, split: str = "published",
                 index_base: int = 1, symmetric: bool = True, validate: bool = True,
                 max_vertices: int | None = None, normalize: str | None = None,
                 cache: Any = None, progress: bool = True) -> Dataset:
    """Load SCAPE_r: 71 shapes, 51 train / 20 test by file order (or by its folders).

    Parameters are those of :func:`load_faust_a`; ``split="published"`` is the 51/20
    split (an ``off/`` release with another shape count is an error naming it).
    """
    return _load_vts_benchmark("scape_r", root, split, (51, 20), index_base, symmetric,
                               validate, max_vertices, normalize, cache, progress)


# -- where each release is ------------------------------------------------------------------
locate_faust_a = locate_release("faust_a", is_release)
locate_scape_a = locate_release("scape_a", is_release)
locate_scape_r = locate_release("scape_r", is_release)
