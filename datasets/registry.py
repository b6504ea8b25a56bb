"""Datasets by name: ``load_dataset("faust_r", root=...)``.

The registry maps a name to a loader given as ``"module:attr"``; the module is imported
only when the dataset is loaded, so listing datasets imports nothing heavy. A loader is
called as ``loader(root=None, **options)`` and returns a
:class:`~shapebench.datasets.base.Dataset`.

Where the files are
-------------------
Every file-backed loader takes ``root``: the dataset's own folder, or any folder above
it that holds it under its usual name. Without ``root`` it uses ``$SHAPEBENCH_DATA``,
which may point at the folder holding ``SGA18/`` and ``TOSCA_hires/`` (such as
``../shared/data`` beside a checkout). Each loader's docstring lists the sub-folders it
tries, in order; the error for a missing dataset lists them too.

Your own data
-------------
A folder of meshes plus ``.vts`` files needs no code: ``load_dataset("folder",
root=..., index_base=0, vts_semantics="dense")``, or register it once under a name
with its options bound::

    register_dataset("my_scans", "folder", summary="my scans",
                     root="/data/my_scans", index_base=0)

Options
-------
:func:`load_dataset` refuses an option the loader does not take (its signature has no
``**options``) before calling it: a :class:`DatasetOptionError` (a ``ValueError``) of
one line naming the loader's options, a did-you-mean, and the benchmark the folder is
the release of when that is another one (:mod:`~shapebench.datasets.recognise`).

Installed plugins
-----------------
A distribution declares its loaders in the entry-point group ``shapebench.datasets``
(``name = "module:loader"``); they are listed and loaded like built-ins. A built-in or
run-time registration of the same name wins.

    [project.entry-points."shapebench.datasets"]
    my_scans = "my_pkg.data:load_my_scans"
"""

from __future__ import annotations

import inspect
import logging
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from shapebench.core.plugins import (
    DatasetInfo,
    PluginLoadError,
    PluginRegistry,
    UnknownPluginError,
    absolute_target,
    did_you_mean,
    is_target,
)
from shapebench.datasets.base import Dataset, DatasetError
from shapebench.datasets.field import add_record, records

logger = logging.getLogger(__name__)

DATA_ENV = "SHAPEBENCH_DATA"
ENTRY_POINT_GROUP = "shapebench.datasets"


@dataclass(frozen=True)
class DatasetEntry:
    """One registered dataset.

    Attributes
    ----------
    name : str
    loader : str
        ``"module:attr"`` of ``loader(root=None, **options) -> Dataset``, or the name of
        another registered dataset (then ``defaults`` are bound on top of its own).
    summary : str
        One line for ``shapebench datasets list``.
    locate : str or None
        ``"module:attr"`` of ``locate(root) -> Path | None`` (where the files are, without
        loading them); ``None`` for generated data that needs no files.
    defaults : dict
        Options bound to the loader (a ``root`` here is used when none is given).
    """

    name: str
    loader: str
    summary: str = ""
    locate: str | None = None
    defaults: Mapping[str, Any] = field(default_factory=dict)


    @property
    def info(self) -> DatasetInfo:
        """The shared :class:`~shapebench.core.plugins.Info` of this dataset."""
        return DatasetInfo(name=self.name, summary=self.summary, files=self.locate is not None)


class UnknownDatasetError(UnknownPluginError):
    """No dataset of that name is registered."""


def dataset_loader(name: str, *, version: str = "1", summary: str = "", citation: str = "",
                   files: bool = True) -> Callable[[Callable[..., Dataset]], Callable[..., Dataset]]:
    """Mark a function ``loader(root=None, **options) -> Dataset`` as a dataset plugin.

    It gets an ``info`` (:class:`~shapebench.core.plugins.DatasetInfo`), which is how
    ``--plugin path.py:load_mine`` and a configuration's ``plugins`` tell a dataset
    loader from the other kinds, and under which name it is registered::

        @dataset_loader("my_scans", summary="my scans")
        def load_my_scans(root=None, split_ratio=0.8) -> Dataset: ...
    """
    def mark(fn: Callable[..., Dataset]) -> Callable[..., Dataset]:
        fn.info = DatasetInfo(name=name, version=version, summary=summary, citation=citation,
                              files=files)
        return fn

    return mark


def is_dataset_loader(obj: Any) -> bool:
    """A callable that is not a class (a loader function), or one marked by :func:`dataset_loader`."""
    return callable(obj) and (not isinstance(obj, type)
                              or isinstance(getattr(obj, "info", None), DatasetInfo))


_REGISTRY: dict[str, DatasetEntry] = {}
_TARGETS: dict[str, str] = {}  # name -> loader target: the registry's built-ins (live)

#: The dataset registry (the one :class:`~shapebench.core.plugins.PluginRegistry` class): the
#: entries registered here plus installed loaders of the ``shapebench.datasets`` group.
REGISTRY = PluginRegistry("dataset", ENTRY_POINT_GROUP, _TARGETS, None,
                          unknown_error=UnknownDatasetError, accepts=is_dataset_loader)

_PKG = "shapebench.datasets"


def register_dataset(name: str, loader: str, /, summary: str = "", locate: str | None = None,
                     *, replace: bool = False, **defaults: Any) -> DatasetEntry:
    """Register a dataset under ``name``.

    Parameters
    ----------
    name : str
    loader : str
        ``"module:attr"`` of a loader, or an already registered dataset name (such as
        ``"folder"``) whose loader and ``locate`` are reused with ``defaults`` bound.
    summary : str
    locate : str, optional
        ``"module:attr"`` of ``locate(root) -> Path | None``.
    replace : bool
        Allow replacing an existing entry.
    **defaults
        Options passed to the loader on every load (explicit options win).
    """
    if name in _REGISTRY and not replace:
        raise ValueError(f"dataset {name!r} is already registered (pass replace=True)")
    if ":" not in loader:
        base = get_entry(loader)
        loader, locate = base.loader, locate or base.locate
        defaults = {**base.defaults, **defaults}
        summary = summary or base.summary
    if ":" in loader:
        loader = absolute_target(loader)
    entry = DatasetEntry(name=name, loader=loader, summary=summary, locate=locate,
                         defaults=dict(defaults))
    _REGISTRY[name] = entry
    _TARGETS[name] = loader
    return entry


def register_plugin(target: str) -> str:
    """Register the loader ``"module:function"`` (or ``"path.py:function"``) under its
    ``info.name`` (:func:`dataset_loader`); return that name."""
    loader = REGISTRY.load_target(target)
    info = getattr(loader, "info", None)
    if not isinstance(info, DatasetInfo):
        raise PluginLoadError(f"dataset plugin {target!r} has no DatasetInfo: mark the loader "
                              "with @shapebench.datasets.registry.dataset_loader(name)")
    register_dataset(info.name, target, info.summary, replace=True)
    return info.name


def register_benchmark(path: str | os.PathLike) -> str:
    """Add the field-benchmark record at ``path`` (:func:`shapebench.datasets.field.add_record`)
    and register its loader under its name; return the name."""
    record = add_record(path)
    register_dataset(record.name, record.loader, record.summary, record.locate, replace=True)
    return record.name


def dataset_info(name: str) -> DatasetInfo | None:
    """The ``info`` of a registered dataset's entry (``None`` when it has none)."""
    return get_entry(name).info


def _import(target: str) -> Callable[..., Any]:
    return REGISTRY.load_target(target)


def get_entry(name: str) -> DatasetEntry:
    """The entry for ``name``; an unknown name raises ``KeyError`` with suggestions."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if is_target(name):  # "module:loader" or "path/to/file.py:loader", wherever a name goes
        return DatasetEntry(name=name, loader=absolute_target(name), summary="plugin dataset")
    key, target, origin = REGISTRY.resolve(name)  # entry points; UnknownDatasetError else
    return DatasetEntry(name=key, loader=str(target), summary=f"plugin dataset ({origin})")


class DatasetOptionError(DatasetError):
    """A loader was given an option it does not take (the message lists its options)."""


def loader_options(loader: Callable[..., Any]) -> tuple[str, ...] | None:
    """The keyword options a loader takes, in signature order (``None``: it takes any,
    through ``**options``)."""
    try:
        parameters = inspect.signature(loader).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: let it check
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return None
    return tuple(p.name for p in parameters
                 if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD,
                               inspect.Parameter.KEYWORD_ONLY))


def check_options(name: str, loader: Callable[..., Any], options: Mapping[str, Any]) -> None:
    """Refuse options the loader does not take, before it is called.

    Raises
    ------
    DatasetOptionError
        One line: the unknown option(s), the loader's options, a did-you-mean, and, when
        the folder is the release of another registered benchmark, its name.
    """
    accepted = loader_options(loader)
    if accepted is None:
        return
    unknown = [key for key in options if key not in accepted]
    if not unknown:
        return
    shown = ", ".join(repr(k) for k in unknown)
    hints = "".join(did_you_mean(k, list(accepted)) for k in unknown)
    message = (f"dataset {name!r}: unknown option{'s' if len(unknown) > 1 else ''} {shown}; "
               f"its options are {', '.join(accepted)}.{hints}")
    base = data_root(options.get("root"))
    if base is not None:
        from shapebench.datasets.recognise import recognise_benchmark

        found = recognise_benchmark(base)
        if found is not None and found.name != name:
            message += (f" The folder {base} looks like a {found.title} release: load it as "
                        f"{found.name!r}.")
    raise DatasetOptionError(message)


def data_root(root: str | os.PathLike | None = None) -> Path | None:
    """``root`` if given, else ``$SHAPEBENCH_DATA``, else ``None``."""
    if root is not None:
        return Path(root).expanduser()
    env = os.environ.get(DATA_ENV)
    return Path(env).expanduser() if env else None


def load_dataset(name: str, /, root: str | os.PathLike | None = None, **options: Any) -> Dataset:
    """Load a registered dataset.

    Parameters
    ----------
    name : str
        A registered name (:func:`list_datasets`); positional, so that a loader option
        called ``name`` (the ``folder`` loader's dataset name) passes through.
    root : str or Path, optional
        Where the files are; default: the entry's bound root, else ``$SHAPEBENCH_DATA``.
    **options
        Passed to the loader (split scheme, index base, preprocessing ...).
    """
    entry = get_entry(name)
    kwargs = {**entry.defaults, **options}
    if root is not None:
        kwargs["root"] = root
    loader = _import(entry.loader)
    check_options(name, loader, kwargs)
    logger.info("loading dataset %s with %s", name, kwargs)
    dataset = loader(**kwargs)
    if not isinstance(dataset, Dataset):
        raise TypeError(f"loader {entry.loader} returned {type(dataset).__name__}, not Dataset")
    return dataset


@dataclass(frozen=True)
class DatasetListing:
    """A row of :func:`list_datasets`.

    ``found`` is ``True`` when the files were located (``path``), or for generated data
    (``path`` is ``None``); ``False`` when they were not.
    """

    name: str
    summary: str
    found: bool
    path: str | None
    note: str = ""


def locate_dataset(name: str, root: str | os.PathLike | None = None) -> DatasetListing:
    """Whether a dataset's files are present under ``root`` (or ``$SHAPEBENCH_DATA``)."""
    entry = get_entry(name)
    if entry.locate is None:
        return DatasetListing(name, entry.summary, True, None, "generated, no files needed")
    base = root if root is not None else entry.defaults.get("root")
    resolved = data_root(base)
    if resolved is None:
        return DatasetListing(name, entry.summary, False, None,
                              f"no root given and ${DATA_ENV} is not set")
    try:
        path = _import(entry.locate)(resolved)
    except DatasetError as exc:
        return DatasetListing(name, entry.summary, False, None, str(exc))
    if path is None:
        return DatasetListing(name, entry.summary, False, None, f"not found under {resolved}")
    return DatasetListing(name, entry.summary, True, str(path))


def list_datasets(root: str | os.PathLike | None = None) -> list[DatasetListing]:
    """Every registered dataset, sorted by name, with whether its files were found."""
    return [locate_dataset(name, root) for name in dataset_names()]


def dataset_names() -> list[str]:
    """Registered and installed (entry-point) dataset names, sorted."""
    return REGISTRY.names()


# -- built-in datasets ------------------------------------------------------------------
register_dataset("tosca_r", f"{_PKG}.faust_r:load_tosca_r",
                 "TOSCA remeshed (Ren et al. 2018): 76 shapes in 8 classes, .vts ground truth "
                 "within a class", f"{_PKG}.faust_r:locate_tosca_r")
register_dataset("tosca_r_noniso", f"{_PKG}.faust_r:load_tosca_r_noniso",
                 "TOSCA non-isometric remeshing (Ren et al. 2018 layout, other classes)",
                 f"{_PKG}.faust_r:locate_tosca_r_noniso")
register_dataset("tosca", f"{_PKG}.tosca:load_tosca",
                 "original TOSCA meshes (OFF or .vert/.tri): identity ground truth within a "
                 "class", f"{_PKG}.tosca:locate_tosca")
register_dataset("faust", f"{_PKG}.faust:load_faust",
                 "MPI-FAUST registrations tr_reg_XXX.ply (6,890 vertices, identity ground truth)",
                 f"{_PKG}.faust:locate_faust")
register_dataset("scape", f"{_PKG}.scape:load_scape",
                 "SCAPE: original .off (identity) or remeshed with dense template .vts",
                 f"{_PKG}.scape:locate_scape")
register_dataset("folder", f"{_PKG}.folder:load_folder",
                 "any folder of meshes plus .vts files (index base and semantics as options)",
                 f"{_PKG}.folder:locate_folder")
# the field's benchmarks: one record each (shapebench.datasets.field, datasets/benchmarks/)
for _record in records().values():
    register_dataset(_record.name, _record.loader, _record.summary, _record.locate)
register_dataset("synthetic", "shapebench.datasets.synthetic:load_synthetic",
                 "generated deformable shapes with exact ground truth (no files needed)")
