"""The project's Wavefront OBJ reader: vertices and faces, checked before anything is built.

Only ``v`` and ``f`` statements matter; ``vt``, ``vn``, groups, materials, lines and
points are skipped. A face corner is ``i``, ``i/t``, ``i//n`` or ``i/t/n``; only the vertex
index ``i`` is kept. Following the OBJ specification, indices are 1-based and a negative
index counts back from the last vertex defined *before* the face (``-1`` is that vertex);
0 is never valid. A positive index may name a vertex defined later in the file (common
loaders accept that) but never one past the file's last vertex.

Every problem is a :class:`~shapebench.geometry.io.MeshFormatError` naming the file, the
line and the rule broken; nothing is silently dropped, wrapped around or renumbered.
Faces that repeat a vertex are kept (as in OFF and PLY); :func:`validate_mesh` reports
them as degenerate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapebench.geometry.io import _face_array, _fail, _fan, _polygon_message, _read_text


def read_obj(path: Path, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(n, 3) float64`` and triangles ``(m, 3) int64`` (0-based) of an OBJ file."""
    text = _read_text(path)
    coordinates: list[str] = []
    vertex_lines: list[int] = []
    triangles: list[tuple[int, int, int]] = []
    n_faces = n_polygons = 0
    pending: list[tuple[int, int, list[int]]] = []  # (line, face, corners) with forward refs

    lines = text.replace("\\\n", " ").splitlines()
    for number, line in enumerate(lines, start=1):
        if "#" in line:
            line = line.split("#", 1)[0]
        tokens = line.split()
        if not tokens:
            continue
        keyword = tokens[0]
        if keyword == "v":
            if len(tokens) < 4:
                raise _fail(path, f"line {number}: vertex {len(coordinates)} has "
                                  f"{len(tokens) - 1} values, expected 3 (x y z)")
            coordinates.append(" ".join(tokens[1:4]))
            vertex_lines.append(number)
        elif keyword == "f":
            face = n_faces
            n_faces += 1
            if len(tokens) < 4:
                raise _fail(path, f"line {number}: face {face} has {len(tokens) - 1} corners "
                                  f"(at least 3 needed)")
            defined = len(coordinates)
            corners = []
            for token in tokens[1:]:
                head = token.split("/", 1)[0]
                try:
                    index = int(head)
                except ValueError:
                    raise _fail(path, f"line {number}: face {face} has non-integer vertex "
                                      f"index {token[:20]!r}") from None
                if index == 0:
                    raise _fail(path, f"line {number}: face {face} has vertex index 0 (OBJ "
                                      f"indices start at 1; negative ones count back)")
                if index < 0:
                    if -index > defined:
                        raise _fail(path, f"line {number}: face {face} has relative index "
                                          f"{index} but only {defined} vertices are defined "
                                          f"before it")
                    index = defined + index
                else:
                    index -= 1
                corners.append(index)
            if max(corners) >= defined:
                pending.append((number, face, corners))
            if len(corners) > 3:
                n_polygons += 1
            triangles.extend(_fan(corners))

    n_vertices = len(coordinates)
    for number, face, corners in pending:
        if max(corners) >= n_vertices:
            raise _fail(path, f"line {number}: face {face} refers to vertex {max(corners) + 1} "
                              f"but the file defines only {n_vertices} vertices (1-based)")
    if n_polygons:
        _polygon_message(path, n_polygons, n_faces, triangulate)
    vertices = _parse_coordinates(path, coordinates, vertex_lines)
    return vertices, _face_array(path, triangles)


def _parse_coordinates(path: Path, coordinates: list[str], numbers: list[int]) -> np.ndarray:
    if not coordinates:
        return np.zeros((0, 3), dtype=np.float64)
    try:
        return np.loadtxt(coordinates, dtype=np.float64, ndmin=2).reshape(-1, 3)
    except ValueError:
        for row, (text, number) in enumerate(zip(coordinates, numbers, strict=True)):
            for token in text.split():
                try:
                    float(token)
                except ValueError:
                    raise _fail(path, f"line {number}: vertex {row} has non-numeric value "
                                      f"{token[:20]!r}") from None
        raise _fail(path, "vertex coordinates could not be parsed") from None
