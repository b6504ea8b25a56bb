"""Reading and writing triangle meshes: OFF, PLY, OBJ and TOSCA's ``.vert``/``.tri`` pair.

Vertex order is sacred: ground-truth correspondences index vertices by their position in
the file, so every reader here returns vertices exactly in file order, keeping duplicate
and unreferenced vertices. Nothing is merged, cleaned or reordered.

Backends
--------
Every file is first parsed by the project's own reader, which checks counts against the
file size and every face index against the vertices *before* allocating anything or
calling native code (a malformed OBJ once segfaulted pymeshlab; a 188-byte PLY header
once asked for 8 GB):

* ASCII OFF is parsed with numpy (``np.loadtxt`` on the vertex and face blocks).
  On a 4,999-vertex FAUST_r mesh (``tr_reg_000.off``) it took 7.6 ms against 16.9 ms for
  pymeshlab (and 20.6 ms against 43.2 ms on a busy machine).
* PLY (ASCII and binary): :mod:`shapebench.geometry.ply`.
* OBJ (``v``/``f``, relative indices per the OBJ spec): :mod:`shapebench.geometry.obj`.
* ``backend="pymeshlab"`` re-reads a file the project's reader accepted with pymeshlab
  (kept for comparison); its vertex and face counts are checked against the file's, so a
  silently renumbered mesh or dropped face is an error.
* ``.vert``/``.tri`` (TOSCA): whitespace-separated coordinates, and 1-based triangles.

One policy for every format: a face that repeats a vertex index is kept, and
:func:`~shapebench.geometry.validate.validate_mesh` reports it as degenerate.

Polygons (faces with more than three vertices) are split into a fan of triangles
``(v0, v_i, v_{i+1})`` with a logged warning naming the file when ``triangulate=True``,
and refused with a :class:`MeshFormatError` otherwise.

Writers (:func:`write_mesh`) are plain ASCII with 17 significant digits, so a
write -> read round trip reproduces every float64 coordinate exactly.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

import numpy as np

from shapebench.geometry.meshtext import (  # noqa: F401 - MeshFormatError is public here
    MeshFormatError,
    _face_array,
    _fail,
    _fan,
    _polygon_message,
    _read_bytes,
    _read_text,
)
from shapebench.geometry.obj import read_obj
from shapebench.geometry.ply import read_ply
from shapebench.geometry.shape import Shape

logger = logging.getLogger(__name__)

READ_FORMATS = (".off", ".ply", ".obj", ".vert", ".tri")
WRITE_FORMATS = (".off", ".ply", ".obj")
BACKENDS = ("auto", "numpy", "pymeshlab")

# OFF keywords whose vertex lines start with x y z (colours, normals, texture coordinates
# may follow and are ignored). "4OFF"/"nOFF" (other dimensions) and binary OFF are refused.
_OFF_KEYWORD = re.compile(r"^(ST)?C?N?OFF$")


# -- public API ----------------------------------------------------------------------


def read_mesh(
    path: str | Path,
    *,
    validate: bool = True,
    triangulate: bool = True,
    backend: str = "auto",
) -> Shape:
    """Read a triangle mesh, keeping the file's vertex order exactly.

    Parameters
    ----------
    path : str or Path
        A ``.off``, ``.ply``, ``.obj`` file, or a TOSCA ``.vert`` (or ``.tri``) file whose
        partner with the other suffix lies beside it.
    validate : bool
        Run :func:`shapebench.geometry.validate.validate_mesh` (default settings) on the
        result; it raises :class:`~shapebench.geometry.validate.MeshValidationError` for
        NaN/inf coordinates, an empty mesh, and the ``strict`` problems it documents.
    triangulate : bool
        Fan-triangulate polygonal faces (with a logged warning); if False, a file with
        polygons raises :class:`MeshFormatError`.
    backend : {"auto", "numpy", "pymeshlab"}
        ``"auto"`` and ``"numpy"`` use the project's readers; ``"pymeshlab"`` re-reads the
        file with pymeshlab after the project's reader has checked it.

    Returns
    -------
    Shape
        ``vertices (n_vertices, 3) float64``, ``faces (n_faces, 3) int64``;
        ``name`` is the file stem and ``source`` the path as given.

    Raises
    ------
    MeshFormatError
        Missing file, unknown suffix, empty file, bad header, counts that do not match the
        data, non-numeric values, face indices out of range, or polygons with
        ``triangulate=False``.
    """
    path = Path(path)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    suffix = path.suffix.lower()
    if suffix not in READ_FORMATS:
        raise _fail(path, f"unsupported mesh format {path.suffix!r} (readable: {READ_FORMATS})")
    if suffix in (".vert", ".tri"):
        return read_vert_tri(path.with_suffix(".vert"), path.with_suffix(".tri"),
                             validate=validate)
    if not path.is_file():
        raise _fail(path, "file not found")

    vertices, faces = _read_checked(path, suffix, triangulate)
    if backend == "pymeshlab":  # only ever handed a file the project's reader accepted
        vertices, faces = _read_pymeshlab(path, triangulate)
    _check_indices(path, faces, vertices.shape[0])
    return _finish(path, vertices, faces, validate)


def read_vert_tri(
    vert_path: str | Path, tri_path: str | Path, *, validate: bool = True
) -> Shape:
    """Read a TOSCA ``.vert`` / ``.tri`` pair.

    Parameters
    ----------
    vert_path : str or Path
        One vertex per line: ``x y z``.
    tri_path : str or Path
        One triangle per line: three **1-based** vertex indices.
    validate : bool
        As in :func:`read_mesh`.

    Returns
    -------
    Shape
        Named after the ``.vert`` file's stem, with ``source`` the ``.vert`` path.
    """
    vert_path, tri_path = Path(vert_path), Path(tri_path)
    vertices = _loadtxt_block(vert_path, np.float64, 3, "vertex")
    faces = _loadtxt_block(tri_path, np.int64, 3, "triangle")
    if faces.size and faces.min() < 1:
        row = int(np.argmin(faces.min(axis=1)))
        raise _fail(tri_path, f"triangle {row} (line {row + 1}) has index {faces[row].min()}; "
                              f"indices in a .tri file are 1-based")
    faces = faces - 1
    _check_indices(tri_path, faces, vertices.shape[0], one_based=True)
    return _finish(vert_path, vertices, faces, validate)


def write_mesh(path: str | Path, shape: Shape) -> None:
    """Write ``shape`` as ASCII ``.off``, ``.ply`` or ``.obj`` (chosen by suffix).

    Coordinates are written with 17 significant digits, so reading the file back gives
    bit-identical vertices, in the same order. Faces are 0-based in OFF/PLY and 1-based in
    OBJ, as those formats require.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITE_FORMATS:
        raise _fail(path, f"cannot write format {path.suffix!r} (writable: {WRITE_FORMATS})")
    v, f = shape.vertices, shape.faces
    with open(path, "w", encoding="ascii", newline="\n") as out:
        if suffix == ".off":
            out.write(f"OFF\n{v.shape[0]} {f.shape[0]} 0\n")
            np.savetxt(out, v, fmt="%.17g")
            np.savetxt(out, np.column_stack([np.full(len(f), 3), f]), fmt="%d")
        elif suffix == ".ply":
            out.write(
                "ply\nformat ascii 1.0\ncomment written by shapebench\n"
                f"element vertex {v.shape[0]}\n"
                "property double x\nproperty double y\nproperty double z\n"
                f"element face {f.shape[0]}\n"
                "property list uchar int vertex_indices\nend_header\n"
            )
            np.savetxt(out, v, fmt="%.17g")
            np.savetxt(out, np.column_stack([np.full(len(f), 3), f]), fmt="%d")
        else:
            out.write("# written by shapebench\n")
            np.savetxt(out, v, fmt="v %.17g %.17g %.17g")
            np.savetxt(out, f + 1, fmt="f %d %d %d")


# -- helpers shared by the readers -------------------------------------------------------


def _read_checked(path: Path, suffix: str, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    """The project's own parser for ``suffix``: checks every count and index first."""
    if suffix == ".off":
        return _read_off_numpy(path, triangulate)
    if suffix == ".ply":
        return read_ply(path, triangulate)
    return read_obj(path, triangulate)


def _finish(path: Path, vertices: np.ndarray, faces: np.ndarray, validate: bool) -> Shape:
    shape = Shape(vertices, faces, name=path.stem, source=str(path))
    if validate:
        from shapebench.geometry.validate import validate_mesh

        validate_mesh(shape, source=str(path))
    return shape


def _check_indices(path: Path, faces: np.ndarray, n_vertices: int, one_based: bool = False):
    """Refuse faces that refer to vertices the file does not have."""
    if faces.size == 0:
        return
    bad = (faces < 0) | (faces >= n_vertices)
    if bad.any():
        row = int(np.flatnonzero(bad.any(axis=1))[0])
        shown = faces[row] + 1 if one_based else faces[row]
        raise _fail(path, f"face {row} {shown.tolist()} refers to a vertex outside "
                          f"0..{n_vertices - 1} ({int(bad.any(axis=1).sum())} such faces; "
                          f"the file has {n_vertices} vertices)")


def _content_lines(text: str) -> tuple[list[str], Sequence[int]]:
    """Non-blank lines with ``#`` comments removed, and their 1-based line numbers."""
    raw = text.splitlines()
    if "#" not in text and all(map(str.strip, raw)):  # the common case, kept fast
        return raw, range(1, len(raw) + 1)
    lines: list[str] = []
    numbers: list[int] = []
    for number, line in enumerate(raw, start=1):
        if "#" in line:
            line = line.split("#", 1)[0]
        if line.strip():
            lines.append(line)
            numbers.append(number)
    return lines, numbers


def _loadtxt_block(path: Path, dtype: type, width: int, what: str) -> np.ndarray:
    """A whitespace table with ``width`` columns (``.vert``/``.tri``), with clear errors."""
    if not path.is_file():
        raise _fail(path, "file not found")
    lines, numbers = _content_lines(_read_text(path))
    try:
        table = np.loadtxt(lines, dtype=dtype, ndmin=2)
    except ValueError:
        table = None
    if table is None or table.shape[1] != width:
        _locate_bad_row(path, lines, numbers, dtype, width, what)
    return table


def _locate_bad_row(path: Path, lines: list[str], numbers: Sequence[int], dtype: type,
                    width: int, what: str) -> NoReturn:
    """Find the first malformed row of a table and raise an error naming it."""
    kind = "integer" if dtype is np.int64 else "numeric"
    for row, (line, number) in enumerate(zip(lines, numbers, strict=True)):
        tokens = line.split()
        if len(tokens) < width:
            raise _fail(path, f"line {number}: {what} {row} has {len(tokens)} values, "
                              f"expected {width}")
        for token in tokens[:width]:
            try:
                int(token) if dtype is np.int64 else float(token)
            except ValueError:
                raise _fail(path, f"line {number}: {what} {row} has non-{kind} value "
                                  f"{token[:20]!r}") from None
    raise _fail(path, f"{what} rows do not all have {width} values")


# -- OFF (numpy) -------------------------------------------------------------------------


def _read_off_numpy(path: Path, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    lines, numbers = _content_lines(_read_text(path))
    if not lines:
        raise _fail(path, "file is empty (only comments)")
    head = lines[0].split()
    if "BINARY" in (t.upper() for t in head):
        raise _fail(path, "binary OFF is not supported")
    if not _OFF_KEYWORD.match(head[0]):
        raise _fail(path, f"bad header: first line must be 'OFF', got {lines[0].strip()[:20]!r}")
    counts = head[1:]
    start = 1
    if not counts:
        if len(lines) < 2:
            raise _fail(path, "bad header: missing the 'n_vertices n_faces n_edges' line")
        counts = lines[1].split()
        start = 2
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (ValueError, IndexError):
        raise _fail(path, f"bad header: expected 'n_vertices n_faces n_edges', got "
                          f"{' '.join(counts)[:40]!r}") from None
    if n_vertices < 0 or n_faces < 0:
        raise _fail(path, f"bad header: negative counts {n_vertices} {n_faces}")

    n_data = len(lines) - start
    if n_data != n_vertices + n_faces:
        raise _fail(path, f"wrong counts: header declares {n_vertices} vertices and {n_faces} "
                          f"faces ({n_vertices + n_faces} lines) but the file has {n_data} "
                          f"data lines")
    vertex_lines = lines[start:start + n_vertices]
    face_lines = lines[start + n_vertices:]

    vertices = np.zeros((0, 3), dtype=np.float64)
    if n_vertices:
        try:
            vertices = np.loadtxt(vertex_lines, dtype=np.float64, usecols=(0, 1, 2), ndmin=2)
        except ValueError:
            _locate_bad_row(path, vertex_lines, numbers[start:start + n_vertices],
                            np.float64, 3, "vertex")

    faces = np.zeros((0, 3), dtype=np.int64)
    if n_faces:
        try:
            table = np.loadtxt(face_lines, dtype=np.int64, ndmin=2)
        except ValueError:  # ragged rows (polygons) or a bad value: go line by line
            table = None
        if table is not None and table.shape[1] >= 4 and (table[:, 0] == 3).all():
            faces = table[:, 1:4]
        else:
            faces = _off_faces_by_line(path, face_lines, numbers[start + n_vertices:],
                                       triangulate)
    return vertices, faces


def _off_faces_by_line(path: Path, lines: list[str], numbers: Sequence[int],
                       triangulate: bool) -> np.ndarray:
    """Parse OFF face lines one at a time: polygons, colours, and precise errors."""
    triangles: list[tuple[int, int, int]] = []
    n_polygons = 0
    for row, (line, number) in enumerate(zip(lines, numbers, strict=True)):
        tokens = line.split()
        try:
            values = [int(t) for t in tokens]
        except ValueError:
            bad = next(t for t in tokens if not _is_int(t))
            raise _fail(path, f"line {number}: face {row} has non-integer value "
                              f"{bad[:20]!r}") from None
        size = values[0]
        if size < 3:
            raise _fail(path, f"line {number}: face {row} has {size} vertices (at least 3 "
                              f"needed)")
        if len(values) < size + 1:
            raise _fail(path, f"line {number}: face {row} declares {size} vertices but lists "
                              f"{len(values) - 1}")
        polygon = values[1:size + 1]
        if size > 3:
            n_polygons += 1
        triangles.extend(_fan(polygon))
    if n_polygons:
        _polygon_message(path, n_polygons, len(lines), triangulate)
    return _face_array(path, triangles)


def _is_int(token: str) -> bool:
    try:
        int(token)
    except ValueError:
        return False
    return True


# -- PLY / OBJ (pymeshlab) ---------------------------------------------------------------


def _declared_counts(path: Path) -> tuple[int, int]:
    """How many vertices and faces the file itself declares (PLY header, OBJ lines)."""
    suffix = path.suffix.lower()
    data = path.read_bytes()
    if not data.strip():
        raise _fail(path, "file is empty")
    if suffix == ".ply":
        end = data.find(b"end_header")
        if not data.startswith(b"ply") or end < 0:
            raise _fail(path, "bad header: a PLY file starts with 'ply' and has 'end_header'")
        header = data[:end].decode("ascii", errors="replace")
        counts = dict(re.findall(r"^element\s+(\w+)\s+(\d+)", header, flags=re.M))
        if "vertex" not in counts:
            raise _fail(path, "bad header: no 'element vertex N' line")
        return int(counts["vertex"]), int(counts.get("face", 0))
    if suffix == ".obj":
        n_v = len(re.findall(rb"^[ \t]*v[ \t]", data, flags=re.M))
        n_f = len(re.findall(rb"^[ \t]*f[ \t]", data, flags=re.M))
        return n_v, n_f
    if suffix == ".off":
        lines, _ = _content_lines(data.decode("ascii", errors="replace"))
        tokens = " ".join(lines[:2]).split()[1:3]
        try:
            return int(tokens[0]), int(tokens[1])
        except (ValueError, IndexError):
            raise _fail(path, "bad header: expected 'OFF' then 'n_vertices n_faces "
                              "n_edges'") from None
    raise _fail(path, f"pymeshlab backend does not handle {suffix!r}")


def _read_pymeshlab(path: Path, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    import pymeshlab

    n_vertices, n_faces = _declared_counts(path)
    meshes = pymeshlab.MeshSet()
    try:
        meshes.load_new_mesh(str(path))
    except pymeshlab.PyMeshLabException as exc:
        detail = " ".join(str(exc).split())
        raise _fail(path, f"pymeshlab could not read the file: {detail}") from exc
    mesh = meshes.current_mesh()
    vertices = np.array(mesh.vertex_matrix(), dtype=np.float64)
    faces = np.array(mesh.face_matrix(), dtype=np.int64).reshape(-1, 3)
    if vertices.shape[0] != n_vertices:
        raise _fail(path, f"wrong counts: the file declares {n_vertices} vertices but "
                          f"pymeshlab returned {vertices.shape[0]}; refusing a renumbered mesh")
    if faces.shape[0] == n_faces:
        return vertices, faces  # all triangles, as declared

    # pymeshlab triangulated polygons itself (more triangles than faces) or dropped faces.
    polygons = mesh.polygonal_face_list()
    if len(polygons) != n_faces:
        raise _fail(path, f"wrong counts: the file has {n_faces} faces but pymeshlab kept "
                          f"{len(polygons)} (does a face refer to a missing vertex?)")
    n_polygons = sum(len(p) > 3 for p in polygons)
    if n_polygons:
        _polygon_message(path, n_polygons, n_faces, triangulate)
    triangles = [t for p in polygons for t in _fan([int(i) for i in p])]
    return vertices, np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
