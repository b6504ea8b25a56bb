"""Paths read from data files and run files, confined to the folder they belong to.

A ``dataset.toml`` names its ``pairs_file``, a run's ``fit.json`` names its ``model_file``;
both are *relative* names inside a root. :func:`confined_path` refuses absolute paths,
``..`` components and symbolic links that lead outside the root, so a data file cannot make
the benchmark read (and then quote) an arbitrary file of the machine.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path, PurePath


def _umask() -> int:
    try:  # Linux says it without changing it
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere, reading the umask sets it: put it back at once
    os.umask(mask)
    return mask


def follow_umask(path: str | Path, directory: bool = False) -> None:
    """Give a file or folder made by ``tempfile`` (``0600`` / ``0700``) the permissions
    the user's umask gives new files (``0666 & ~umask``, folders ``0777 & ~umask``), so
    that a run shared with colleagues (``umask 022`` or ``002``) can be read by them."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def confined_path(root: str | Path, name: str, what: str,
                  error: type[Exception] = ValueError) -> Path:
    """``root / name``, provided it stays inside ``root``.

    Parameters
    ----------
    root : str or Path
        The folder the name is relative to (a dataset root, a run's model folder).
    name : str
        The relative path read from a file.
    what : str
        What to call it in messages, e.g. ``"dataset.toml: pairs_file"``.
    error : exception class
        Raised (with a message naming ``what`` and the rule) when the name escapes.

    Returns
    -------
    Path
        ``Path(root) / name``.
    """
    if not isinstance(name, str) or not name.strip():
        raise error(f"{what} must be a non-empty relative path")
    pure = PurePath(name)
    if pure.is_absolute() or name.startswith("~"):
        raise error(f"{what} must be relative to {root}, not an absolute path")
    if ".." in pure.parts:
        raise error(f"{what} must stay inside {root} ('..' is not allowed)")
    path = Path(root) / pure
    if not path.resolve().is_relative_to(Path(root).resolve()):
        raise error(f"{what} leads outside {root} (through a symbolic link)")
    return path


def file_sha256(path: Path) -> str:
    """The sha256 hex digest of a file's bytes (read in 1 MiB blocks)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
