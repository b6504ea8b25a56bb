"""Errors and small helpers shared by the mesh readers (:mod:`~shapebench.geometry.io`,
:mod:`~shapebench.geometry.ply`, :mod:`~shapebench.geometry.obj`).

Kept apart from :mod:`shapebench.geometry.io` so that the format readers and the
dispatcher import one way (io -> ply/obj -> meshtext).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger("shapebench.geometry.io")  # the readers' messages, as before


class MeshFormatError(ValueError):
    """A mesh file is missing, unreadable or malformed. The message names the file."""


def _fail(path: str | Path, problem: str) -> MeshFormatError:
    return MeshFormatError(f"{path}: {problem}")


def _read_bytes(path: Path) -> bytes:
    """The file's bytes; a missing, unreadable or blank file is a :class:`MeshFormatError`."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _fail(path, f"cannot read file ({exc.strerror})") from exc
    if not data.strip():
        raise _fail(path, "file is empty")
    return data


def _read_text(path: Path) -> str:
    data = _read_bytes(path)
    try:
        return data.decode("ascii")
    except UnicodeDecodeError as exc:
        raise _fail(path, "not an ASCII text file (binary files are not supported "
                          "for this format)") from exc


def _face_array(path: Path, triangles: list[tuple[int, int, int]]) -> np.ndarray:
    """``(m, 3) int64`` triangles; an index beyond 64 bits is an error naming the face."""
    try:
        return np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    except OverflowError:
        row = next(i for i, t in enumerate(triangles) if any(abs(v) >= 2**63 for v in t))
        raise _fail(path, f"face {row} has a vertex index that does not fit in 64 bits "
                          f"({max(triangles[row], key=abs)})") from None


def _fan(polygon: list[int] | np.ndarray) -> list[tuple[int, int, int]]:
    return [(polygon[0], polygon[i], polygon[i + 1]) for i in range(1, len(polygon) - 1)]


def _polygon_message(path: Path, n_polygons: int, n_faces: int, triangulate: bool) -> None:
    if not triangulate:
        raise _fail(path, f"{n_polygons} of {n_faces} faces are polygons with more than three "
                          f"vertices (pass triangulate=True to split them into fans)")
    logger.warning("%s: %d of %d faces are polygons with more than three vertices; "
                   "fan-triangulated", path, n_polygons, n_faces)
