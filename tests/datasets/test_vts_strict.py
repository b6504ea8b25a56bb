"""Strict ``.vts`` parsing and the index-base evidence check (issue 13, probe 5)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from shapebench.datasets.base import DatasetError
from shapebench.datasets.loaders import vts_records
from shapebench.datasets.vts import BASE_EVIDENCE_FILES, read_vts
from shapebench.geometry.primitives import icosphere


@pytest.mark.parametrize(("text", "problem"), [
    ("1 2\n\n3\n", r"line 1: expected one integer, got 2 values"),
    ("1\n\n3\n", r"line 2: expected one integer, got a blank line"),
    ("1\n2\n3\n\n", r"line 4: expected one integer, got a blank line"),
    ("1\n99999999999999999999999\n", r"line 2: index of 23 digits does not fit in 64 bits"),
    ("1\n9223372036854775807\n", r"line 2: index of 19 digits does not fit in 64 bits"),
    ("1\n-99999999999999999999\n", r"line 2: index of 21 digits does not fit"),
])
def test_vts_strict_lines(tmp_path, text, problem):
    """These loaded silently (blank lines skipped, overflow clamped to int64 max)."""
    path = tmp_path / "bad.vts"
    path.write_text(text)
    with pytest.raises(DatasetError, match=r"bad\.vts, " + problem):
        read_vts(path, index_base=1)


def test_vts_good_file_with_and_without_final_newline(tmp_path):
    path = tmp_path / "ok.vts"
    for text in ("1\n2\n3\n", "1\n2\n3", "-1\n3\n"):
        path.write_text(text)
        values = [int(v) for v in text.split()]
        np.testing.assert_array_equal(read_vts(path, 1), [v - 1 if v > 0 else -1 for v in values])


def zero_based_files(tmp_path, count, rng):
    """Correct 0-based files of a 42-vertex shape that avoid index 0 (and thus 42)."""
    shapes, paths = [], []
    for i in range(count):
        shape = icosphere(1).permuted(rng.permutation(42))
        path = tmp_path / f"s{i}.vts"
        path.write_text("".join(f"{v}\n" for v in rng.integers(1, 41, size=20)))
        shapes.append(shape)
        paths.append(path)
    return shapes, paths


def test_wrong_index_base_is_refused_when_the_data_never_confirm_it(tmp_path, rng):
    """0-based files read as 1-based load shifted by one unless some file confirms base 1."""
    shapes, paths = zero_based_files(tmp_path, BASE_EVIDENCE_FILES, rng)
    groups, meta = ["g"] * len(shapes), [{}] * len(shapes)
    with pytest.raises(DatasetError, match=r"index_base=1 is not confirmed by the data: none "
                                           r"of its 16 \.vts files uses index n"):
        vts_records(shapes, paths, groups, meta, index_base=1)
    # the right base is accepted once one file shows it (a 0 is present)
    paths[3].write_text("0\n" + "".join(f"{v}\n" for v in range(1, 20)))
    records = vts_records(shapes, paths, groups, meta, index_base=0)
    assert len(records) == BASE_EVIDENCE_FILES


def test_unconfirmed_index_base_with_few_files_is_a_warning(tmp_path, rng, caplog):
    shapes, paths = zero_based_files(tmp_path, 3, rng)
    with caplog.at_level(logging.WARNING):
        vts_records(shapes, paths, ["g"] * 3, [{}] * 3, index_base=1)
    assert "index_base=1 is not confirmed by the data" in caplog.text
    caplog.clear()
    paths[0].write_text("42\n" + "".join(f"{v}\n" for v in range(1, 20)))  # uses n: base 1
    with caplog.at_level(logging.WARNING):
        vts_records(shapes, paths, ["g"] * 3, [{}] * 3, index_base=1)
    assert "not confirmed" not in caplog.text
