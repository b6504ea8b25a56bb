"""JSON-ready copies of parameters, metadata and results: the one JSON cleaner of the package.

``run.json`` / ``cell.json`` / ``fit.json``, checkpoint metadata and cache keys all go
through :func:`jsonable`, so numpy scalars, arrays and paths are written the same way
everywhere (numbers as numbers, never as strings).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import PurePath
from typing import Any

import numpy as np

_PLAIN = (str, int, float, bool, type(None))


def jsonable(value: Any, *, array: Callable[[np.ndarray], Any] | None = None,
             fallback: Callable[[Any], Any] = str, sort_keys: bool = False) -> Any:
    """A copy of ``value`` that :func:`json.dumps` accepts.

    Parameters
    ----------
    value : any
        Mappings become dicts with ``str`` keys, lists and tuples lists, numpy scalars
        Python numbers, numpy arrays lists, paths strings; ``str``, ``int``, ``float``,
        ``bool`` and ``None`` are kept (NaN and infinities too).
    array : callable, optional
        How to write a numpy array (default: ``ndarray.tolist``, recursively cleaned);
        e.g. a digest, for cache keys.
    fallback : callable
        How to write anything else (default ``str``; ``repr`` for cache keys).
    sort_keys : bool
        Order every mapping by its keys (as strings).
    """
    def clean(v: Any) -> Any:
        if isinstance(v, Mapping):
            keys = sorted(v, key=str) if sort_keys else list(v)
            return {str(k): clean(v[k]) for k in keys}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.ndarray):
            return array(v) if array is not None else clean(v.tolist())
        if isinstance(v, np.generic):
            item = v.item()
            return item if isinstance(item, _PLAIN) else fallback(v)
        if isinstance(v, PurePath):
            return str(v)
        if isinstance(v, _PLAIN):
            return v
        return fallback(v)

    return clean(value)
