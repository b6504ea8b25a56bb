"""Hostile mesh files: no file can crash or exhaust the process; every refusal is named.

Issue 13, probes 2, 3 and 9 (mesh part). Readers that could crash run in a subprocess, so a
segfault (as pymeshlab's OBJ loader once did on ``f 1 2 10000``) fails the test instead of
killing pytest.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from shapebench.geometry.io import MeshFormatError, read_mesh
from shapebench.geometry.validate import MeshValidationError, validate_mesh

WORKER = Path(__file__).with_name("fuzz_readers_worker.py")
MEMORY_LIMIT = 2 << 30  # address space of the child; peak resident memory must stay < 1 GB


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def read_in_subprocess(path: Path, timeout: float = 60) -> dict:
    """Read ``path`` in a fresh, memory-capped interpreter; its outcome as a dict."""
    code = textwrap.dedent("""
        import json, sys
        sys.path.insert(0, sys.argv[2])
        from fuzz_readers_worker import peak_rss_kib
        from shapebench.geometry.io import MeshFormatError, read_mesh
        try:
            shape = read_mesh(sys.argv[1], validate=False)
            out = {"ok": True, "faces": shape.faces.tolist()}
        except MeshFormatError as exc:
            out = {"ok": False, "error": "MeshFormatError", "message": str(exc)}
        except BaseException as exc:
            out = {"ok": False, "error": type(exc).__name__, "message": str(exc)}
        out["peak_mib"] = peak_rss_kib() / 1024  # of this process image (VmHWM)
        print(json.dumps(out))
    """)
    done = subprocess.run([sys.executable, "-c", code, str(path), str(WORKER.parent)],
                          capture_output=True,
                          text=True, timeout=timeout, preexec_fn=_limit_memory,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, f"reader died (rc {done.returncode}): {done.stderr[-500:]}"
    return json.loads(done.stdout.splitlines()[-1])


TRIANGLE = "v 0 0 0\nv 0 1 0\nv 1 0 0\n"


@pytest.mark.parametrize(("face", "problem"), [
    ("f 1 2 10000", "line 4: face 0 refers to vertex 10000 but the file defines only 3"),
    ("f 1 2 -1000000", "line 4: face 0 has relative index -1000000 but only 3 vertices"),
    ("f 1 2 -5", "line 4: face 0 has relative index -5 but only 3 vertices"),
    ("f 1 2 0", "line 4: face 0 has vertex index 0"),
    ("f 1 2 x", "line 4: face 0 has non-integer vertex index 'x'"),
    ("f 1 2", "line 4: face 0 has 2 corners"),
])
def test_obj_bad_indices_refused_before_any_native_call(tmp_path, face, problem):
    """Probe 2: these once segfaulted (rc 139) or were silently wrapped to [0, 1, 2]."""
    path = tmp_path / "seg.obj"
    path.write_text(TRIANGLE + face + "\n")
    out = read_in_subprocess(path)
    assert out["error"] == "MeshFormatError", out
    assert "seg.obj" in out["message"] and problem in out["message"]


def test_obj_relative_indices_follow_the_spec(tmp_path):
    """-1 is the last vertex defined before the face, not the last of the file."""
    path = tmp_path / "rel.obj"
    path.write_text(TRIANGLE + "f -3 -2 -1\nv 5 5 5\nf -1 -2 -3\nf 1/1 3//2 4/1/1\n")
    faces = read_mesh(path, validate=False).faces
    np.testing.assert_array_equal(faces, [[0, 1, 2], [3, 2, 1], [0, 2, 3]])


def ply_header(n_vertices: int, n_faces: int, fmt: str = "ascii") -> bytes:
    return (f"ply\nformat {fmt} 1.0\nelement vertex {n_vertices}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {n_faces}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()


@pytest.mark.parametrize("n_vertices", [100_000_000, 1_000_000_000])
@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_header_bomb_refused_before_allocating(tmp_path, n_vertices, fmt):
    """Probe 3: a small file declaring 10^8 / 10^9 vertices once took 7.9 GB (or bad_alloc)."""
    path = tmp_path / "bomb.ply"
    path.write_bytes(ply_header(n_vertices, 1, fmt) + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    assert path.stat().st_size < 300
    out = read_in_subprocess(path, timeout=30)
    assert out["error"] == "MeshFormatError", out
    assert f"declares {n_vertices} vertex, 1 face elements" in out["message"]
    assert out["peak_mib"] < 300


def test_binary_ply_list_bomb(tmp_path):
    """A face list whose count exceeds the bytes left is refused, naming the element."""
    faces = np.zeros(2, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, [[0, 1, 2], [0, 2, 1]]
    raw = bytearray(faces.tobytes())
    raw[13] = 255  # the second face claims 255 indices
    path = tmp_path / "list.ply"
    path.write_bytes(ply_header(3, 2, "binary_little_endian")
                     + np.eye(3, dtype="<f4").tobytes() + bytes(raw))
    with pytest.raises(MeshFormatError, match=r"list\.ply: element face 1: list "
                                              r"'vertex_indices' declares 255 values"):
        read_mesh(path, validate=False)


def test_fuzzed_files_never_crash_or_exhaust(tmp_path):
    """A seeded mutator over OFF, ASCII/binary PLY and OBJ: 3,750 files read in a subprocess.

    The process must not die by a signal, must stay under 1 GB resident, and every failure
    must be a MeshFormatError (about 88% of the mutants are refused, the rest read).
    """
    done = subprocess.run(
        [sys.executable, str(WORKER), "13", "750", str(tmp_path)], capture_output=True,
        text=True, timeout=120, preexec_fn=_limit_memory,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode >= 0, f"fuzz worker killed by signal {-done.returncode}"
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout.splitlines()[-1])
    assert summary["failures"] == []
    assert summary["read"] + summary["refused"] == 5 * 750
    assert summary["refused"] > 1000 and summary["read"] > 100  # the mutator does both
    assert summary["peak_rss_mib"] < 1024


# -- probe 9: mesh messages ------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_nan_in_ply_obj_is_named_as_nan(tmp_path, suffix):
    """Probe 9: NaN was reported as 'wrong counts ... renumbered mesh'."""
    path = tmp_path / f"nan{suffix}"
    if suffix == ".obj":
        path.write_text("v 0 0 0\nv nan 1 0\nv 1 0 0\nf 1 2 3\n")
    else:
        path.write_bytes(ply_header(3, 1) + b"0 0 0\nnan 1 0\n1 0 0\n3 0 1 2\n")
    with pytest.raises(MeshValidationError, match=r"non-finite \(NaN or inf\) coordinates at 1 "
                                                  r"vertices, the first is vertex 1"):
        read_mesh(path)


@pytest.mark.parametrize("suffix", [".off", ".ply", ".obj"])
def test_repeated_vertex_face_same_policy_every_format(tmp_path, suffix):
    """Probe 9: OFF accepted [0, 1, 1], PLY/OBJ refused it; now all keep it as degenerate."""
    path = tmp_path / f"rep{suffix}"
    if suffix == ".obj":
        path.write_text("v 0 0 0\nv 0 1 0\nv 1 0 0\nv 1 1 0\nf 1 2 3\nf 2 4 4\n")
    elif suffix == ".ply":
        path.write_bytes(ply_header(4, 2) + b"0 0 0\n0 1 0\n1 0 0\n1 1 0\n3 0 1 2\n3 1 3 3\n")
    else:
        path.write_text("OFF\n4 2 0\n0 0 0\n0 1 0\n1 0 0\n1 1 0\n3 0 1 2\n3 1 3 3\n")
    shape = read_mesh(path, validate=False)
    np.testing.assert_array_equal(shape.faces, [[0, 1, 2], [1, 3, 3]])
    report = validate_mesh(shape)
    assert report.n_degenerate_faces == 1
    assert any("1 degenerate" in w for w in report.warnings)


def test_bowtie_vertex_is_reported():
    """Probe 9: a non-manifold (bowtie) vertex was not reported."""
    from shapebench.geometry.primitives import icosphere
    from shapebench.geometry.shape import Shape

    bowtie = Shape(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0.0]]),
                   np.array([[0, 1, 2], [0, 3, 4]]), name="bowtie")
    report = validate_mesh(bowtie)
    assert report.n_nonmanifold_vertices == 1
    assert "bowtie: 1 non-manifold vertices" in report.warnings[0]
    # a closed manifold, and an open fan (a boundary vertex), have none
    assert validate_mesh(icosphere(2)).n_nonmanifold_vertices == 0
    fan = Shape(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0.0]]),
                np.array([[0, 1, 2], [0, 2, 3]]))
    assert validate_mesh(fan).n_nonmanifold_vertices == 0


@pytest.mark.parametrize(("name", "text"), [
    ("x.off", "root:x:0:0:secret-token-that-is-long\n"),
    ("x.off", "OFF\n3 1 0\n0 0 0\n1 0 secret-token-that-is-long\n0 1 0\n3 0 1 2\n"),
    ("x.obj", "v 0 0 0\nv 0 1 0\nv 1 0 0\nf 1 2 secret-token-that-is-long\n"),
    ("x.ply", "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
              "property float z\nend_header\n0 0 secret-token-that-is-long\n"),
])
def test_mesh_errors_quote_at_most_a_short_token(tmp_path, name, text):
    """Error messages name the line and the rule, never a whole line of the file."""
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MeshFormatError) as info:
        read_mesh(path, validate=False)
    assert "that-is-long" not in str(info.value)


def test_folder_dataset_with_a_hostile_obj_fails_cleanly(tmp_path):
    """Probe 2: a folder dataset holding seg.obj killed `shapebench run` (rc 139)."""
    from shapebench.geometry.io import write_mesh
    from shapebench.geometry.primitives import icosphere

    write_mesh(tmp_path / "good.obj", icosphere(0))
    (tmp_path / "seg.obj").write_text(TRIANGLE + "f 1 2 10000\n")
    code = textwrap.dedent("""
        import sys
        from shapebench.datasets.registry import load_dataset
        try:
            load_dataset("folder", root=sys.argv[1], ground_truth="identity", progress=False,
                         cache=False)
        except ValueError as exc:
            print(type(exc).__name__, exc)
    """)
    done = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                          text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, f"died (rc {done.returncode}): {done.stderr[-500:]}"
    assert "seg.obj: line 4: face 0 refers to vertex 10000" in done.stdout
