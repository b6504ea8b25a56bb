"""The project's PLY reader (ASCII and binary), which checks the header against the file first.

Before any array is allocated, the element counts of the header are checked against the
size of the file: in a binary file every element needs at least the bytes of its scalar
properties and list counts, in an ASCII file every element needs a line of its own. A
188-byte file that declares 10^9 vertices is therefore refused at once, not after
gigabytes of allocation. Each list is checked against the bytes (or tokens) that remain
before it is read.

Only the ``vertex`` element's ``x``, ``y``, ``z`` and the ``face`` element's
``vertex_indices`` (or ``vertex_index``) list are kept; other elements and properties are
read past. Faces with more than three vertices are fan-triangulated (or refused, with
``triangulate=False``); faces that repeat a vertex are kept (as in OFF and OBJ) and
reported as degenerate by :func:`validate_mesh`. Every problem is a
:class:`~shapebench.geometry.io.MeshFormatError` naming the file, the header line or the
element, and the rule broken.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shapebench.geometry.meshtext import _face_array, _fail, _fan, _polygon_message, _read_bytes

#: PLY scalar types and their numpy codes.
TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
         "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
         "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
         "float64": "f8"}
FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
MAX_HEADER_BYTES = 1 << 16
FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class _Property:
    name: str
    dtype: str  # numpy code of the value (of the items, for a list)
    count_dtype: str | None = None  # numpy code of a list's count; None for a scalar


@dataclass
class _Element:
    name: str
    count: int
    line: int
    properties: list[_Property] = field(default_factory=list)

    def min_bytes(self) -> int:
        """Bytes one element takes at least in a binary file (lists may be empty)."""
        return sum(np.dtype(p.count_dtype or p.dtype).itemsize for p in self.properties)


def read_ply(path: Path, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(n, 3) float64`` and triangles ``(m, 3) int64`` of a PLY file."""
    data = _read_bytes(path)
    fmt, elements, body = _parse_header(path, data)
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise _fail(path, "bad header: no 'element vertex N' line")
    names = {p.name: p for p in vertex.properties}
    for axis in "xyz":
        if axis not in names or names[axis].count_dtype is not None:
            raise _fail(path, f"bad header (line {vertex.line}): element vertex has no scalar "
                              f"property {axis!r}")
    face = next((e for e in elements if e.name == "face"), None)
    if face is not None and face.count:
        lists = [p for p in face.properties if p.name in FACE_LISTS and p.count_dtype]
        if not lists:
            raise _fail(path, f"bad header (line {face.line}): element face has no list "
                              f"property 'vertex_indices'")
        if np.dtype(lists[0].dtype).kind not in "iu":
            raise _fail(path, f"bad header (line {face.line}): face vertex indices must have "
                              f"an integer type, not {lists[0].dtype}")
    _check_size(path, fmt, elements, body)
    if fmt == "ascii":
        vertices, polygons = _read_ascii(path, elements, body)
    else:
        vertices, polygons = _read_binary(path, FORMATS[fmt], elements, body)
    return vertices, _triangles(path, polygons, triangulate)


# -- header ------------------------------------------------------------------------------


def _parse_header(path: Path, data: bytes) -> tuple[str, list[_Element], bytes]:
    end = data.find(b"end_header", 0, MAX_HEADER_BYTES)
    if not data.startswith(b"ply") or end < 0:
        raise _fail(path, f"bad header: a PLY file starts with 'ply' and has 'end_header' "
                          f"within its first {MAX_HEADER_BYTES} bytes")
    newline = data.find(b"\n", end)
    body = data[newline + 1:] if newline >= 0 else b""
    try:
        header = data[:end].decode("ascii")
    except UnicodeDecodeError:
        raise _fail(path, "bad header: the header is not ASCII text") from None
    fmt = None
    elements: list[_Element] = []
    for number, line in enumerate(header.splitlines(), start=1):
        tokens = line.split()
        if number == 1:
            if tokens != ["ply"]:
                raise _fail(path, "bad header: line 1 must be 'ply'")
            continue
        if not tokens or tokens[0] in ("comment", "obj_info"):
            continue
        if tokens[0] == "format":
            if len(tokens) != 3 or tokens[1] not in FORMATS:
                raise _fail(path, f"bad header (line {number}): format must be one of "
                                  f"{sorted(FORMATS)} with a version")
            fmt = tokens[1]
        elif tokens[0] == "element":
            if len(tokens) != 3 or not re.fullmatch(r"\d{1,18}", tokens[2]):
                raise _fail(path, f"bad header (line {number}): expected 'element NAME "
                                  f"COUNT' with a non-negative integer count")
            elements.append(_Element(tokens[1], int(tokens[2]), number))
        elif tokens[0] == "property":
            if not elements:
                raise _fail(path, f"bad header (line {number}): property before any element")
            elements[-1].properties.append(_parse_property(path, number, tokens))
        else:
            raise _fail(path, f"bad header (line {number}): unknown keyword "
                              f"{tokens[0][:20]!r}")
    if fmt is None:
        raise _fail(path, "bad header: no 'format' line")
    for element in elements:
        if element.count and not element.properties:
            raise _fail(path, f"bad header (line {element.line}): element {element.name} "
                              f"has no properties")
    return fmt, elements, body


def _parse_property(path: Path, number: int, tokens: list[str]) -> _Property:
    if len(tokens) == 3 and tokens[1] in TYPES:
        return _Property(tokens[2], TYPES[tokens[1]])
    if (len(tokens) == 5 and tokens[1] == "list" and tokens[2] in TYPES
            and tokens[3] in TYPES and TYPES[tokens[2]][0] in "iu"):
        return _Property(tokens[4], TYPES[tokens[3]], TYPES[tokens[2]])
    raise _fail(path, f"bad header (line {number}): expected 'property TYPE NAME' or "
                      f"'property list COUNT_TYPE TYPE NAME' with integer COUNT_TYPE and "
                      f"types from {sorted(set(TYPES))}")


def _check_size(path: Path, fmt: str, elements: list[_Element], body: bytes) -> None:
    """Refuse element counts the file is too small to hold, before allocating anything."""
    if fmt == "ascii":
        available = body.count(b"\n") + (0 if body.endswith(b"\n") or not body else 1)
        needed = sum(e.count for e in elements)
        unit = "lines"
    else:
        available = len(body)
        needed = sum(e.count * e.min_bytes() for e in elements)
        unit = "bytes"
    if needed > available:
        declared = ", ".join(f"{e.count} {e.name}" for e in elements)
        raise _fail(path, f"wrong counts: the header declares {declared} elements, which need "
                          f"at least {needed} {unit} after the header, but the file has "
                          f"{available}")


# -- ASCII -------------------------------------------------------------------------------


def _read_ascii(path: Path, elements: list[_Element],
                body: bytes) -> tuple[np.ndarray, list]:
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise _fail(path, "not an ASCII text file after an 'ascii' header") from None
    lines = [line for line in text.splitlines() if line.strip()]
    vertices = np.zeros((0, 3))
    polygons: list = np.zeros((0, 3), dtype=np.int64)
    start = 0
    for element in elements:
        block = lines[start:start + element.count]
        if len(block) < element.count:
            raise _fail(path, f"the file ends after {len(block)} of {element.count} "
                              f"{element.name} elements")
        start += element.count
        if element.name == "vertex":
            vertices = _ascii_vertices(path, element, block)
        elif element.name == "face" and element.count:
            polygons = _ascii_faces(path, element, block)
    return vertices, polygons


def _ascii_vertices(path: Path, element: _Element, block: list[str]) -> np.ndarray:
    columns = [i for axis in "xyz" for i, p in enumerate(element.properties) if p.name == axis]
    if all(p.count_dtype is None for p in element.properties) and block:
        try:
            table = np.loadtxt(block, dtype=np.float64, ndmin=2)
        except ValueError:
            table = None
        if table is not None and table.shape[1] == len(element.properties):
            return table[:, columns]
    rows = [_ascii_row(path, element, i, line) for i, line in enumerate(block)]
    return np.array([[float(row[c]) for c in columns] for row in rows],
                    dtype=np.float64).reshape(-1, 3)


def _ascii_faces(path: Path, element: _Element, block: list[str]) -> list | np.ndarray:
    which = next(i for i, p in enumerate(element.properties) if p.name in FACE_LISTS)
    if len(element.properties) == 1:
        try:
            table = np.loadtxt(block, dtype=np.int64, ndmin=2)
        except ValueError:
            table = None
        if table is not None and table.shape[1] == 4 and (table[:, 0] == 3).all():
            return table[:, 1:]
    return [_ascii_row(path, element, i, line)[which] for i, line in enumerate(block)]


def _ascii_row(path: Path, element: _Element, row: int, line: str) -> list:
    """One element's values, property by property (lists as lists of ints)."""
    tokens = line.split()
    where = f"element {element.name} {row}"
    values: list = []
    position = 0
    for prop in element.properties:
        integer = np.dtype(prop.dtype).kind in "iu"
        if prop.count_dtype is None:
            if position >= len(tokens):
                raise _fail(path, f"{where} has {len(tokens)} values, too few for its "
                                  f"{len(element.properties)} properties")
            values.append(_number(path, where, tokens[position], integer))
            position += 1
            continue
        count = _number(path, where, tokens[position], True) if position < len(tokens) else -1
        if count < 0 or position + 1 + count > len(tokens):
            raise _fail(path, f"{where}: list {prop.name!r} declares {count} values but the "
                              f"line has {max(len(tokens) - position - 1, 0)} after the count")
        values.append([_number(path, where, t, integer)
                       for t in tokens[position + 1:position + 1 + count]])
        position += 1 + count
    return values


def _number(path: Path, where: str, token: str, integer: bool) -> int | float:
    try:
        return int(token) if integer else float(token)
    except ValueError:
        kind = "integer" if integer else "numeric"
        raise _fail(path, f"{where} has non-{kind} value {token[:20]!r}") from None


# -- binary ------------------------------------------------------------------------------


def _read_binary(path: Path, endian: str, elements: list[_Element],
                 body: bytes) -> tuple[np.ndarray, list]:
    vertices = np.zeros((0, 3))
    polygons: list | np.ndarray = np.zeros((0, 3), dtype=np.int64)
    offset = 0
    for element in elements:
        if all(p.count_dtype is None for p in element.properties):
            dtype = np.dtype([(f"p{i}", endian + p.dtype)
                              for i, p in enumerate(element.properties)])
            table = _take(path, body, offset, dtype, element.count, element.name)
            offset += dtype.itemsize * element.count
            if element.name == "vertex":
                names = [p.name for p in element.properties]
                vertices = np.column_stack(
                    [table[f"p{names.index(a)}"].astype(np.float64) for a in "xyz"]
                ).reshape(-1, 3)
            continue
        polygons_here, offset = _binary_lists(path, endian, element, body, offset)
        if element.name == "face":
            polygons = polygons_here
    return vertices, polygons


def _take(path: Path, body: bytes, offset: int, dtype: np.dtype, count: int,
          name: str) -> np.ndarray:
    if offset + dtype.itemsize * count > len(body):
        raise _fail(path, f"the file ends inside the {count} {name} elements (byte "
                          f"{offset} of the body, {dtype.itemsize * count} bytes needed)")
    return np.frombuffer(body, dtype=dtype, count=count, offset=offset)


def _binary_lists(path: Path, endian: str, element: _Element, body: bytes,
                  offset: int) -> tuple[list | np.ndarray, int]:
    """Read an element with list properties; return its face lists (if any) and the offset."""
    which = next((i for i, p in enumerate(element.properties) if p.name in FACE_LISTS
                  and p.count_dtype), None)
    # fast path: every list holds exactly three values (a triangle mesh)
    fields = []
    for i, p in enumerate(element.properties):
        if p.count_dtype is None:
            fields.append((f"p{i}", endian + p.dtype))
        else:
            fields += [(f"n{i}", endian + p.count_dtype), (f"p{i}", endian + p.dtype, (3,))]
    dtype = np.dtype(fields)
    if offset + dtype.itemsize * element.count <= len(body):
        table = np.frombuffer(body, dtype=dtype, count=element.count, offset=offset)
        if all((table[f"n{i}"] == 3).all() for i, p in enumerate(element.properties)
               if p.count_dtype):
            faces = table[f"p{which}"].astype(np.int64) if which is not None else []
            return faces, offset + dtype.itemsize * element.count
    # general case, one element at a time, each list checked against the bytes left
    kept: list = []
    for row in range(element.count):
        for i, p in enumerate(element.properties):
            if p.count_dtype is None:
                offset += np.dtype(p.dtype).itemsize
                continue
            count_type = np.dtype(endian + p.count_dtype)
            if offset + count_type.itemsize > len(body):
                raise _fail(path, f"the file ends inside element {element.name} {row}")
            count = int(np.frombuffer(body, count_type, 1, offset)[0])
            offset += count_type.itemsize
            item = np.dtype(endian + p.dtype)
            if count < 0 or offset + count * item.itemsize > len(body):
                raise _fail(path, f"element {element.name} {row}: list {p.name!r} declares "
                                  f"{count} values, more than the {len(body) - offset} bytes "
                                  f"left in the file hold")
            if i == which:
                kept.append(np.frombuffer(body, item, count, offset).astype(np.int64).tolist())
            offset += count * item.itemsize
    if offset > len(body):
        raise _fail(path, f"the file ends inside the {element.name} elements")
    return kept, offset


# -- faces -------------------------------------------------------------------------------


def _triangles(path: Path, polygons: list | np.ndarray, triangulate: bool) -> np.ndarray:
    if isinstance(polygons, np.ndarray):
        return polygons.astype(np.int64).reshape(-1, 3)
    triangles: list[tuple[int, int, int]] = []
    n_polygons = 0
    for row, polygon in enumerate(polygons):
        if len(polygon) < 3:
            raise _fail(path, f"element face {row} has {len(polygon)} vertices (at least 3 "
                              f"needed)")
        n_polygons += len(polygon) > 3
        triangles.extend(_fan(polygon))
    if n_polygons:
        _polygon_message(path, n_polygons, len(polygons), triangulate)
    return _face_array(path, triangles)
