"""The typed tasks a plan hands the workers: one fit (:class:`FitSpec`), one cell
(:class:`CellSpec`). A worker gets them with the resolved
:class:`~shapebench.evaluation.config.BenchmarkConfig` (pickled to worker processes and
Dask as they are: nothing is serialised to a dict and parsed again)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class CellSpec:
    """One cell of the matrix (labels refer to the configuration's entries).

    ``provenance`` is what the cell id was hashed from besides the configuration: the
    content hashes of the data it reads, the shapebench and protocol versions, and each
    component's version (recorded in ``cell.json`` and checked on resume). ``fit_id`` is
    the learned fit the cell needs, if any; ``registrations`` the plugins it needs, as
    importable targets, so that spawned and Dask workers can load them.
    """

    kind: str  # "descriptor" | "match" | "method"
    dataset: str
    descriptor: str  # descriptor label, "-" for methods
    matcher: str  # matcher or method label, "-" for descriptor cells
    cell_id: str
    provenance: dict = field(default_factory=dict, compare=False, hash=False)
    fit_id: str | None = None
    registrations: dict = field(default_factory=dict, compare=False, hash=False)
    train_dataset: str = ""
    fit: dict | None = field(default=None, compare=False, hash=False)
    seed: int = 0  # the replicate seed (``seeds``), else the configuration's ``seed``
    #: whether the cell's maps can depend on its replicate seed (a learned or seeded
    #: descriptor, a matcher whose ``uses_seed()``); the replicates of a seed-free cell
    #: share one maps folder (:func:`~shapebench.evaluation.stages.maps_dir`)
    maps_seeded: bool = field(default=True, compare=False, hash=False)
    #: set by the runner: how many shards matched the cell's pairs first, and their timings
    map_shards: int = field(default=0, compare=False, hash=False)
    shard_timings: tuple = field(default=(), compare=False, hash=False)


@dataclass(frozen=True)
class FitSpec:
    """A learned descriptor to fit on a dataset's training split.

    ``fit_id`` is hashed from what the fit reads only (training and validation shapes'
    and ground truth's content hashes, the descriptor's name, params and versions, the
    seed): evaluation options never enter it, so identical fits share one id across
    run directories (and are reused through the cache).
    """

    dataset: str  # the dataset label whose training split is used
    descriptor: str
    fit_id: str
    provenance: dict = field(default_factory=dict, compare=False, hash=False)
    registrations: dict = field(default_factory=dict, compare=False, hash=False)
    seed: int = 0
