"""The meshes and pose pairs the conformance suites run on (:mod:`shapebench.kinds.testing` for
descriptors, :mod:`shapebench.kinds.conformance` for the other kinds), public for plugin tests.

- :func:`bumpy_ellipsoid`: a closed, asymmetric surface (no symmetries, so spectral sign
  and eigenspace choices are well defined);
- :func:`random_rigid_motion`: a seeded rotation and translation;
- :func:`default_test_data`: the synthetic dataset's first near-isometric test pair (one
  subject, two poses) and the train split of its class, plus the ellipsoid.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape

__all__ = ["CheckData", "PosePair", "bumpy_ellipsoid", "default_test_data", "random_rigid_motion"]


def bumpy_ellipsoid(subdivisions: int = 3, seed: int = 0) -> Shape:
    """A closed, asymmetric test surface: an ellipsoid with a few smooth random bumps.

    ``subdivisions`` 3 gives 642 vertices, 4 gives 2,562.
    """
    sphere = icosphere(subdivisions)
    u = sphere.vertices  # unit directions
    rng = np.random.default_rng(seed)
    centers = rng.standard_normal((6, 3))
    centers /= np.linalg.norm(centers, axis=1, keepdims=True)
    heights = rng.uniform(0.15, 0.35, size=6)
    radius = 1.0 + (heights[None, :] * np.exp(-(1.0 - u @ centers.T) / 0.1)).sum(axis=1)
    v = u * radius[:, None] * np.array([1.5, 1.0, 0.7])
    return Shape(v, sphere.faces, name=f"bumpy-ellipsoid{subdivisions}",
                 source="synthetic:bumpy-ellipsoid")


def random_rigid_motion(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A random rotation ``(3, 3)`` (det +1) and translation ``(3,)``."""
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q, rng.uniform(-2.0, 2.0, size=3)


@dataclass(frozen=True)
class PosePair:
    """Two near-isometric shapes with ground truth ``gt[:, 0]`` (on ``a``) <-> ``gt[:, 1]``."""

    a: Shape
    b: Shape
    gt: np.ndarray
    source: str


@dataclass(frozen=True)
class CheckData:
    """What the checks run on."""

    shape: Shape
    pose_pair: PosePair
    fit_shapes: Sequence[Shape]
    fit_correspondences: Sequence[np.ndarray] | None


@functools.lru_cache(maxsize=1)
def _synthetic_dataset():
    from shapebench.datasets.synthetic import load_synthetic

    return load_synthetic(preset="tiny")


def _pose_pair_from_dataset(dataset) -> tuple[PosePair, str]:
    """The first test pair of one subject in two poses (else the first test pair), and its group."""
    from shapebench.datasets.base import ground_truth_pairs

    pairs = dataset.pairs(split="test")
    if not pairs:
        raise ValueError(f"dataset {dataset.name} has no test pairs")

    def same_subject_new_pose(pair: tuple[str, str]) -> bool:
        ma, mb = dataset[pair[0]].metadata, dataset[pair[1]].metadata
        return ("subject" in ma and ma.get("subject") == mb.get("subject")
                and ma.get("pose") != mb.get("pose"))

    # A pose change of one subject is near-isometric; prefer it to a change of subject.
    name_a, name_b = next((p for p in pairs if same_subject_new_pose(p)), pairs[0])
    a, b = dataset[name_a], dataset[name_b]
    return PosePair(a.shape, b.shape, ground_truth_pairs(a, b),
                    f"{dataset.name}:{a.name}<->{b.name}"), a.group


def default_test_data(quick: bool = False) -> CheckData:
    """The synthetic dataset's pose pair and train split, plus the bumpy ellipsoid.

    Training uses the train records of the pose pair's group (class) only: records of
    different classes index different templates, so their correspondences do not mix.
    """
    shape = bumpy_ellipsoid(3 if quick else 4)
    dataset = _synthetic_dataset()
    pair, group = _pose_pair_from_dataset(dataset)
    train = [r for r in dataset.split("train") if r.group == group]
    if len(train) < 2:
        raise ValueError(f"dataset {dataset.name}: fewer than two train shapes of class {group}")
    return CheckData(shape, pair, [r.shape for r in train], [r.template_to_vertex for r in train])
