"""Progress bars of the whole library: one place that decides whether a bar is drawn.

Every long step (over a few seconds) shows a ``tqdm`` bar made by :func:`bar`. A bar is
drawn only where someone can watch it: never when the caller turned it off, never while
``SHAPEBENCH_QUIET=1`` is set (``shapebench ... --quiet`` sets it, for its worker
processes too), and never when the output is not a terminal (``tqdm``'s ``disable=None``),
so that a redirected log holds log lines, not bars.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

QUIET_ENV = "SHAPEBENCH_QUIET"


def quiet() -> bool:
    """Whether ``SHAPEBENCH_QUIET`` turns every bar off."""
    return os.environ.get(QUIET_ENV, "").strip() not in ("", "0")


def set_quiet(value: bool = True) -> None:
    """Turn every bar off (or back on) in this process and the processes it starts."""
    if value:
        os.environ[QUIET_ENV] = "1"
    else:
        os.environ.pop(QUIET_ENV, None)


def bar(iterable: Iterable[Any] | None = None, *, enabled: bool = True, **kwargs: Any):
    """A ``tqdm`` bar (``tqdm.auto``), off unless ``enabled``, not quiet, and on a terminal.

    Parameters
    ----------
    iterable : iterable, optional
    enabled : bool
        The caller's own switch (a ``progress`` parameter).
    **kwargs
        ``tqdm``'s (``desc``, ``total``, ``unit``, ``leave``...); ``disable`` is decided here.
    """
    from tqdm.auto import tqdm

    kwargs.pop("disable", None)
    disable = True if (not enabled or quiet()) else None  # None: off when not a terminal
    return tqdm(iterable, disable=disable, **kwargs)
