"""Machinery shared by the dataset loaders: finding folders, reading shapes, building records.

The loaders themselves live in :mod:`~shapebench.datasets.faust_r` (``faust_r``,
``tosca_r``, ``tosca_r_noniso``), :mod:`~shapebench.datasets.tosca`,
:mod:`~shapebench.datasets.faust`, :mod:`~shapebench.datasets.scape` and
:mod:`~shapebench.datasets.folder`. Each follows the same steps:

1. find its folder: :func:`find_dataset_dir` tries ``root`` (or ``$SHAPEBENCH_DATA``)
   and the usual sub-folder names below it;
2. list the meshes (:func:`list_meshes`, natural order: ``cat2`` before ``cat10``);
3. read them (:func:`read_shapes`, with :func:`shapebench.geometry.io.read_mesh`);
4. attach ground truth: ``.vts`` files (:func:`vts_records`) or the identity map for
   datasets whose shapes share one vertex order (:func:`identity_records`);
5. name splits and pairs, then :func:`finish_dataset` applies optional preprocessing
   (:mod:`~shapebench.datasets.preprocess`) and returns the
   :class:`~shapebench.datasets.base.Dataset`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from shapebench.datasets.base import Dataset, DatasetError, MeshRecord, describe_names  # noqa: F401
from shapebench.datasets.registry import DATA_ENV, data_root
from shapebench.datasets.vts import (
    check_index_base,
    check_index_base_evidence,
    check_semantics,
    read_pairs,
    read_vts,
)
from shapebench.geometry.bars import bar
from shapebench.geometry.cache import resolve_cache
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

MESH_SUFFIXES = (".off", ".ply", ".obj", ".vert")
_NAME = re.compile(r"^(.*?)(\d+)$")


# -- names --------------------------------------------------------------------------------
def split_name(name: str) -> tuple[str, int | None]:
    """``"david10"`` -> ``("david", 10)``; ``"tr_reg_012"`` -> ``("tr_reg_", 12)``.

    A name without trailing digits gives ``(name, None)``.
    """
    match = _NAME.match(name)
    if match is None:
        return name, None
    return match.group(1), int(match.group(2))


def natural_key(name: str) -> tuple[str, int]:
    prefix, number = split_name(name)
    return prefix, -1 if number is None else number


def name_class(name: str) -> str:
    """The class of a TOSCA-style name: the prefix before the trailing number."""
    prefix, _ = split_name(name)
    return prefix.rstrip("_-") or name


def name_index(name: str, where: Path | str) -> int:
    """The trailing number of a name (``tr_reg_012`` -> 12); an error if it has none."""
    _, number = split_name(name)
    if number is None:
        raise DatasetError(f"{where}: shape name {name!r} does not end in a number "
                           "(needed for subject/pose and the paper's splits)")
    return number


# -- folders ------------------------------------------------------------------------------
def find_dataset_dir(root: str | os.PathLike | None, subdirs: Sequence[str],
                     accept: Callable[[Path], bool]) -> Path | None:
    """The first of ``root/<subdir>`` that ``accept`` takes, or ``None``.

    ``root`` defaults to ``$SHAPEBENCH_DATA``; ``""`` in ``subdirs`` means ``root`` itself.
    """
    base = data_root(root)
    if base is None:
        return None
    for sub in subdirs:
        candidate = base / sub if sub else base
        if candidate.is_dir() and accept(candidate):
            return candidate
    return None


def missing_root_error(dataset: str, expects: str) -> DatasetError:
    """No data folder given anywhere: say how to give one, by the name each interface uses."""
    return DatasetError(f"{dataset}: no data folder given and ${DATA_ENV} is not set; pass "
                        f"--data-root on the command line (root= in Python, root in a "
                        f"config's [[datasets]] entry): the folder with {expects}")


def require_dataset_dir(root: str | os.PathLike | None, subdirs: Sequence[str],
                        accept: Callable[[Path], bool], dataset: str, expects: str,
                        hint: str = "") -> Path:
    """Like :func:`find_dataset_dir`, but a clear :class:`DatasetError` when not found."""
    base = data_root(root)
    if base is None:
        raise missing_root_error(dataset, expects)
    found = find_dataset_dir(base, subdirs, accept)
    if found is None:
        tried = ", ".join(str(base / s) if s else str(base) for s in subdirs)
        more = f"; {hint}" if hint else ""
        raise DatasetError(f"{dataset}: no folder with {expects} found; tried {tried}{more}")
    return found


def list_meshes(folder: Path, suffixes: Sequence[str] = MESH_SUFFIXES,
                pattern: str = "*") -> list[Path]:
    """Mesh files directly in ``folder``, one per name, in natural order.

    When a name exists in several formats the first suffix of ``suffixes`` wins (a TOSCA
    ``.vert``/``.tri`` pair is listed once, by its ``.vert``).
    """
    by_name: dict[str, Path] = {}
    rank = {s: i for i, s in enumerate(suffixes)}
    for path in folder.glob(pattern):
        suffix = path.suffix.lower()
        if suffix not in rank or not path.is_file():
            continue
        current = by_name.get(path.stem)
        if current is None or rank[suffix] < rank[current.suffix.lower()]:
            by_name[path.stem] = path
    return [by_name[name] for name in sorted(by_name, key=natural_key)]


def has_meshes(folder: Path, suffixes: Sequence[str] = MESH_SUFFIXES) -> bool:
    return any(p.suffix.lower() in suffixes for p in folder.iterdir() if p.is_file())


def find_layout(folder: Path, mesh_suffixes: Sequence[str] = MESH_SUFFIXES
                ) -> tuple[Path | None, Path | None]:
    """Where a dataset folder keeps its meshes and its ``.vts`` files.

    Meshes: the first of ``folder``, ``folder/shapes``, ``folder/off``,
    ``folder/meshes``, ``folder/vtx_5k`` that holds mesh files. ``.vts`` files: the first
    of ``MESHES/corres``, ``folder/corres``, ``folder/vts``, ``MESHES`` that holds any.
    Either is ``None`` when absent.
    """
    mesh_dir = None
    for sub in ("", "shapes", "off", "meshes", "vtx_5k"):
        candidate = folder / sub if sub else folder
        if candidate.is_dir() and has_meshes(candidate, mesh_suffixes):
            mesh_dir = candidate
            break
    if mesh_dir is None:
        return None, None
    for candidate in (mesh_dir / "corres", folder / "corres", folder / "vts", mesh_dir):
        if candidate.is_dir() and any(candidate.glob("*.vts")):
            return mesh_dir, candidate
    return mesh_dir, None


READ_CACHE_VERSION = 1


def _file_digest(path: Path) -> str | None:
    """SHA-1 of a mesh file's bytes (both files of a ``.vert``/``.tri`` pair); ``None``
    when a file cannot be read (the reader then reports the problem)."""
    parts = [path.with_suffix(".vert"), path.with_suffix(".tri")] \
        if path.suffix.lower() == ".vert" else [path]
    digest = hashlib.sha1()
    try:
        for part in parts:
            digest.update(part.read_bytes())
    except OSError:
        return None
    return digest.hexdigest()


def read_shape(path: Path, validate: bool = True, cache: Any = None) -> Shape:
    """:func:`shapebench.geometry.io.read_mesh`, cached by the file's content.

    The parsed (and, with ``validate``, validated) arrays are stored in the disk cache
    (kind ``"datasets/mesh"``) under the SHA-1 of the file bytes, so loading a dataset
    a second time skips parsing and validation.
    """
    from shapebench.geometry.io import read_mesh

    store = resolve_cache(cache)
    digest = _file_digest(path) if store.enabled else None
    if digest is None:
        return read_mesh(path, validate=validate)

    def compute() -> dict[str, np.ndarray]:
        shape = read_mesh(path, validate=validate)
        return {"vertices": shape.vertices, "faces": shape.faces}

    arrays = store.get_or_compute("datasets/mesh", digest,
                                  {"suffix": path.suffix.lower(), "validate": validate},
                                  READ_CACHE_VERSION, compute,
                                  required={"vertices": ((None, 3), np.float64),
                                            "faces": ((None, 3), np.int64)},
                                  meta={"path": str(path)})
    return Shape(arrays["vertices"], arrays["faces"], name=path.stem, source=str(path))


def read_shapes(paths: Sequence[Path], validate: bool = True, progress: bool = True,
                desc: str = "reading meshes", cache: Any = None) -> list[Shape]:
    """Read meshes in order with :func:`read_shape` (cached by file content)."""
    iterator = bar(paths, desc=desc, unit="mesh", enabled=progress, leave=False)
    return [read_shape(path, validate=validate, cache=cache) for path in iterator]


def require_files(paths: Iterable[Path | None], what: str) -> None:
    """A :class:`DatasetError` naming the first missing file (and how many are missing)."""
    missing = [p for p in paths if p is not None and not p.is_file()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise DatasetError(f"{missing[0]}: {what} not found{more}")


# -- ground truth -------------------------------------------------------------------------
def vts_records(
    shapes: Sequence[Shape],
    vts_paths: Sequence[Path],
    groups: Sequence[str],
    metadata: Sequence[Mapping[str, Any]],
    *,
    index_base: int = 1,
    semantics: str = "samples",
    template_size: int | Mapping[str, int] | None = None,
    symmetric_paths: Sequence[Path | None] | None = None,
    templates: Sequence[str] | None = None,
) -> list[MeshRecord]:
    """Records whose ground truth comes from one ``.vts`` file each.

    Parameters
    ----------
    shapes, vts_paths, groups, metadata : sequences of equal length
    index_base : {0, 1}
    semantics : {"samples", "dense"}
        See :mod:`shapebench.datasets.vts`. ``"dense"`` needs ``template_size`` (the
        template mesh's vertex count).
    template_size : int, or mapping template -> int, optional
        Required file length. ``None`` (``"samples"`` only): the first file of each
        template sets the length, and every other file of the template must match it.
    symmetric_paths : sequence of Path or None, optional
        ``.sym.vts`` file per shape (``None`` entries: no symmetric ground truth).
        Read with the same base and length rules.
    templates : sequence of str, optional
        The template each file indexes (default: the shape's group). Files of one
        template must be equally long.

    Raises
    ------
    DatasetError
        Missing files, a bad index base, indices out of range, or a file of the wrong
        length (naming the file).
    """
    check_index_base(index_base)
    check_semantics(semantics)
    if semantics == "dense" and template_size is None:
        raise DatasetError("vts_semantics='dense' (one row per template vertex) needs "
                           "template_size, the template mesh's vertex count")
    sizes: dict[str, tuple[int, str]] = {}  # template -> (length, what set it)
    records: list[MeshRecord] = []
    keys = list(templates) if templates is not None else list(groups)
    for i, (shape, path, group) in enumerate(zip(shapes, vts_paths, groups, strict=True)):
        key = keys[i]
        expected: tuple[int, str] | None = None
        if isinstance(template_size, Mapping):
            if key in template_size:
                expected = (int(template_size[key]), f"the template {key!r}")
        elif template_size is not None:
            expected = (int(template_size), "template_size")
        if expected is None:
            expected = sizes.get(key)
        t2v = read_vts(path, index_base, shape.n_vertices)
        if expected is not None and t2v.size != expected[0]:
            raise DatasetError(f"{path}: {t2v.size} rows, expected {expected[0]} (one per "
                               f"template point, as set by {expected[1]}; semantics "
                               f"{semantics!r})")
        sizes.setdefault(key, (t2v.size, str(path)))
        sym = None
        sym_path = symmetric_paths[i] if symmetric_paths is not None else None
        if sym_path is not None:
            sym = read_vts(sym_path, index_base, shape.n_vertices, expected_length=t2v.size)
        records.append(MeshRecord(shape.name, shape, t2v, sym, group, dict(metadata[i]), key))
    read = [(a, r.shape.n_vertices) for r in records for a in (r.template_to_vertex,
                                                                 r.symmetric_to_vertex)
            if a is not None]
    where = str(Path(vts_paths[0]).parent) if vts_paths else "dataset"
    check_index_base_evidence([a for a, _ in read], [n for _, n in read], index_base, where)
    return records


def identity_records(shapes: Sequence[Shape], groups: Sequence[str],
                     metadata: Sequence[Mapping[str, Any]], where: Path | str,
                     check_faces: bool = True) -> list[MeshRecord]:
    """Records of shapes that share one vertex order within each group.

    Ground truth is the identity: template point ``k`` is vertex ``k`` of every shape
    of the group. All shapes of a group must have the same vertex count; differing
    faces (connectivity) are logged as a warning when ``check_faces``.
    """
    reference: dict[str, Shape] = {}
    records = []
    for shape, group, meta in zip(shapes, groups, metadata, strict=True):
        ref = reference.setdefault(group, shape)
        if shape.n_vertices != ref.n_vertices:
            raise DatasetError(
                f"{where}: {shape.source or shape.name} has {shape.n_vertices} vertices but "
                f"{ref.source or ref.name} has {ref.n_vertices}; shapes of group {group!r} "
                "must share one vertex order for identity ground truth (remeshed data needs "
                ".vts files)")
        if check_faces and shape is not ref and not np.array_equal(shape.faces, ref.faces):
            logger.warning("%s and %s (group %s) have the same vertex count but different "
                           "faces; identity ground truth assumes one vertex order",
                           shape.name, ref.name, group)
        records.append(MeshRecord(shape.name, shape, np.arange(shape.n_vertices), None, group,
                                  dict(meta)))
    return records


# -- splits and pairs ---------------------------------------------------------------------
def by_index(records: Iterable[MeshRecord], indices: Iterable[int]) -> tuple[str, ...]:
    """Names of the records whose ``metadata["index"]`` is in ``indices`` (record order)."""
    wanted = set(indices)
    return tuple(r.name for r in records if r.metadata.get("index") in wanted)


def seeded_subset(names: Sequence[str], k: int, seed: int) -> tuple[str, ...]:
    """``k`` of ``names`` chosen with ``seed``, kept in their original order."""
    if k >= len(names):
        return tuple(names)
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(len(names), size=k, replace=False))
    return tuple(names[i] for i in keep)


def select_split(named: Mapping[str, tuple[str, ...]], scheme: str,
                 schemes: Mapping[str, tuple[str, str, str]], dataset: str) -> dict:
    """Add ``train``/``val``/``test`` for a split scheme to the named splits.

    ``schemes`` maps a scheme name to the names of its (train, val, test) splits in
    ``named`` (``""`` for an empty split).
    """
    if scheme not in schemes:
        raise ValueError(f"{dataset}: unknown split {scheme!r}; choose one of {sorted(schemes)}")
    splits = dict(named)
    for role, source in zip(("train", "val", "test"), schemes[scheme], strict=True):
        splits[role] = named[source] if source else ()
    return splits


def published_pairs(path: Path, known: Iterable[str]) -> tuple[tuple[str, str], ...]:
    """Read a pair list; pairs naming shapes that are absent are an error."""
    pairs = read_pairs(path)
    names = set(known)
    for number, (a, b) in enumerate(pairs, start=1):
        for name in (a, b):
            if name not in names:
                shown = repr(name) if re.fullmatch(r"[\w.+-]{1,64}", name) else "a name"
                raise DatasetError(f"{path}: pair {number} names shape {shown}, which the "
                                   "dataset does not have")
    return tuple(pairs)


# -- the end of every loader --------------------------------------------------------------
def finish_dataset(name: str, records: Sequence[MeshRecord], splits: Mapping[str, Sequence[str]],
                   test_pairs: Sequence[tuple[str, str]], root: Path | str,
                   info: Mapping[str, Any], *, max_vertices: int | None = None,
                   normalize: str | None = None, cache: Any = None,
                   progress: bool = True,
                   template_links: Mapping[tuple[str, str], np.ndarray] | None = None,
                   pair_scope: str = "template") -> Dataset:
    """Build the :class:`Dataset`, then preprocess it if asked."""
    dataset = Dataset(name=name, records=tuple(records),
                      splits={k: tuple(v) for k, v in splits.items()},
                      test_pairs=tuple(test_pairs), root=str(root), info=dict(info),
                      template_links=dict(template_links or {}), pair_scope=pair_scope)
    logger.info("%s: %d shapes from %s", name, len(dataset), root)
    if max_vertices is None and normalize is None:
        return dataset
    from shapebench.datasets.preprocess import preprocess_dataset

    return preprocess_dataset(dataset, max_vertices=max_vertices, normalize=normalize,
                              cache=cache, progress=progress)
