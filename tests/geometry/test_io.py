"""Mesh reading and writing: exact vertex order, polygons, .vert/.tri, and bad files."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pytest

from shapebench.geometry.io import MeshFormatError, read_mesh, read_vert_tri, write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape
from shapebench.geometry.validate import MeshValidationError


def scrambled_mesh(rng: np.random.Generator) -> Shape:
    """An icosphere in random vertex order, plus a duplicate and an unreferenced vertex.

    The duplicate (a copy of a used vertex, itself used by a face) and the unreferenced
    vertex are exactly what a cleaning loader would merge or drop.
    """
    sphere = icosphere(1)
    shape = sphere.permuted(rng.permutation(sphere.n_vertices))
    v = shape.vertices
    f = shape.faces.copy()
    n = v.shape[0]
    duplicate = v[f[0, 0]]
    lonely = np.array([7.0, -3.0, 0.123456789012345678])
    vertices = np.vstack([v[:5], duplicate, v[5:], lonely])  # duplicate at index 5
    faces = np.where(f >= 5, f + 1, f)
    faces[0, 0] = 5  # the first face now uses the duplicate instead of the original
    assert vertices.shape[0] == n + 2
    return Shape(vertices, faces, name="scrambled")


@pytest.mark.parametrize("suffix", [".off", ".ply", ".obj"])
def test_round_trip_keeps_vertex_order_duplicates_and_unreferenced(tmp_path, rng, suffix):
    shape = scrambled_mesh(rng)
    path = tmp_path / f"mesh{suffix}"
    write_mesh(path, shape)
    back = read_mesh(path, validate=False)
    np.testing.assert_array_equal(back.vertices, shape.vertices)  # bit-exact, same order
    np.testing.assert_array_equal(back.faces, shape.faces)
    assert back.hash == shape.hash
    assert back.name == "mesh"
    assert back.source == str(path)


@pytest.mark.parametrize("suffix", [".off", ".ply", ".obj"])
def test_read_mesh_validates_by_default(tmp_path, rng, suffix):
    """The scrambled mesh has an unreferenced vertex: an error under strict validation."""
    path = tmp_path / f"mesh{suffix}"
    write_mesh(path, scrambled_mesh(rng))
    with pytest.raises(MeshValidationError, match=r"mesh\..*: 1 unreferenced vertices"):
        read_mesh(path)


def test_off_backends_agree(tmp_path, rng):
    shape = scrambled_mesh(rng)
    path = tmp_path / "m.off"
    write_mesh(path, shape)
    fast = read_mesh(path, validate=False, backend="numpy")
    slow = read_mesh(path, validate=False, backend="pymeshlab")
    np.testing.assert_array_equal(fast.vertices, slow.vertices)
    np.testing.assert_array_equal(fast.faces, slow.faces)


def test_binary_ply_via_pymeshlab(tmp_path, rng):
    """A binary PLY (written by pymeshlab itself) reads back in the same vertex order."""
    import pymeshlab

    shape = scrambled_mesh(rng)
    used = Shape(shape.vertices[:-1], shape.faces)  # drop the lonely vertex (last)
    meshes = pymeshlab.MeshSet()
    meshes.add_mesh(pymeshlab.Mesh(used.vertices, used.faces.astype(np.int32)))
    path = tmp_path / "bin.ply"
    meshes.save_current_mesh(str(path), binary=True, save_vertex_normal=False)
    assert b"binary_little_endian" in path.read_bytes()[:200]
    back = read_mesh(path)
    np.testing.assert_array_equal(back.vertices, used.vertices)
    np.testing.assert_array_equal(back.faces, used.faces)


def test_obj_with_texture_and_normal_indices(tmp_path):
    path = tmp_path / "tex.obj"
    path.write_text(
        "# comment\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 0\n"
        "vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nvt 0.5 0.5\nvn 0 0 1\n"
        "f 1/1/1 2/2/1 3/3/1\nf 2/5/1 4/4/1 3/3/1\nf 5/1 2/2 3/3\n"
    )
    shape = read_mesh(path, validate=False)
    np.testing.assert_array_equal(shape.vertices[4], [0, 0, 0])
    assert shape.n_vertices == 5
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2], [1, 3, 2], [4, 1, 2]])


def test_off_variants(tmp_path):
    """Counts on the keyword line, comments, blank lines, COFF colours on both blocks."""
    path = tmp_path / "c.off"
    path.write_text(
        "COFF 4 2 0\n# a comment\n\n"
        "0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n1 1 0 9 9 9 255\n"
        "3 0 1 2 10 20 30\n3 1 3 2 # trailing comment\n"
    )
    shape = read_mesh(path)
    np.testing.assert_array_equal(shape.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2], [1, 3, 2]])


# -- .vert / .tri ---------------------------------------------------------------------


def write_vert_tri(stem: Path, vertices: np.ndarray, faces_one_based: np.ndarray) -> None:
    np.savetxt(stem.with_suffix(".vert"), vertices, fmt="%.17g")
    np.savetxt(stem.with_suffix(".tri"), faces_one_based, fmt="%d")


def test_vert_tri(tmp_path, rng):
    shape = icosphere(1).permuted(rng.permutation(42))
    stem = tmp_path / "wolf7"
    write_vert_tri(stem, shape.vertices, shape.faces + 1)
    for loaded in (read_mesh(stem.with_suffix(".vert")), read_mesh(stem.with_suffix(".tri")),
                   read_vert_tri(stem.with_suffix(".vert"), stem.with_suffix(".tri"))):
        assert loaded.hash == shape.hash
        assert loaded.name == "wolf7"
        assert loaded.source == str(stem.with_suffix(".vert"))


def test_vert_tri_errors(tmp_path):
    stem = tmp_path / "t"
    v = np.eye(3)
    write_vert_tri(stem, v, np.array([[0, 1, 2]]))
    with pytest.raises(MeshFormatError, match=r"t\.tri: .*index 0.*1-based"):
        read_mesh(stem.with_suffix(".vert"))
    write_vert_tri(stem, v, np.array([[1, 2, 4]]))
    with pytest.raises(MeshFormatError, match=r"t\.tri: face 0 \[1, 2, 4\] refers to a vertex"):
        read_mesh(stem.with_suffix(".vert"))
    stem.with_suffix(".tri").unlink()
    with pytest.raises(MeshFormatError, match=r"t\.tri: file not found"):
        read_mesh(stem.with_suffix(".vert"))
    stem.with_suffix(".tri").write_text("1 2 3\n")
    stem.with_suffix(".vert").write_text("0 0 0\n1 0 0\n0 1\n")
    with pytest.raises(MeshFormatError, match=r"t\.vert: line 3: vertex 2 has 2 values"):
        read_mesh(stem.with_suffix(".vert"))
    stem.with_suffix(".vert").write_text("0 0 0\n1 0 zero\n0 1 0\n")
    with pytest.raises(MeshFormatError, match=r"t\.vert: line 2: .*non-numeric value 'zero'"):
        read_mesh(stem.with_suffix(".vert"))


# -- polygons ---------------------------------------------------------------------------

QUAD_AND_PENTAGON = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [3.5, 1, 0],
     [2.5, 2, 0], [1.8, 1, 0]], dtype=np.float64)


def test_off_polygons_fan_triangulated(tmp_path, caplog):
    path = tmp_path / "poly.off"
    path.write_text("OFF\n9 3 0\n" + "\n".join(" ".join(map(str, p)) for p in QUAD_AND_PENTAGON)
                    + "\n4 0 1 2 3\n5 4 5 6 7 8\n3 1 4 8\n")
    with caplog.at_level(logging.WARNING, logger="shapebench.geometry.io"):
        shape = read_mesh(path, validate=False)
    np.testing.assert_array_equal(
        shape.faces, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8], [1, 4, 8]])
    assert any("poly.off" in r.getMessage() and "2 of 3 faces are polygons" in r.getMessage()
               and "fan-triangulated" in r.getMessage() for r in caplog.records)
    with pytest.raises(MeshFormatError, match=r"poly\.off: 2 of 3 faces are polygons"):
        read_mesh(path, triangulate=False)


def polygon_file(path: Path) -> None:
    v = QUAD_AND_PENTAGON
    if path.suffix == ".obj":
        text = "".join(f"v {x} {y} {z}\n" for x, y, z in v)
        text += "f 1 2 3 4\nf 5 6 7 8 9\nf 2 5 9\n"
    else:
        text = ("ply\nformat ascii 1.0\nelement vertex 9\nproperty double x\nproperty double y\n"
                "property double z\nelement face 3\nproperty list uchar int vertex_indices\n"
                "end_header\n")
        text += "".join(f"{x} {y} {z}\n" for x, y, z in v)
        text += "4 0 1 2 3\n5 4 5 6 7 8\n3 1 4 8\n"
    path.write_text(text)


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_pymeshlab_polygons_fan_triangulated(tmp_path, caplog, suffix):
    path = tmp_path / f"poly{suffix}"
    polygon_file(path)
    with caplog.at_level(logging.WARNING, logger="shapebench.geometry.io"):
        shape = read_mesh(path)
    assert any(f"poly{suffix}" in r.getMessage() and "fan-triangulated" in r.getMessage()
               for r in caplog.records)
    np.testing.assert_array_equal(shape.vertices, QUAD_AND_PENTAGON)
    assert shape.n_faces == 2 + 3 + 1
    # each polygon becomes a fan: triangles of its own vertices sharing one apex,
    # covering its area exactly (both polygons are convex and planar)
    for rows, corners, area in ((slice(0, 2), {0, 1, 2, 3}, 1.0),
                                (slice(2, 5), {4, 5, 6, 7, 8}, None)):
        tris = shape.faces[rows]
        assert set(tris.ravel().tolist()) == corners
        assert len(set.intersection(*(set(t) for t in tris.tolist()))) >= 1
        if area is not None:
            assert shape.face_areas()[rows].sum() == pytest.approx(area)
    np.testing.assert_array_equal(np.sort(shape.faces[5]), [1, 4, 8])
    with pytest.raises(MeshFormatError, match=rf"poly\{suffix}: 2 of 3 faces are polygons"):
        read_mesh(path, triangulate=False)


# -- bad files --------------------------------------------------------------------------

GOOD_OFF = "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("", r"file is empty"),
        ("   \n\n", r"file is empty"),
        ("# only a comment\n", r"file is empty \(only comments\)"),
        ("OFX\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", r"bad header: first line must be 'OFF'"),
        ("OFF\n", r"bad header: missing the 'n_vertices n_faces n_edges' line"),
        ("OFF\nthree 1 0\n0 0 0\n", r"bad header: expected 'n_vertices n_faces n_edges'"),
        ("OFF\n-3 1 0\n", r"bad header: negative counts"),
        ("OFF BINARY\n3 1 0\n", r"binary OFF is not supported"),
        ("OFF\n4 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
         r"wrong counts: header declares 4 vertices and 1 faces \(5 lines\) but the file has 4"),
        (GOOD_OFF + "3 0 2 1\n", r"wrong counts: header declares 3 vertices and 1 faces"),
        ("OFF\n3 1 0\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n",
         r"line 4: vertex 1 has non-numeric value 'zero'"),
        ("OFF\n3 1 0\n0 0 0\n1 0\n0 1 0\n3 0 1 2\n", r"line 4: vertex 1 has 2 values, expected 3"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2.5\n",
         r"line 6: face 0 has non-integer value '2.5'"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1\n", r"line 6: face 0 declares 3 vertices but "
                                                      r"lists 2"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", r"line 6: face 0 has 2 vertices"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n",
         r"face 0 \[0, 1, 3\] refers to a vertex outside 0..2"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 -1 2\n",
         r"face 0 \[0, -1, 2\] refers to a vertex outside 0..2"),
    ],
)
def test_bad_off_files(tmp_path, text, problem):
    path = tmp_path / "broken.off"
    path.write_text(text)
    with pytest.raises(MeshFormatError, match=r"broken\.off: " + problem):
        read_mesh(path, validate=False)


def test_good_off_parses(tmp_path):
    """The base text of the bad-file cases is itself fine."""
    path = tmp_path / "ok.off"
    path.write_text(GOOD_OFF)
    assert read_mesh(path).n_faces == 1


def test_non_ascii_off(tmp_path):
    path = tmp_path / "binary.off"
    path.write_bytes(b"OFF\n\xff\xfe\x00\x01")
    with pytest.raises(MeshFormatError, match=r"binary\.off: not an ASCII text file"):
        read_mesh(path)


def test_missing_and_unsupported_files(tmp_path):
    with pytest.raises(MeshFormatError, match=r"nothere\.ply: file not found"):
        read_mesh(tmp_path / "nothere.ply")
    with pytest.raises(MeshFormatError, match=r"nothere\.off: file not found"):
        read_mesh(tmp_path / "nothere.off")
    (tmp_path / "mesh.stl").write_text("solid x\n")
    with pytest.raises(MeshFormatError, match=r"mesh\.stl: unsupported mesh format '\.stl'"):
        read_mesh(tmp_path / "mesh.stl")
    with pytest.raises(MeshFormatError, match=r"out\.stl: cannot write format '\.stl'"):
        write_mesh(tmp_path / "out.stl", icosphere(0))
    with pytest.raises(ValueError, match="backend must be one of"):
        read_mesh(tmp_path / "mesh.stl", backend="trimesh")


def test_format_error_is_value_error():
    assert issubclass(MeshFormatError, ValueError)


@pytest.mark.parametrize(
    ("name", "text", "problem"),
    [
        ("empty.ply", "", r"file is empty"),
        ("empty.obj", "\n", r"file is empty"),
        ("head.ply", "plx\nformat ascii 1.0\n", r"bad header: a PLY file starts with 'ply'"),
        ("novert.ply", "ply\nformat ascii 1.0\nelement face 0\nend_header\n",
         r"bad header: no 'element vertex N' line"),
        ("index.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                      "property float y\nproperty float z\nelement face 1\n"
                      "property list uchar int vertex_indices\nend_header\n"
                      "0 0 0\n1 0 0\n0 1 0\n3 0 1 5\n",
         r"face 0 \[0, 1, 5\] refers to a vertex outside 0..2"),
        # pymeshlab used to drop this face silently
        ("index.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 7\n",
         r"line 5: face 1 refers to vertex 7 but the file defines only 3 vertices"),
        ("short.ply", "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n"
                      "property float y\nproperty float z\nelement face 1\n"
                      "property list uchar int vertex_indices\nend_header\n"
                      "0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
         r"wrong counts: the header declares 4 vertex, 1 face elements, which need at "
         r"least 5 lines after the header, but the file has 4"),
    ],
)
def test_bad_ply_obj_files(tmp_path, name, text, problem):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MeshFormatError, match=re.escape(name) + f": (?:{problem})"):
        read_mesh(path, validate=False)


def test_nan_coordinates_are_a_validation_error(tmp_path):
    path = tmp_path / "nan.off"
    path.write_text("OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n")
    with pytest.raises(MeshValidationError, match=r"nan\.off: non-finite"):
        read_mesh(path)
    assert np.isnan(read_mesh(path, validate=False).vertices[1, 0])
