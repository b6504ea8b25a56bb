"""The field's benchmarks whose ground truth is per pair, per class or a pair list:
SHREC'19_r, SMAL_r, DT4D-H and TOPKIDS, read from their releases as published by the
shared release reader of :mod:`~shapebench.datasets.release` (whose docstring has the
layout and the FAUST/SCAPE benchmarks). Their releases:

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
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.layout import read_name_list
from shapebench.datasets.loaders import (
    finish_dataset,
    natural_key,
    split_name,
)
from shapebench.datasets.recognise import (
    CROSS,
    MESH_DIR,
    SMAL_SPLITS,
    is_dt4d,
    is_release,
    is_shrec19,
    is_smal,
    is_topkids,
)
from shapebench.datasets.release import (
    identity_template_records,
    locate_release,
    read_release,
    release_vts_records,
    require_release,
)
from shapebench.datasets.vts import check_index_base, read_vts

logger = logging.getLogger(__name__)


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
    folder = require_release(root, "shrec19_r", is_shrec19, "off/ and corres/*.map")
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
    folder = require_release(root, "smal_r", _is_smal_release,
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
    folder = require_release(root, "dt4d_h", is_dt4d,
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
    folder = require_release(root, "topkids", is_topkids, "off/kidNN.off and corres/*.vts")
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
locate_shrec19_r = locate_release("shrec19_r", is_shrec19)
locate_smal_r = locate_release("smal_r", _is_smal_release)
locate_dt4d_h = locate_release("dt4d_h", is_dt4d)
locate_topkids = locate_release("topkids", is_topkids)
