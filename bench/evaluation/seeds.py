"""The one seed derivation: which seed reaches what, documented here and used everywhere.

A configuration has a ``seed`` and, optionally, a replicate axis ``seeds = [0, 1, 2]``.
Three seeds follow from them, and nothing else seeds a run:

``pair seed`` (:func:`pair_seed`)
    The configuration's ``seed``. It draws the evaluation pairs (``sampled`` pair lists)
    and each pair's query points, and it is the same in every replicate: the replicates
    of a seeds axis score the same pairs at the same points, so their spread is that of
    what the replicate seed drives, not of the sampling of the evaluation.
``replicate seed`` (:func:`replicate_seeds`)
    One per replicate: each of ``seeds``, else ``[seed]``. Every cell and fit is planned
    once per replicate seed; it is the cell's and the fit's ``seed`` (the ``seed`` column
    of every table) and enters their ids.
``component seed`` (:func:`component_params`)
    What a component gets: a descriptor being fitted, a method, a metric (its
    constructor's ``seed`` parameter, where it has one and the configuration's ``params``
    do not set it) and a matcher (``match(..., seed=)``) get the replicate seed of their
    cell or fit. A ``seed`` given in a component's ``params`` wins (and is the same in
    every replicate).

With no ``seeds`` axis, all three are the configuration's ``seed``.

A match cell whose maps the replicate seed cannot change (a descriptor that neither
learns nor takes a ``seed``, and a matcher whose ``uses_seed()`` is false: WKS +
fmap+zoomout) is still one cell per replicate, but its replicates share one maps folder,
filed under the configuration's ``seed`` (:func:`shapebench.evaluation.stages.maps_dir`):
each pair is matched once, and every replicate scores the same maps.
"""

from __future__ import annotations

import inspect
from typing import Any


def pair_seed(config: Any) -> int:
    """The seed of the evaluation pairs and their query points: the configuration's ``seed``."""
    return int(config.seed)


def replicate_seeds(config: Any) -> list[int]:
    """The seeds the matrix is run with: ``seeds`` (an axis: every cell and fit once per
    seed, duplicates dropped), else ``[seed]``."""
    return list(dict.fromkeys(config.seeds)) if config.seeds else [int(config.seed)]


def takes_seed(cls: Any) -> bool:
    """Whether a component's constructor has a ``seed`` parameter."""
    try:
        return "seed" in inspect.signature(cls.__init__).parameters
    except (TypeError, ValueError):
        return False


def component_params(cls: Any, params: dict[str, Any], seed: int) -> dict[str, Any]:
    """``params`` with the component seed ``seed`` added where ``cls`` takes a ``seed``
    and ``params`` do not set one."""
    out = dict(params)
    if "seed" not in out and takes_seed(cls):
        out["seed"] = int(seed)
    return out


__all__ = ["component_params", "pair_seed", "replicate_seeds", "takes_seed"]
