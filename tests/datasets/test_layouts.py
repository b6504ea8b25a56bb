"""Datasets as their publishers lay them out, loaded by options alone (issue 16).

Every layout here is written by the test itself, from an icosphere "template" whose
shapes are posed and vertex-shuffled copies: the ``.vts`` rows written from the
permutations make a ground-truth pair ``(i, j)`` between A and B correct exactly when
``perm_A[i] == perm_B[j]``. No real data is read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from shapebench.datasets import load_dataset, register_dataset
from shapebench.datasets.registry import _REGISTRY
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape


def posed(template: Shape, i: int) -> Shape:
    v = template.vertices
    stretch = np.array([1.0 + 0.05 * i, 1.0, 1.0 - 0.03 * i])
    return template.with_vertices(v * stretch + 0.02 * i * np.sin(3.0 * v[:, [1, 2, 0]]))


def write_lines(path: Path, values) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{v}\n" for v in values))


def write_shuffled(mesh_path: Path, vts_path: Path | None, template: Shape, i: int,
                   rng: np.random.Generator, base: int = 1, rows: np.ndarray | None = None
                   ) -> np.ndarray:
    """Write a posed, vertex-shuffled template and (optionally) its ``.vts``.

    ``rows``: the template vertices the ``.vts`` rows stand for (default: all, in order).
    Returns ``perm`` (vertex ``j`` of the written mesh is template vertex ``perm[j]``).
    """
    perm = rng.permutation(template.n_vertices)
    mesh_path.parent.mkdir(parents=True, exist_ok=True)
    write_mesh(mesh_path, posed(template, i).permuted(perm))
    if vts_path is not None:
        inv = np.empty_like(perm)
        inv[perm] = np.arange(perm.size)
        rows = np.arange(template.n_vertices) if rows is None else rows
        write_lines(vts_path, inv[rows] + base)
    return perm


def assert_ground_truth(dataset, perms: dict[str, np.ndarray], a: str, b: str) -> None:
    gt = dataset.ground_truth(a, b)
    assert len(gt) > 0
    np.testing.assert_array_equal(perms[a][gt[:, 0]], perms[b][gt[:, 1]])


@pytest.fixture
def rng():
    return np.random.default_rng(16)


# -- reproduction 6: the documented ``name`` option ---------------------------------------
def test_folder_name_option_passes_through(tmp_path, rng):
    template = icosphere(1)
    for i in range(3):
        write_shuffled(tmp_path / f"scan{i}.off", tmp_path / f"scan{i}.vts", template, i, rng)
    dataset = load_dataset("folder", root=tmp_path, name="my_scans")
    assert dataset.name == "my_scans" and len(dataset) == 3
    try:
        register_dataset("issue16_scans", "folder", root=str(tmp_path), name="bound_name")
        assert load_dataset("issue16_scans").name == "bound_name"
    finally:
        _REGISTRY.pop("issue16_scans", None)
