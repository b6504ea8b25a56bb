"""Where a dataset folder keeps its meshes and ground truth: named by options, else guessed.

Releases lay their files out in many ways (``shapes_train/`` and ``shapes_test/`` next to
``corres/``, ``vtx_5k/`` with ``vtx_5k/corres/``, everything in one folder ...). The
file loaders that read a folder of meshes (``folder``, ``scape``, ``faust``) take the
same three options, so any such release loads without symlinks or files written into a
(possibly read-only) data folder:

``mesh_dirs``
    The folder(s) holding the meshes, relative to the dataset folder (``""`` is the
    folder itself): a string, a list of strings, or a mapping split -> folder(s), which
    also makes the splits (``{train = "shapes_train", test = "shapes_test"}``). Default:
    the first of ``""``, ``shapes``, ``off``, ``meshes``, ``vtx_5k`` holding meshes.
``gt_dir``
    The folder of the ``.vts`` files, relative to the dataset folder. Default: the
    first of ``MESHES/corres``, ``corres``, ``vts``, ``MESHES`` holding ``.vts`` files
    (``MESHES``: each mesh folder in turn).
``extensions``
    Mesh suffixes to read, in order of preference where a name exists in several
    formats (default: ``.off``, ``.ply``, ``.obj``, ``.vert``).

Shape names (file stems) must be unique over all mesh folders.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shapebench.datasets.base import DatasetError
from shapebench.datasets.loaders import MESH_SUFFIXES, has_meshes, list_meshes

MESH_SUBDIRS = ("", "shapes", "off", "meshes", "vtx_5k")
LAYOUT_OPTIONS = ("mesh_dirs", "gt_dir", "extensions")


@dataclass(frozen=True)
class Layout:
    """The files a loader reads.

    Attributes
    ----------
    folder : Path
        The dataset folder.
    mesh_dirs : tuple of Path
        The mesh folders, in order.
    paths : tuple of Path
        Mesh files: each folder's in natural order, folders in order.
    folder_splits : dict split -> tuple of names
        The splits ``mesh_dirs`` made (empty unless it was a mapping).
    gt_dir : Path or None
        Folder of the ``.vts`` files (``None``: none found).
    extensions : tuple of str
    guessed : bool
        ``True`` when ``mesh_dirs`` was guessed rather than given.
    """

    folder: Path
    mesh_dirs: tuple[Path, ...]
    paths: tuple[Path, ...]
    folder_splits: dict[str, tuple[str, ...]] = field(default_factory=dict)
    gt_dir: Path | None = None
    extensions: tuple[str, ...] = MESH_SUFFIXES
    guessed: bool = True

    @property
    def names(self) -> list[str]:
        return [p.stem for p in self.paths]

    def per_folder(self) -> dict[str, int]:
        """Mesh folder (relative to the dataset folder, ``.`` for itself) -> mesh count."""
        counts: dict[str, int] = {}
        for directory in self.mesh_dirs:
            key = str(directory.relative_to(self.folder)) if directory != self.folder else "."
            counts[key] = sum(p.parent == directory for p in self.paths)
        return counts


def normalize_extensions(extensions: str | Sequence[str] | None,
                         default: Sequence[str] = MESH_SUFFIXES) -> tuple[str, ...]:
    """``"off"``, ``".OFF"``, ``["ply", "obj"]`` -> ``(".off",)`` ... (lower case, dotted)."""
    if extensions is None:
        return tuple(default)
    items = [extensions] if isinstance(extensions, str) else list(extensions)
    out = []
    for item in items:
        text = str(item).strip().lower()
        if not text:
            raise ValueError("extensions: empty suffix")
        out.append(text if text.startswith(".") else f".{text}")
    return tuple(out)


def _dir_list(value: str | Sequence[str], where: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, Sequence) and all(isinstance(v, str) for v in value):
        return list(value)
    raise ValueError(f"{where} must be a folder name or a list of them, got {value!r}")


def resolve_layout(folder: Path, *, mesh_dirs: Any = None, gt_dir: str | None = None,
                   extensions: str | Sequence[str] | None = None,
                   default_extensions: Sequence[str] = MESH_SUFFIXES,
                   guess_subdirs: Sequence[str] = MESH_SUBDIRS, pattern: str = "*",
                   dataset: str = "folder") -> Layout:
    """Find the mesh and ground-truth files of a dataset folder.

    Parameters
    ----------
    folder : Path
    mesh_dirs, gt_dir, extensions
        The options of the module docstring; ``None`` guesses.
    default_extensions : sequence of str
        Used when ``extensions`` is ``None``.
    guess_subdirs : sequence of str
        Where meshes are looked for when ``mesh_dirs`` is ``None``.
    pattern : str
        Glob the mesh file names must match (``"tr_reg_*"`` for FAUST).
    dataset : str
        For messages.

    Raises
    ------
    DatasetError
        A named folder that does not exist or holds no meshes of ``extensions``, no
        meshes at all (guessing), or a shape name found in two folders.
    """
    exts = normalize_extensions(extensions, default_extensions)
    shown = "/".join(exts)
    splits_of: dict[str, list[str]] = {}
    if mesh_dirs is None:
        found = None
        for sub in guess_subdirs:
            candidate = folder / sub if sub else folder
            if candidate.is_dir() and list_meshes(candidate, exts, pattern):
                found = candidate
                break
        if found is None:
            tried = ", ".join(f"{s}/" if s else "the folder itself" for s in guess_subdirs)
            raise DatasetError(f"{dataset}: {folder}: no meshes found (looked for {shown} in "
                               f"{tried}); name the mesh folder(s) with the mesh_dirs option")
        directories = [found]
        guessed = True
    else:
        if isinstance(mesh_dirs, Mapping):
            for split, value in mesh_dirs.items():
                splits_of[str(split)] = _dir_list(value, f"mesh_dirs[{split!r}]")
            subs = list(dict.fromkeys(s for subs in splits_of.values() for s in subs))
        else:
            subs = _dir_list(mesh_dirs, "mesh_dirs")
        if not subs:
            raise ValueError(f"{dataset}: mesh_dirs names no folder")
        directories = []
        for sub in subs:
            candidate = folder / sub if sub else folder
            if not candidate.is_dir():
                raise DatasetError(f"{dataset}: {candidate}: mesh folder not found "
                                   f"(mesh_dirs option {sub!r})")
            if not list_meshes(candidate, exts, pattern):
                raise DatasetError(f"{dataset}: {candidate}: no {shown} meshes in this folder "
                                   f"(mesh_dirs option {sub!r}; extensions {list(exts)})")
            directories.append(candidate)
        guessed = False
    paths: list[Path] = []
    seen: dict[str, Path] = {}
    for directory in directories:
        for path in list_meshes(directory, exts, pattern):
            if path.stem in seen:
                raise DatasetError(f"{dataset}: shape name {path.stem!r} is in two mesh "
                                   f"folders: {seen[path.stem]} and {path}")
            seen[path.stem] = path
            paths.append(path)
    folder_splits = {}
    for split, subs in splits_of.items():
        dirs = {folder / s if s else folder for s in subs}
        folder_splits[split] = tuple(p.stem for p in paths if p.parent in dirs)
    return Layout(folder, tuple(directories), tuple(paths), folder_splits,
                  _ground_truth_dir(folder, directories, gt_dir, dataset), exts, guessed)


def _ground_truth_dir(folder: Path, directories: Sequence[Path], gt_dir: str | None,
                      dataset: str) -> Path | None:
    if gt_dir is not None:
        candidate = folder / gt_dir if gt_dir else folder
        if not candidate.is_dir():
            raise DatasetError(f"{dataset}: {candidate}: ground-truth folder not found "
                               f"(gt_dir option {gt_dir!r})")
        return candidate
    candidates = [d / "corres" for d in directories] + [folder / "corres", folder / "vts"]
    candidates += list(directories)
    for candidate in candidates:
        if candidate.is_dir() and any(candidate.glob("*.vts")):
            return candidate
    return None


def guessable(folder: Path, extensions: Sequence[str] = MESH_SUFFIXES,
              subdirs: Sequence[str] = MESH_SUBDIRS) -> bool:
    """Whether :func:`resolve_layout` would find meshes in ``folder`` without options."""
    return any((folder / s if s else folder).is_dir()
               and has_meshes(folder / s if s else folder, extensions) for s in subdirs)


def read_name_list(path: Path) -> tuple[str, ...]:
    """Shape names, one a line (blank lines and ``#`` comments skipped)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the split list ({exc})") from exc
    return tuple(line.strip() for line in text.splitlines()
                 if line.strip() and not line.strip().startswith("#"))
