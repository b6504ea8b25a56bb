"""What a user is told when a command cannot start: one or two lines, no traceback.

:func:`explain` turns the errors that bad input raises (a configuration key, a dataset
root, a mesh file, a run directory, a plugin) into a message that names the file, key or
option and says what to do; ``None`` for anything else (a bug: the command line shows its
type and message, and ``-vv`` the traceback). A command that fails with an explained
error before any work ran exits with status 2.
"""

from __future__ import annotations

from shapebench.core.plugins import PluginLoadError, UnknownPluginError
from shapebench.core.schema import ConfigError
from shapebench.datasets.base import DatasetError
from shapebench.geometry.meshtext import MeshFormatError
from shapebench.run.results import RunDirError


def explain(exc: BaseException) -> str | None:
    """A one- or two-line message for an input error, or ``None`` (not an input error)."""
    if isinstance(exc, (ConfigError, RunDirError, UnknownPluginError, PluginLoadError)):
        return str(exc)
    if isinstance(exc, MeshFormatError):
        return f"{exc}\n  fix or remove that mesh file, or point the dataset elsewhere"
    if isinstance(exc, DatasetError):
        return (f"{exc}\n  give the dataset's folder with --data-root (or $SHAPEBENCH_DATA, or "
                "the entry's root)")
    if isinstance(exc, OSError) and exc.filename is not None:
        return (f"cannot use {exc.filename}: {exc.strerror or exc}\n  choose a folder you can "
                "write (--out) or fix the path")
    return None


def report(exc: BaseException, command: str, verbose: int) -> tuple[str, int]:
    """``(message, exit status)`` for an exception that ended ``command``: status 2 for an
    explained input error (nothing ran), 1 otherwise (with the type, and a pointer to
    ``-vv`` unless it is given)."""
    message = explain(exc)
    if message is not None:
        return f"{command}: {message}", 2
    hint = "" if verbose >= 2 else " (-vv shows the traceback)"
    return f"{command}: {type(exc).__name__}: {exc}{hint}", 1
