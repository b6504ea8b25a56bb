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

from shapebench.geometry.meshtext import _face_array, _fail, _fan, _polygon_message, _read_text


def read_obj(path: Path, triangulate: bool) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(n, 3) float64`` and triangles ``(m, 3) int64`` (0-based) of an OBJ file."""
    text = _read_text(path)
    coordinates: list[str] = []
    vertex_lines: list[int] = []
    faces: list[tuple[int, int, list[str]]] = []  # (line, vertices defined before, corners)
    for number, line in enumerate(text.replace("\\\n", " ").splitlines(), start=1):
        if "#" in line:
            line = line.split("#", 1)[0]
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] == "v":
            if len(tokens) < 4:
                raise _fail(path, f"line {number}: vertex {len(coordinates)} has "
                                  f"{len(tokens) - 1} values, expected 3 (x y z)")
            coordinates.append(" ".join(tokens[1:4]))
            vertex_lines.append(number)
        elif tokens[0] == "f":
            if len(tokens) < 4:
                raise _fail(path, f"line {number}: face {len(faces)} has {len(tokens) - 1} "
                                  f"corners (at least 3 needed)")
            faces.append((number, len(coordinates), tokens[1:]))
    n_vertices = len(coordinates)
    triangles = _fast_triangles(faces, n_vertices)
    if triangles is None:  # polygons, or a problem to locate and name
        triangles = _triangles_by_face(path, faces, n_vertices, triangulate)
    return _parse_coordinates(path, coordinates, vertex_lines), triangles


def _fast_triangles(faces: list[tuple[int, int, list[str]]], n_vertices: int
                    ) -> np.ndarray | None:
    """All faces triangles with valid indices: ``(m, 3) int64``, vectorised; else None."""
    if not faces or any(len(corners) != 3 for _, _, corners in faces):
        return None
    try:
        heads = np.array([t.partition("/")[0] for _, _, c in faces for t in c])
        index = heads.astype(np.int64).reshape(-1, 3)
    except (ValueError, OverflowError):
        return None
    defined = np.array([d for _, d, _ in faces], dtype=np.int64)[:, None]
    if (index == 0).any() or (index < -defined).any():
        return None
    index = np.where(index < 0, defined + index, index - 1)
    if (index >= n_vertices).any():
        return None
    return index


def _triangles_by_face(path: Path, faces: list[tuple[int, int, list[str]]], n_vertices: int,
                       triangulate: bool) -> np.ndarray:
    """Face by face: polygons are fanned, and the first bad index is named precisely."""
    triangles: list[tuple[int, int, int]] = []
    n_polygons = 0
    for face, (number, defined, tokens) in enumerate(faces):
        corners = []
        for token in tokens:
            try:
                index = int(token.partition("/")[0])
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
            elif index > n_vertices:
                raise _fail(path, f"line {number}: face {face} refers to vertex {index} "
                                  f"but the file defines only {n_vertices} vertices (1-based)")
            else:
                index -= 1
            corners.append(index)
        n_polygons += len(corners) > 3
        triangles.extend(_fan(corners))
    if n_polygons:
        _polygon_message(path, n_polygons, len(faces), triangulate)
    return _face_array(path, triangles)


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
