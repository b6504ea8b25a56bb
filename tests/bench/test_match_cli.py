"""``shapebench match`` scores through the runner's pipeline and checks the index base (issues 26, 27)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from shapebench.cli import main
from shapebench.geometry.cache import computed_log
from shapebench.geometry.io import write_mesh
from shapebench.geometry.shape import Shape
from shapebench.kinds.testing import bumpy_ellipsoid


@pytest.fixture
def pair_files(tmp_path):
    """Two meshes (B is A with its vertices permuted) and 1-based ground truth in ``gt/``:
    the template is every third vertex of A, shuffled, so neither file needs index n."""
    a = bumpy_ellipsoid(3)
    rng = np.random.default_rng(1)
    perm = rng.permutation(a.n_vertices)  # B's vertex j is A's vertex perm[j]
    inverse = np.argsort(perm)
    b = Shape(a.vertices[perm], inverse[a.faces], name="b")
    every_third = np.arange(0, a.n_vertices, 3)
    last = a.n_vertices - 1  # 1-based index n in either file would confirm the base
    template = rng.permutation(every_third[(every_third != last) & (inverse[every_third] != last)])
    gt = tmp_path / "gt"
    gt.mkdir()
    files = {"a": tmp_path / "a.off", "b": tmp_path / "b.off",
             "gt_a": gt / "a.vts", "gt_b": gt / "b.vts"}
    write_mesh(files["a"], a)
    write_mesh(files["b"], b)
    for key, rows in (("gt_a", template), ("gt_b", inverse[template])):
        files[key].write_text("".join(f"{i + 1}\n" for i in rows))  # 1-based
    return files


def _args(files, *extra):
    return ["match", str(files["a"]), str(files["b"]), "--descriptor", "hks", "--matcher", "nn",
            "--out", str(files["a"].parent / "map.npy"), "--gt-a", str(files["gt_a"]),
            "--gt-b", str(files["gt_b"]), "--max-queries", "40", *extra]


def _siblings(files, n: int, with_zero: bool = False) -> None:
    rng = np.random.default_rng(2)
    for i in range(n):
        values = rng.integers(1, 600, 50)
        if with_zero and i == n - 1:
            values[7] = 0
        (files["gt_a"].parent / f"other{i:02d}.vts").write_text("".join(f"{v}\n" for v in values))


def test_wrong_index_base_is_an_error_with_the_dataset_beside(pair_files, capsys):
    """The issue's probe: --index-base 0 on 1-based files was a silently shifted map
    (mean error 0.0085 -> 0.0632, exit 0). With the dataset's other files beside them
    (none uses index 0) it is refused, naming the folder and the fix."""
    _siblings(pair_files, 20)
    assert main(_args(pair_files, "--index-base", "0")) == 2
    err = capsys.readouterr().err
    assert "index_base=0 is not confirmed" in err and "--index-base 1" in err
    assert str(pair_files["gt_a"].parent) in err
    assert not (pair_files["a"].parent / "map.npy").exists()  # refused before any work


def test_a_zero_beside_the_files_refutes_a_1_based_reading(pair_files, capsys):
    _siblings(pair_files, 3, with_zero=True)
    assert main(_args(pair_files, "--index-base", "1")) == 2
    err = capsys.readouterr().err
    assert "other02.vts" in err and "--index-base 0" in err


def test_right_base_scores_the_map_and_reuses_the_geodesics(pair_files, capsys):
    _siblings(pair_files, 20)
    log = computed_log()
    start = len(log)
    assert main(_args(pair_files)) == 0
    out = capsys.readouterr().out
    assert "scored at 40" in out
    # nearest neighbours of an intrinsic descriptor on a permuted copy: the exact map
    assert "mean error / sqrt_area         0.0000" in out
    kinds = [entry["kind"] for entry in log[start:]]
    assert "geodesic_rows" in kinds and "point_map" in kinds
    middle = len(log)
    assert main(_args(pair_files)) == 0
    assert capsys.readouterr().out.splitlines()[1:] == out.splitlines()[1:]
    assert [entry["kind"] for entry in log[middle:]] == []  # all from the cache
    assert main(_args(pair_files, "--no-map-cache")) == 0
    capsys.readouterr()
    assert [entry["kind"] for entry in log[middle:]] == []  # recomputed, not cached anew
    point_map = np.load(pair_files["a"].parent / "map.npy")
    assert point_map.shape == (642,) and point_map.dtype == np.int64


def test_two_files_alone_are_unconfirmed_with_a_warning(pair_files, capsys, caplog):
    with caplog.at_level(logging.WARNING, logger="shapebench.datasets.vts"):
        assert main(_args(pair_files)) == 0
    assert "index_base=1 is not confirmed" in caplog.text
