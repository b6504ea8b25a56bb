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
``shrec19_r`` (``SHREC19_r``)
    44 shapes; ground truth is per pair: ``corres/A_B.map`` holds, for each vertex of shape
    ``A``, the (1-based) vertex of shape ``B`` (ULRSSM ``PairShrec19Dataset``: ``first``
    is ``A``, ``second`` gets the map; AttentiveFMaps ``data/shrec19.py`` reads the same
    file and scores it from ``B``'s side). **Shape 40 is partial and is excluded** (both
    codebases skip every ``.map`` naming it): 407 of the 430 published pairs remain, and
    shape 40 is in no split but ``all`` (option ``exclude``; ``info`` records the counts).
    No training split (the field trains on FAUST_r and/or SCAPE_r).
``smal_r`` (``SMAL_r``)
    Two published splits, each a pair of name lists at the top of the release, chosen by
    ``split``: ``"cat"`` ``train_cat.txt``/``test_cat.txt`` (ULRSSM ``SingleSmalDataset``
    with ``category: true``, as in ``options/test/smal.yaml``: 29 train / 20 test) and
    ``"plain"`` ``train.txt``/``test.txt`` (``category: false``: 32 / 17); DUO-FM ships
    its SMAL_r split by folders instead (``shapes_train/`` 32, ``shapes_test/`` 17,
    nicolasdonati/DUO-FM ``data/SMAL_r``): ``"folders"``. One method's published number
    moves from 3.90 to 4.30 between the two splits. Every shape indexes the one SMAL
    template (one group: the names, ``cougar``, ``Davis_cow_00000``, ``muybridge_071_04``
    ..., do not name the animal consistently).
``dt4d_h`` (``DT4D_r`` in ULRSSM, ``DT4D-H`` in papers)
    Per-class folders ``off/CLASS/SHAPE.off`` and ``corres/CLASS/SHAPE.vts``; shapes and
    split from ``train.txt``/``test.txt`` (lines ``CLASS/SHAPE``; shape names keep that
    form); class ``pumpkinhulk`` is ignored as both codebases do (option
    ``exclude_classes``). Each class has its own template. ``pairs="intra"`` (default):
    pairs within a class (no pair list: the protocol's rule applies within classes;
    ULRSSM ``PairDT4DDataset`` takes every ordered pair of a class's test shapes, self-pairs
    included, AttentiveFMaps ``data/dt4dintra.py`` the unordered ones).
    ``pairs="inter"``: the class pairs that ``corres/cross_category_corres/C1_C2.vts``
    files link (row k = the point of C2's template matching point k of C1's, 1-based),
    every test shape of C1 to every test shape of C2 (``test_pairs``, in ULRSSM's order;
    AttentiveFMaps ``data/dt4dinter.py`` forms the same set).
``topkids`` (``TOPKIDS``)
    26 shapes ``kid00`` ... ``kid25`` in ``off/``; the i-th ``corres/*.vts`` (natural
    order) holds, for each vertex of shape i + 1, the (1-based) vertex of ``kid00``: 25
    published pairs ``kid00 -> kidXX`` (ULRSSM ``PairTopKidsDataset``). No training split
    (ULRSSM trains unsupervised on the same 26 shapes, ``options/train/topkids.yaml``).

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
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.datasets.base import Dataset, DatasetError, MeshRecord
from shapebench.datasets.layout import read_name_list
from shapebench.datasets.loaders import (
    find_dataset_dir,
    finish_dataset,
    list_meshes,
    natural_key,
    read_shapes,
    require_dataset_dir,
    require_files,
    split_name,
    vts_records,
)
from shapebench.datasets.recognise import (
    BENCHMARKS,
    CORRES,
    CROSS,
    MESH_DIR,
    RELEASE_SUFFIXES,
    SMAL_SPLITS,
    SPLIT_DIRS,
    is_dt4d,
    is_release,
    is_shrec19,
    is_smal,
    is_topkids,
    recognise_benchmark,
    release_mesh_dirs,
)
from shapebench.datasets.vts import check_index_base, read_vts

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


def _locate(benchmark: str, accept) -> Any:
    def locate(root: str | os.PathLike | None = None) -> Path | None:
        def ok(folder: Path) -> bool:
            if not accept(folder):
                return False
            found = recognise_benchmark(folder)
            return found is None or found.name == benchmark or folder.name in \
                BENCHMARKS[benchmark].folders
        return find_dataset_dir(root, ("", *BENCHMARKS[benchmark].folders), ok)
    return locate


def _require(root, benchmark: str, accept, expects: str) -> Path:
    folder = _locate(benchmark, accept)(root)
    if folder is not None:
        return folder
    bench = BENCHMARKS[benchmark]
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
        folder = _require(root, benchmark, is_release, _LAYOUT)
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


# -- SHREC'19_r -----------------------------------------------------------------------------
_MAP_NAME = re.compile(r"^(.+?)_(.+)$")


def load_shrec19_r(root: str | os.PathLike | None = None, *, exclude: Sequence[str] = ("40",),
                   index_base: int = 1, validate: bool = True, max_vertices: int | None = None,
                   normalize: str | None = None, cache: Any = None,
                   progress: bool = True) -> Dataset:
    """Load SHREC'19_r: ``off/`` meshes and ``corres/A_B.map`` pair ground truth.

    Shape 40 is partial and excluded by default, as ULRSSM (``PairShrec19Dataset``) and
    AttentiveFMaps (``data/shrec19.py``) exclude it: 407 of the release's 430 pairs.

    Parameters
    ----------
    root : str or Path, optional
        The release folder, or a folder holding ``SHREC19_r/``.
    exclude : sequence of str
        Shapes left out of the test split and of every pair (default ``("40",)``;
        ``()`` keeps all 430 pairs).
    index_base : {0, 1}
        Base of the ``.map`` files (published: 1).
    validate, max_vertices, normalize, cache, progress
        As for the other loaders.

    Returns
    -------
    Dataset
        Each shape its own template (identity ``template_to_vertex``);
        ``template_links[(A, B)]`` = rows ``(vertex of A, vertex of B)``;
        ``pair_scope="linked"``; ``test_pairs`` the ``.map`` pairs ``(A, B)`` in natural
        order; ``info`` says how many pairs were excluded and why.
    """
    check_index_base(index_base)
    folder = _require(root, "shrec19_r", is_shrec19, "off/ and corres/*.map")
    release = read_release(folder, "shrec19_r")
    records = identity_template_records(release, "shrec19_r", validate=validate,
                                        progress=progress, cache=cache)
    by_name = {r.name: r for r in records}
    excluded = {exclude} if isinstance(exclude, str) else {str(e) for e in exclude}
    unknown = sorted(excluded - set(by_name))
    if unknown:
        raise ValueError(f"shrec19_r: exclude names shapes the release does not have: {unknown}")
    map_files = sorted(release.corres.glob("*.map"),
                       key=lambda p: [natural_key(x) for x in p.stem.split("_", 1)])
    links, pairs, dropped = {}, [], 0
    for path in map_files:
        match = _MAP_NAME.match(path.stem)
        if match is None or match.group(1) not in by_name or match.group(2) not in by_name:
            raise DatasetError(f"{path}: a .map file must be named A_B after two shapes of "
                               f"{folder / MESH_DIR}")
        a, b = match.group(1), match.group(2)
        if a in excluded or b in excluded:
            dropped += 1
            continue
        na, nb = by_name[a].shape.n_vertices, by_name[b].shape.n_vertices
        target = read_vts(path, index_base, nb, expected_length=na)
        links[(a, b)] = np.stack([np.arange(na), target], axis=1)
        pairs.append((a, b))
    if not pairs:
        raise DatasetError(f"shrec19_r: {release.corres}: no .map pair files")
    names = [r.name for r in records]
    test = tuple(n for n in names if n not in excluded)
    splits = {"all": tuple(names), "train": (), "val": (), "test": test}
    info = {"loader": "shrec19_r", "layout": "release", "index_base": index_base,
            "ground_truth": "pair maps (.map)", "excluded": sorted(excluded),
            "excluded_reason": "partial shape (ULRSSM PairShrec19Dataset, AttentiveFMaps "
                               "data/shrec19.py)",
            "map_files": len(map_files), "published_pairs": len(pairs),
            "excluded_pairs": dropped}
    logger.info("shrec19_r: %d of %d pairs (%d excluded: shapes %s)", len(pairs),
                len(map_files), dropped, sorted(excluded))
    return finish_dataset("shrec19_r", records, splits, pairs, folder, info,
                          max_vertices=max_vertices, normalize=normalize, cache=cache,
                          progress=progress, template_links=links, pair_scope="linked")


# -- SMAL_r -------------------------------------------------------------------------------------


SMAL_SCHEMES = ("auto", *SMAL_SPLITS, "folders")


def _is_smal_release(folder: Path) -> bool:
    """SMAL_r with split lists, or split by folders (DUO-FM) in a folder named SMAL_r."""
    return is_smal(folder) or (is_release(folder) and folder.name.lower() == "smal_r")


def load_smal_r(root: str | os.PathLike | None = None, *, split: str = "auto",
                index_base: int = 1, symmetric: bool = True, validate: bool = True,
                max_vertices: int | None = None, normalize: str | None = None,
                cache: Any = None, progress: bool = True) -> Dataset:
    """Load SMAL_r with one of its published splits.

    Parameters
    ----------
    root : str or Path, optional
        The release folder, or a folder holding ``SMAL_r/``.
    split : {"auto", "cat", "plain", "folders"}
        ``"cat"``: ``train_cat.txt``/``test_cat.txt`` (ULRSSM's ``category: true``, its
        test config's choice; 29 / 20); ``"plain"``: ``train.txt``/``test.txt`` (32 /
        17); ``"folders"``: ``shapes_train/``/``shapes_test/`` (DUO-FM's release,
        nicolasdonati/DUO-FM ``data/SMAL_r``: 32 / 17). ``"auto"`` (default): the first
        of ``"cat"``, ``"plain"``, ``"folders"`` the release has; ``info["split"]`` names
        the one used. Every split present is also a named split (``cat_train``,
        ``cat_test``, ``plain_train`` ..., ``folders_train`` ...).
    index_base, symmetric, validate, max_vertices, normalize, cache, progress
        As for the other loaders.

    Returns
    -------
    Dataset
        One group and one template (every ``.vts`` indexes the SMAL template, so every
        pair, across animals too, has ground truth); no pair list (a protocol's rule
        applies to the test shapes, in split-file order: ULRSSM pairs all 400 ordered
        pairs of the 20 ``test_cat.txt`` shapes).
    """
    check_index_base(index_base)
    if split not in SMAL_SCHEMES:
        raise ValueError(f"smal_r: unknown split {split!r}; choose one of {list(SMAL_SCHEMES)} "
                         f"({', '.join(f'{k}: {a}/{b}' for k, (a, b) in SMAL_SPLITS.items())}, "
                         "folders: shapes_train/shapes_test)")
    folder = _require(root, "smal_r", _is_smal_release,
                      "off/ with train_cat.txt/test_cat.txt or train.txt/test.txt (or "
                      "shapes_train/, shapes_test/), and corres/*.vts")
    lists: dict[str, tuple[str, ...]] = {}
    for scheme, files in SMAL_SPLITS.items():
        present = [(folder / f).is_file() for f in files]
        if all(present):
            for role, f in zip(("train", "test"), files, strict=True):
                lists[f"{scheme}_{role}"] = read_name_list(folder / f)
        elif scheme == split:
            missing = [f for f, ok in zip(files, present, strict=True) if not ok]
            raise DatasetError(f"smal_r: {folder}: split {split!r} needs {' and '.join(files)}; "
                               f"missing {', '.join(missing)}")
    if lists:
        names = list(dict.fromkeys(n for members in lists.values() for n in members))
        release = read_release(folder, "smal_r", names=names)
    else:
        release = read_release(folder, "smal_r")
        names = list(release.names)
    for role, members in release.folder_splits.items():
        lists[f"folders_{role}"] = members
    if split == "auto":
        split = next((s for s in ("cat", "plain", "folders") if f"{s}_test" in lists), "")
    if f"{split}_test" not in lists:
        raise DatasetError(f"smal_r: {folder}: no split {split or 'file or folder'!r} "
                           f"(found: {sorted({k.rsplit('_', 1)[0] for k in lists}) or 'none'})")
    metadata = [{"index": i} for i in range(len(names))]
    records = release_vts_records(release, "smal_r", index_base=index_base,
                                  symmetric=symmetric, groups=["all"] * len(names),
                                  templates=["smal"] * len(names), metadata=metadata,
                                  validate=validate, progress=progress, cache=cache)
    splits = {"all": tuple(names), **lists, "train": lists.get(f"{split}_train", ()),
              "val": (), "test": lists[f"{split}_test"]}
    info = {"loader": "smal_r", "layout": "release", "split": split,
            "split_files": list(SMAL_SPLITS.get(split, ("shapes_train/", "shapes_test/"))),
            "index_base": index_base, "vts_semantics": "samples",
            "template_points": int(records[0].n_template), "published_pairs": 0}
    return finish_dataset("smal_r", records, splits, (), folder, info,
                          max_vertices=max_vertices, normalize=normalize, cache=cache,
                          progress=progress)


# -- DT4D-H ---------------------------------------------------------------------------------
DT4D_PAIRS = ("intra", "inter")


def load_dt4d_h(root: str | os.PathLike | None = None, *, pairs: str = "intra",
                exclude_classes: Sequence[str] = ("pumpkinhulk",), index_base: int = 1,
                symmetric: bool = True, validate: bool = True, max_vertices: int | None = None,
                normalize: str | None = None, cache: Any = None,
                progress: bool = True) -> Dataset:
    """Load DT4D-H (ULRSSM's ``DT4D_r``): per-class folders, intra- or inter-class pairs.

    Parameters
    ----------
    root : str or Path, optional
        The release folder, or a folder holding ``DT4D_r/`` (or ``DT4D-H/``).
    pairs : {"intra", "inter"}
        Which benchmark (module docstring): pairs within a class, or the class pairs
        linked by ``corres/cross_category_corres/C1_C2.vts``.
    exclude_classes : sequence of str
        Classes skipped (default ``("pumpkinhulk",)``, as both codebases do).
    index_base, symmetric, validate, max_vertices, normalize, cache, progress
        As for the other loaders.

    Returns
    -------
    Dataset
        Shapes named ``CLASS/SHAPE``; group and template = class; ``template_links`` from
        the cross-category files; ``pair_scope`` ``"template"`` (intra) or ``"linked"``
        (inter, with ``test_pairs`` the linked test pairs).
    """
    check_index_base(index_base)
    if pairs not in DT4D_PAIRS:
        raise ValueError(f"dt4d_h: unknown pairs {pairs!r}; choose one of {list(DT4D_PAIRS)}")
    folder = _require(root, "dt4d_h", is_dt4d,
                      "off/CLASS/*.off, corres/CLASS/*.vts, train.txt and test.txt")
    skip = {exclude_classes} if isinstance(exclude_classes, str) else \
        {str(c) for c in exclude_classes}
    lists = {}
    for role in ("train", "test"):
        path = folder / f"{role}.txt"
        if role == "train" and not path.is_file():
            lists[role] = ()
            continue
        names = read_name_list(path)
        for name in names:
            if name.count("/") != 1:
                raise DatasetError(f"{path}: {name!r} is not CLASS/SHAPE")
        lists[role] = tuple(n for n in names if n.split("/")[0] not in skip)
    names = list(dict.fromkeys(lists["train"] + lists["test"]))
    release = read_release(folder, "dt4d_h", names=names)
    classes = [n.split("/")[0] for n in names]
    metadata = [{"index": i, "class": c} for i, c in enumerate(classes)]
    records = release_vts_records(release, "dt4d_h", index_base=index_base,
                                  symmetric=symmetric, groups=classes, templates=classes,
                                  metadata=metadata, validate=validate, progress=progress,
                                  cache=cache)
    sizes = {r.template: r.n_template for r in records}
    links = {}
    cross = release.corres / CROSS
    cross_files = sorted(cross.glob("*.vts")) if cross.is_dir() else []
    for path in cross_files:
        parts = path.stem.split("_")
        if len(parts) != 2:
            raise DatasetError(f"{path}: a cross-category file must be named C1_C2.vts")
        c1, c2 = parts
        if c1 in skip or c2 in skip or c1 not in sizes or c2 not in sizes:
            continue
        target = read_vts(path, index_base, sizes[c2], expected_length=sizes[c1])
        links[(c1, c2)] = np.stack([np.arange(sizes[c1]), target], axis=1)
    test_pairs: list[tuple[str, str]] = []
    if pairs == "inter":
        if not links:
            raise DatasetError(f"dt4d_h: {cross}: no cross-category files linking two loaded "
                               "classes (pairs='inter' needs them)")
        test_names = set(lists["test"])
        test = [r for r in records if r.name in test_names]
        test_pairs = [(a.name, b.name) for a in test for b in test
                      if (a.template, b.template) in links]
    splits = {"all": tuple(names), "train": lists["train"], "val": (), "test": lists["test"]}
    info = {"loader": "dt4d_h", "layout": "release", "pairs": pairs,
            "excluded_classes": sorted(skip), "index_base": index_base,
            "vts_semantics": "samples", "template_points": sizes,
            "cross_category_files": len(cross_files), "linked_classes": len(links),
            "published_pairs": len(test_pairs)}
    return finish_dataset("dt4d_h", records, splits, test_pairs, folder, info,
                          max_vertices=max_vertices, normalize=normalize, cache=cache,
                          progress=progress, template_links=links,
                          pair_scope="linked" if pairs == "inter" else "template")


# -- TOPKIDS --------------------------------------------------------------------------------
def load_topkids(root: str | os.PathLike | None = None, *, index_base: int = 1,
                 validate: bool = True, max_vertices: int | None = None,
                 normalize: str | None = None, cache: Any = None,
                 progress: bool = True) -> Dataset:
    """Load TOPKIDS: ``off/kidNN`` meshes, 25 pairs ``kid00 -> kidXX``.

    The i-th ``corres/*.vts`` (ordered by the number ending its name, as ULRSSM's
    ``sort_list`` orders them) holds one row per vertex of the (i+1)-th shape: the vertex
    of the first shape (``kid00``) it matches (ULRSSM ``PairTopKidsDataset``). Each file
    must be as long as its shape's vertex count, and a file whose name ends in a number
    must end in its positional shape's.

    Parameters
    ----------
    root : str or Path, optional
        The release folder, or a folder holding ``TOPKIDS/``.
    index_base, validate, max_vertices, normalize, cache, progress
        As for the other loaders.
    """
    check_index_base(index_base)
    folder = _require(root, "topkids", is_topkids, "off/kidNN.off and corres/*.vts")
    release = read_release(folder, "topkids")
    records = identity_template_records(release, "topkids", validate=validate,
                                        progress=progress, cache=cache)
    # ULRSSM's sort_list: by the number ending the name (then the name, for ties)
    files = sorted(release.corres.glob("*.vts"),
                   key=lambda p: (-1 if split_name(p.stem)[1] is None else split_name(p.stem)[1],
                                  p.stem))
    if len(files) != len(records) - 1:
        raise DatasetError(f"topkids: {release.corres}: {len(files)} .vts files for "
                           f"{len(records)} shapes; the release pairs the first shape with "
                           f"each other one, so it needs {len(records) - 1}")
    reference = records[0]
    links, pairs = {}, []
    for path, record in zip(files, records[1:], strict=True):
        number, expected = split_name(path.stem)[1], split_name(record.name)[1]
        if number is not None and expected is not None and number != expected:
            raise DatasetError(f"{path}: its name ends in {number} but it is file "
                               f"{files.index(path) + 1} in order, which pairs "
                               f"{reference.name} with {record.name}")
        to_reference = read_vts(path, index_base, reference.shape.n_vertices,
                                expected_length=record.shape.n_vertices)
        links[(reference.name, record.name)] = np.stack(
            [to_reference, np.arange(record.shape.n_vertices)], axis=1)
        pairs.append((reference.name, record.name))
    names = [r.name for r in records]
    splits = {"all": tuple(names), "train": (), "val": (), "test": tuple(names)}
    info = {"loader": "topkids", "layout": "release", "index_base": index_base,
            "ground_truth": "pair maps (.vts, kid00 -> kidXX)", "published_pairs": len(pairs)}
    return finish_dataset("topkids", records, splits, pairs, folder, info,
                          max_vertices=max_vertices, normalize=normalize, cache=cache,
                          progress=progress, template_links=links, pair_scope="linked")


# -- where each release is ------------------------------------------------------------------
locate_faust_a = _locate("faust_a", is_release)
locate_scape_a = _locate("scape_a", is_release)
locate_scape_r = _locate("scape_r", is_release)
locate_shrec19_r = _locate("shrec19_r", is_shrec19)
locate_smal_r = _locate("smal_r", _is_smal_release)
locate_dt4d_h = _locate("dt4d_h", is_dt4d)
locate_topkids = _locate("topkids", is_topkids)
