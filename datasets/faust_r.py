"""The remeshed datasets of Ren et al. 2018: ``faust_r``, ``tosca_r``, ``tosca_r_noniso``.

Layout (the publishers' own)::

    FOLDER/test_pairs.txt             published evaluation pairs, "NAME_A<TAB>NAME_B"
    FOLDER/vtx_5k/NAME.off            ~5,000 vertices, each shape remeshed independently
    FOLDER/vtx_5k/corres/NAME.vts     row k = vertex (1-based) matching template sample k
    FOLDER/vtx_5k/corres/NAME.sym.vts the same for the left-right mirrored template
    FOLDER/vtx_5k/corres/sampleID.vts        FAUST: template vertex of each sample
    FOLDER/vtx_5k/corres/CLASS_sampleID.vts  TOSCA: the same, per class

Ground truth is ``"samples"`` semantics (:mod:`shapebench.datasets.vts`): every
``NAME.vts`` of a group has one row per template sample, and the ``sampleID`` file
(when present) fixes that count. ``NAME.sym.vts`` becomes ``symmetric_to_vertex``.

Where the files are: ``root`` (else ``$SHAPEBENCH_DATA``), then below it

* ``faust_r``: ``FAUST``, ``SGA18/FAUST``, ``FAUST_r`` (a folder whose ``vtx_5k/corres``
  holds ``sampleID.vts``; else the ULRSSM-family release of
  :mod:`~shapebench.datasets.release`, ``off/`` or ``shapes_train/``, ``shapes_test/``
  with ``corres/NAME.vts``);
* ``tosca_r``: ``TOSCA_Isometric``, ``SGA18/TOSCA_Isometric``, ``TOSCA_r`` (a folder whose
  ``vtx_5k/corres`` holds ``CLASS_sampleID.vts`` files);
* ``tosca_r_noniso``: ``TOSCA_nonIsometric``, ``SGA18/TOSCA_nonIsometric``,
  ``TOSCA_NonIsometric``, ``SGA18/TOSCA_NonIsometric`` (a folder whose ``vtx_5k/corres``
  holds ``.vts`` files).

Groups: one (``"all"``) for FAUST_r; the class (name prefix) for TOSCA. Templates (which
shapes have ground truth between them): FAUST_r one; TOSCA_r one per class (its
``CLASS_sampleID.vts``). The SGA18 TOSCA_nonIsometric release has no ``sampleID`` file:
its ``NAME.vts`` rows all index one template shared across classes, and every published
pair is cross-class (gorilla-man, gorilla-woman ...). ``tosca_r_noniso`` therefore takes
``template``: ``"auto"`` (default) is per class when every class has a
``CLASS_sampleID.vts``, else one shared template when every ``.vts`` file has the same
number of rows (or a ``sampleID.vts`` fixes it), else a clear error; ``"shared"`` and
``"class"`` force either.

Splits: see :mod:`shapebench.datasets.faust` (FAUST) and :mod:`shapebench.datasets.tosca`
(TOSCA).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.faust import faust_metadata, faust_splits
from shapebench.datasets.loaders import (
    find_dataset_dir,
    finish_dataset,
    list_meshes,
    published_pairs,
    read_shapes,
    require_dataset_dir,
    require_files,
    vts_records,
)
from shapebench.datasets.recognise import (
    is_faust_r_release,
    is_sga18_faust_r,
    is_sga18_tosca_r,
    recognise_benchmark,
)
from shapebench.datasets.tosca import tosca_metadata, tosca_splits
from shapebench.datasets.vts import read_vts

logger = logging.getLogger(__name__)

FAUST_R_SUBDIRS = ("", "FAUST", "SGA18/FAUST", "FAUST_r")
TOSCA_R_SUBDIRS = ("", "TOSCA_Isometric", "SGA18/TOSCA_Isometric", "TOSCA_r")
TOSCA_R_NONISO_SUBDIRS = ("", "TOSCA_nonIsometric", "SGA18/TOSCA_nonIsometric",
                          "TOSCA_NonIsometric", "SGA18/TOSCA_NonIsometric")


def _corres(folder: Path) -> Path:
    return folder / "vtx_5k" / "corres"


_is_faust_r = is_sga18_faust_r
_is_tosca_r = is_sga18_tosca_r


def _is_faust_r_release(folder: Path) -> bool:
    """The ULRSSM-family release (``off/`` or ``shapes_train``/``shapes_test``, ``corres/``,
    100 shapes) that no other benchmark's layout or folder name claims."""
    if not is_faust_r_release(folder):
        return False
    found = recognise_benchmark(folder)
    return found is None or found.name == "faust_r"


def locate_faust_r(root: str | os.PathLike | None = None) -> Path | None:
    """The SGA18 release (searched first), else the ULRSSM-family release."""
    return (find_dataset_dir(root, FAUST_R_SUBDIRS, _is_faust_r)
            or find_dataset_dir(root, FAUST_R_SUBDIRS, _is_faust_r_release))


def locate_tosca_r(root: str | os.PathLike | None = None) -> Path | None:
    return find_dataset_dir(root, TOSCA_R_SUBDIRS, _is_tosca_r)


def _is_ren_layout(folder: Path) -> bool:
    corres = _corres(folder)
    return corres.is_dir() and any(corres.glob("*.vts")) and any((folder / "vtx_5k").glob("*.off"))


def locate_tosca_r_noniso(root: str | os.PathLike | None = None) -> Path | None:
    return find_dataset_dir(root, TOSCA_R_NONISO_SUBDIRS, _is_ren_layout)


TEMPLATE_MODES = ("auto", "shared", "class")


def _noniso_template(corres: Path, names: list[str], classes: list[str], mode: str,
                     index_base: int) -> str:
    """``"shared"`` or ``"class"`` for a TOSCA_r-style folder (see the module docstring)."""
    if mode not in TEMPLATE_MODES:
        raise ValueError(f"tosca_r_noniso: template must be one of {TEMPLATE_MODES}, "
                         f"got {mode!r}")
    if mode != "auto":
        return mode
    if all((corres / f"{c}_sampleID.vts").is_file() for c in set(classes)):
        return "class"
    if (corres / "sampleID.vts").is_file():
        return "shared"
    lengths: dict[int, list[str]] = {}
    for name in names:
        path = corres / f"{name}.vts"
        if path.is_file():
            lengths.setdefault(read_vts(path, index_base).size, []).append(name)
    if len(lengths) <= 1:
        return "shared"
    found = "; ".join(f"{n} rows: {', '.join(members[:3])}{' ...' if len(members) > 3 else ''}"
                      for n, members in sorted(lengths.items()))
    raise DatasetError(f"{corres}: the .vts files do not index one shared template (they have "
                       f"different lengths: {found}) and there are no CLASS_sampleID.vts files "
                       "for per-class templates, so cross-class pairs have no ground truth. "
                       "Pass template='class' to give each class its own template (then "
                       "only same-class pairs are evaluated)")


def _load_ren(folder: Path, name: str, metadata_of: Callable[[str, Path], dict],
              group_key: str | None, sample_file: Callable[[str], str], index_base: int,
              symmetric: bool, validate: bool, progress: bool, cache: Any,
              template: str = "group"):
    """Records and published pairs of one Ren-layout folder.

    ``template``: ``"group"`` (one template per group, sized by ``sample_file(group)``)
    or ``"shared"`` (one for all, sized by ``sampleID.vts`` when present).
    """
    mesh_dir, corres = folder / "vtx_5k", _corres(folder)
    paths = list_meshes(mesh_dir, (".off",))
    if not paths:
        raise DatasetError(f"{mesh_dir}: no .off meshes")
    names = [p.stem for p in paths]
    vts_paths = [corres / f"{n}.vts" for n in names]
    require_files(vts_paths, "ground-truth .vts file")
    sym_paths = None
    if symmetric:
        sym_paths = [corres / f"{n}.sym.vts" for n in names]
        absent = [p for p in sym_paths if not p.is_file()]
        if absent:
            logger.warning("%s: %d of %d shapes have no .sym.vts (e.g. %s); their symmetric "
                           "ground truth is None", name, len(absent), len(names), absent[0])
            sym_paths = [p if p.is_file() else None for p in sym_paths]
    metadata = [metadata_of(n, p) for n, p in zip(names, paths, strict=True)]
    groups = [m[group_key] if group_key else "all" for m in metadata]
    templates = ["shared"] * len(groups) if template == "shared" else list(groups)
    template_size: dict[str, int] = {}
    for key in dict.fromkeys(templates):
        sample_path = corres / ("sampleID.vts" if template == "shared" else sample_file(key))
        if sample_path.is_file():
            template_size[key] = read_vts(sample_path, index_base).size
        else:
            logger.info("%s: no %s; the first .vts of template %s sets the template size",
                        name, sample_path.name, key)
    shapes = read_shapes(paths, validate=validate, progress=progress, cache=cache, desc=name)
    records = vts_records(shapes, vts_paths, groups, metadata, index_base=index_base,
                          semantics="samples", template_size=template_size,
                          symmetric_paths=sym_paths, templates=templates)
    pairs_path = folder / "test_pairs.txt"
    pairs = published_pairs(pairs_path, names) if pairs_path.is_file() else ()
    return records, pairs, template_size


def load_faust_r(root: str | os.PathLike | None = None, *, split: str = "paper",
                 index_base: int = 1, symmetric: bool = True, validate: bool = True,
                 max_vertices: int | None = None, normalize: str | None = None,
                 cache: Any = None, progress: bool = True) -> Dataset:
    """Load FAUST_r (100 shapes, ``tr_reg_000`` ... ``tr_reg_099``).

    Parameters
    ----------
    root : str or Path, optional
        See the module docstring for the folders searched.
    split : {"paper", "ren", "all"}
        See :mod:`shapebench.datasets.faust`.
    index_base : {0, 1}
        Base of the ``.vts`` files (the published files are 1-based).
    symmetric : bool
        Read ``NAME.sym.vts`` as ``symmetric_to_vertex``.
    validate : bool
        Validate every mesh on reading.
    max_vertices, normalize, cache, progress
        Optional preprocessing (:func:`shapebench.datasets.preprocess.preprocess_dataset`).

    Returns
    -------
    Dataset
        Metadata ``index``, ``subject`` (index // 10), ``pose``; ``test_pairs`` from
        ``test_pairs.txt`` (300 pairs over all 100 shapes) in the SGA18 release; none in
        the ULRSSM-family release (``off/`` or ``shapes_train/``, ``shapes_test/``, and
        ``corres/NAME.vts``: :mod:`~shapebench.datasets.release`), whose published split
        is ``split="ren"`` (80/20 by file order, or its folders) and whose test pairs are
        a protocol's rule over the 20 test shapes (:attr:`Dataset.test_shapes`).
    """
    folder = locate_faust_r(root)
    if folder is not None and not _is_faust_r(folder):
        from shapebench.datasets.release import load_faust_r_release

        return load_faust_r_release(folder, split=split, index_base=index_base,
                                    symmetric=symmetric, validate=validate,
                                    max_vertices=max_vertices, normalize=normalize,
                                    cache=cache, progress=progress)
    folder = require_dataset_dir(root, FAUST_R_SUBDIRS, _is_faust_r, "faust_r",
                                 "vtx_5k/corres/sampleID.vts (SGA18) or off/ (or shapes_train/, "
                                 "shapes_test/) with corres/*.vts (100 shapes)")
    records, pairs, sizes = _load_ren(folder, "faust_r", faust_metadata, None,
                                      lambda group: "sampleID.vts", index_base, symmetric,
                                      validate, progress, cache)
    info = {"loader": "faust_r", "split": split, "index_base": index_base,
            "vts_semantics": "samples", "template_points": sizes,
            "published_pairs": len(pairs)}
    return finish_dataset("faust_r", records, faust_splits(records, split, "faust_r"), pairs,
                          folder, info, max_vertices=max_vertices, normalize=normalize,
                          cache=cache, progress=progress)


def _load_tosca_r(name: str, subdirs: tuple[str, ...], root, split, seed, train_fraction,
                  index_base, symmetric, validate, max_vertices, normalize, cache,
                  progress, template: str | None = None) -> Dataset:
    if template is None:
        folder = require_dataset_dir(root, subdirs, _is_tosca_r, name,
                                     "vtx_5k/corres/CLASS_sampleID.vts")
        mode = "group"
    else:
        folder = require_dataset_dir(root, subdirs, _is_ren_layout, name,
                                     "vtx_5k/*.off and vtx_5k/corres/*.vts")
        names = [p.stem for p in list_meshes(folder / "vtx_5k", (".off",))]
        mode = _noniso_template(_corres(folder), names, [tosca_metadata(n)["class"]
                                                         for n in names], template, index_base)
        mode = "group" if mode == "class" else "shared"
    records, pairs, sizes = _load_ren(folder, name, lambda n, p: tosca_metadata(n), "class",
                                      lambda group: f"{group}_sampleID.vts", index_base,
                                      symmetric, validate, progress, cache, template=mode)
    splits = tosca_splits(records, split, seed, train_fraction, name)
    info = {"loader": name, "split": split, "seed": seed, "train_fraction": train_fraction,
            "index_base": index_base, "vts_semantics": "samples", "template_points": sizes,
            "template": "class" if mode == "group" else "shared",
            "published_pairs": len(pairs)}
    return finish_dataset(name, records, splits, pairs, folder, info, max_vertices=max_vertices,
                          normalize=normalize, cache=cache, progress=progress)


def load_tosca_r(root: str | os.PathLike | None = None, *, split: str = "all", seed: int = 0,
                 train_fraction: float = 0.5, index_base: int = 1, symmetric: bool = True,
                 validate: bool = True, max_vertices: int | None = None,
                 normalize: str | None = None, cache: Any = None,
                 progress: bool = True) -> Dataset:
    """Load TOSCA_r (76 shapes in 8 classes; ground truth within a class).

    Parameters are those of :func:`load_faust_r`, except ``split`` (``"all"``,
    ``"michael"``, ``"humans"``, ``"animals"`` or a class name, with ``seed`` and
    ``train_fraction``: see :mod:`shapebench.datasets.tosca`).
    """
    return _load_tosca_r("tosca_r", TOSCA_R_SUBDIRS, root, split, seed, train_fraction,
                         index_base, symmetric, validate, max_vertices, normalize, cache,
                         progress)


def load_tosca_r_noniso(root: str | os.PathLike | None = None, *, split: str = "all",
                        seed: int = 0, train_fraction: float = 0.5, index_base: int = 1,
                        symmetric: bool = True, template: str = "auto",
                        validate: bool = True, max_vertices: int | None = None,
                        normalize: str | None = None, cache: Any = None,
                        progress: bool = True) -> Dataset:
    """Load the SGA18 TOSCA_nonIsometric release as published.

    Layout: ``test_pairs.txt``, ``vtx_5k/NAME.off``, ``vtx_5k/corres/NAME.vts`` (and
    ``NAME.sym.vts``); no ``sampleID`` file. Parameters are those of
    :func:`load_tosca_r`, plus ``template`` (``"auto"``, ``"shared"``, ``"class"``: see
    the module docstring). With a shared template, the published cross-class pairs have
    ground truth and ``pairs(mode="all")`` pairs shapes across classes too.
    """
    return _load_tosca_r("tosca_r_noniso", TOSCA_R_NONISO_SUBDIRS, root, split, seed,
                         train_fraction, index_base, symmetric, validate, max_vertices,
                         normalize, cache, progress, template=template)
