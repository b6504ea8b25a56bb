"""Descriptors refuse what they cannot handle, with the reason (issue 13, probe 9)."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.descriptors.base import Descriptor, DescriptorInfo
from shapebench.descriptors.registry import make_descriptor
from shapebench.geometry.primitives import icosphere
from shapebench.geometry.shape import Shape

TRIANGLE = Shape(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]))


@pytest.mark.parametrize("mesh", [TRIANGLE, Shape(
    np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]),
    np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]]))])
def test_wks_refuses_tiny_meshes_with_the_reason(mesh):
    """A single triangle gave 'sigma must be positive, got -0.0011'."""
    with pytest.raises(ValueError, match=rf"WKS needs non-zero Laplace-Beltrami eigenvalues "
                                         rf"spanning a range .* this mesh \({mesh.n_vertices} "
                                         rf"vertices\) .* cannot carry a WKS"):
        make_descriptor("wks").compute(mesh)
    assert make_descriptor("wks").compute(icosphere(2)).shape[0] == 162  # a real mesh works


class Huge(Descriptor):
    info = DescriptorInfo(name="huge")

    def __init__(self, value: float = 1e38):
        self.value = value

    def _compute(self, shape):
        rng = np.random.default_rng(0)
        return self.value * rng.uniform(0.5, 1.0, (shape.n_vertices, 4))


def test_descriptor_values_that_overflow_distances_are_refused():
    """Values near 1e38 overflowed the float32 distances silently (every match tied)."""
    with pytest.raises(ValueError, match=r"Huge returned values up to \S+e\+37: squared "
                                         r"distances .* overflow float32"):
        Huge().compute(icosphere(1))
    assert np.isfinite(Huge(1e15).compute(icosphere(1))).all()  # large but safe


def test_triplet_cnn_incomplete_checkpoint_is_a_named_error(tmp_path):
    """load() raised a bare KeyError on a checkpoint missing its weights or recipe."""
    pytest.importorskip("torch")
    pytest.importorskip("safetensors")
    from shapebench.descriptors.triplet_cnn.descriptor import (
        CHECKPOINT_FORMAT,
        TripletCNNDescriptor,
    )
    from shapebench.descriptors.triplet_cnn.training import save_checkpoint

    path = save_checkpoint(tmp_path / "cut.safetensors", {}, {},
                           {"class": "TripletCNNDescriptor", "format": CHECKPOINT_FORMAT,
                            "params": {}})
    with pytest.raises(ValueError, match=r"cut\.safetensors: incomplete triplet_cnn "
                                         r"checkpoint, 'conv1\.weight' is missing"):
        TripletCNNDescriptor().load(path)
