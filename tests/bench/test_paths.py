"""Paths from data files and run files stay inside their root (issue 13, probe 6)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from shapebench.core.paths import confined_path
from shapebench.datasets.base import DatasetError
from shapebench.datasets.registry import load_dataset
from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.geometry.io import write_mesh
from shapebench.geometry.primitives import icosphere
from shapebench.run.worker import load_fitted_model

SECRET = "root:x:0:0:secret-first-line\n"


def folder_dataset(root: Path) -> None:
    for name in ("a", "b"):
        write_mesh(root / f"{name}.off", icosphere(0))


@pytest.mark.parametrize("pairs_file", ["ABS", "../outside.txt", "sub/../../outside.txt",
                                        "link.txt"])
def test_pairs_file_outside_the_dataset_root_is_refused(tmp_path, pairs_file):
    root = tmp_path / "data"
    root.mkdir()
    folder_dataset(root)
    outside = tmp_path / "outside.txt"
    outside.write_text(SECRET)
    (root / "link.txt").symlink_to(outside)
    name = str(outside) if pairs_file == "ABS" else pairs_file
    (root / "dataset.toml").write_text(f"pairs_file = {json.dumps(name)}\n")
    with pytest.raises(DatasetError, match=r"pairs_file") as info:
        load_dataset("folder", root=root, ground_truth="identity", progress=False)
    assert "secret" not in str(info.value)


def test_pair_list_errors_never_echo_the_file(tmp_path):
    root = tmp_path / "data"
    root.mkdir()
    folder_dataset(root)
    (root / "pairs.txt").write_text(SECRET)
    (root / "dataset.toml").write_text('pairs_file = "pairs.txt"\n')
    with pytest.raises(DatasetError, match=r"pairs\.txt, line 1: expected two shape names, "
                                           r"got 1 fields") as info:
        load_dataset("folder", root=root, ground_truth="identity", progress=False)
    assert "secret" not in str(info.value)
    (root / "pairs.txt").write_text("a root:x:0:0:secret\n")
    with pytest.raises(DatasetError, match=r"pair 1 names shape a name, which") as info:
        load_dataset("folder", root=root, ground_truth="identity", progress=False)
    assert "secret" not in str(info.value)
    (root / "pairs.txt").write_text("a b\n")  # inside the root: accepted
    dataset = load_dataset("folder", root=root, ground_truth="identity", progress=False)
    assert dataset.test_pairs == (("a", "b"),)


def test_confined_path_rules(tmp_path):
    assert confined_path(tmp_path, "x/y.txt", "w") == tmp_path / "x" / "y.txt"
    for bad in ("/etc/passwd", "~/x", "..", "a/../../b", ""):
        with pytest.raises(ValueError, match="^w "):
            confined_path(tmp_path, bad, "w")


class Learned(Descriptor):
    info = DescriptorInfo(name="learned_probe", learned=True)

    def __init__(self, scale: float = 1.0):
        self.scale = scale

    def fit(self, shapes, correspondences=None):
        self.w_ = np.full(3, self.scale)
        return self

    def save(self, path):
        path = Path(path).with_suffix(".npy")
        np.save(path, self.w_)
        return path

    def load(self, path):
        self.w_ = np.load(path, allow_pickle=False)
        return self

    def weights_hash(self):
        return str(self.w_.tobytes().hex())

    def _compute(self, shape):
        return np.ones((shape.n_vertices, 1)) * self.w_[0]


def test_model_file_confined_to_its_folder_and_checked_against_its_hash(tmp_path):
    folder = tmp_path / "run" / "models" / "fit0"
    folder.mkdir(parents=True)
    model = Learned(2.0).fit([])
    saved = model.save(folder / "model")
    info = {"model_file": saved.name, "weights_hash": model.weights_hash()}
    assert load_fitted_model(Learned, {}, folder, info).weights_hash() == model.weights_hash()

    elsewhere = tmp_path / "elsewhere.npy"
    np.save(elsewhere, np.zeros(3))
    for name in (str(elsewhere), "../../../elsewhere.npy"):
        with pytest.raises(ValueError, match=r"fit\.json: model_file must"):
            load_fitted_model(Learned, {}, folder, {**info, "model_file": name})
    os.symlink(elsewhere, folder / "link.npy")
    with pytest.raises(ValueError, match=r"fit\.json: model_file leads outside"):
        load_fitted_model(Learned, {}, folder, {**info, "model_file": "link.npy"})
    np.save(folder / saved.name, np.full(3, 9.0))  # swapped weights, same name
    with pytest.raises(ValueError, match=r"weights hash .* differs from the .* recorded"):
        load_fitted_model(Learned, {}, folder, info)


def test_split_typo_is_an_error_with_published_pairs(tmp_path):
    """Probe 4: a typo in split was ignored when pairs = "published"."""
    folder_dataset(tmp_path)
    (tmp_path / "test_pairs.txt").write_text("a b\n")
    dataset = load_dataset("folder", root=tmp_path, ground_truth="identity", progress=False)
    assert dataset.pairs(split="test", mode="published") == [("a", "b")]
    with pytest.raises(KeyError, match=r"no split 'tset'; available: .*'test'"):
        dataset.pairs(split="tset", mode="published")
