"""Datasets of deformable shapes with ground-truth correspondence.

>>> from shapebench.datasets import load_dataset, list_datasets
>>> dataset = load_dataset("faust_r", root="../shared/data")     # doctest: +SKIP
>>> a, b = dataset.test_pairs[0]                                    # doctest: +SKIP
>>> pairs = dataset.ground_truth(a, b)            # (n, 2) vertex pairs  # doctest: +SKIP

Ground truth is expressed against a common template (:mod:`.base`); ``.vts`` files are
read by :mod:`.vts`; loaders are registered by name in :mod:`.registry`, and
:mod:`.preprocess` decimates and rescales (cached).
"""

from shapebench.datasets.base import (
    Dataset,
    DatasetError,
    MeshRecord,
    ground_truth_pairs,
    template_pairs,
)
from shapebench.datasets.registry import (
    dataset_names,
    list_datasets,
    load_dataset,
    register_dataset,
)

__all__ = ["Dataset", "DatasetError", "MeshRecord", "dataset_names", "ground_truth_pairs",
           "list_datasets", "load_dataset", "register_dataset", "template_pairs"]
