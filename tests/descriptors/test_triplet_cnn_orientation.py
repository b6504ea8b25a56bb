"""The ``oriented`` recipe: orientation-aware samples in a third channel of the image."""

from __future__ import annotations

import numpy as np
import pytest

from shapebench.descriptors.triplet_cnn import features as F
from shapebench.geometry.shape import Shape
from shapebench.geometry.spectrum import compute_spectrum

pytest.importorskip("torch")


@pytest.fixture(scope="module")
def human():
    """Training humans of the tiny synthetic set, a test pose, and the pose's mirror image."""
    from shapebench.datasets.synthetic import load_synthetic

    data = load_synthetic(preset="tiny")
    train = [r.shape for r in data.split("train") if r.group == "human"]
    pose = data["human_s0_p1"].shape
    mirror = Shape(pose.vertices * np.array([-1.0, 1.0, 1.0]), pose.faces, name="mirror")
    return train, pose, mirror


@pytest.fixture(scope="module")
def norms(human):
    train, _, _ = human
    spectra = [compute_spectrum(s, k=200) for s in train]
    return {name: F.fit_normalisation(spectra, F.get_recipe(name), n_points=60, seed=0,
                                      shapes=train if name == "oriented" else None)
            for name in ("improved", "oriented")}


def test_the_recipe_is_improved_plus_one_channel():
    improved, oriented = F.get_recipe("improved"), F.get_recipe("oriented")
    assert oriented.orientation == oriented.n_bins == 32
    assert oriented.n_channels == 3 and oriented.image_shape == (3, 64, 64)
    assert F.FeatureRecipe.from_dict(oriented.to_dict()) == oriented
    # the recipes without it keep their dicts (cache keys, fit ids) unchanged
    assert "orientation" not in improved.to_dict()
    from dataclasses import replace

    assert replace(oriented, name="improved", orientation=0) == improved
    with pytest.raises(ValueError, match="0 or n_bins"):
        F.FeatureRecipe(name="x", layout="channels", orientation=8)
    with pytest.raises(ValueError, match="layout='channels'"):
        F.FeatureRecipe(name="x", orientation=32)


def test_orientation_samples_flip_sign_on_the_mirror_image(human):
    _, pose, mirror = human
    a = F.orientation_signature(pose, compute_spectrum(pose, k=200), 32)
    b = F.orientation_signature(mirror, compute_spectrum(mirror, k=200), 32)
    assert a.shape == (pose.n_vertices, 32)
    scale = np.sqrt(np.mean(a ** 2, axis=0))
    assert np.all(scale > 0)
    np.testing.assert_allclose(b / scale, -a / scale, atol=1e-6)


def test_third_channel_tells_a_shape_from_its_mirror_the_others_do_not(human, norms):
    _, pose, mirror = human
    rows = np.arange(0, pose.n_vertices, 5)
    recipe, norm = F.get_recipe("oriented"), norms["oriented"]
    image = F.features_from_spectrum(compute_spectrum(pose, k=200), recipe, norm, rows=rows,
                                     shape=pose)
    flipped = F.features_from_spectrum(compute_spectrum(mirror, k=200), recipe, norm, rows=rows,
                                       shape=mirror)
    assert image.shape == (rows.size, 3, 64, 64) and image.dtype == np.float32
    np.testing.assert_allclose(flipped[:, :2], image[:, :2], atol=1e-3)
    third = np.abs(flipped[:, 2] - image[:, 2]).mean(axis=(1, 2))
    assert np.median(third) > 0.1 * np.abs(image[:, 2]).mean()


def test_first_two_channels_are_the_improved_image(human, norms):
    _, pose, _ = human
    spectrum = compute_spectrum(pose, k=200)
    rows = np.arange(0, pose.n_vertices, 9)
    plain = F.features_from_spectrum(spectrum, F.get_recipe("improved"), norms["improved"],
                                     rows=rows)
    oriented = F.features_from_spectrum(spectrum, F.get_recipe("oriented"), norms["oriented"],
                                        rows=rows, shape=pose, parts=True)
    np.testing.assert_array_equal(oriented["image"][:, :2], plain)
    his = oriented["his_orientation"]
    assert his.shape == (rows.size, 4, 32, 32)
    np.testing.assert_allclose(his.sum(axis=2), 1.0, atol=1e-5)  # a distribution per sample


def test_normalisation_round_trips_and_old_ones_keep_their_hash(norms):
    oriented, improved = norms["oriented"], norms["improved"]
    arrays = oriented.to_arrays()
    assert arrays["norm.orientation_scale"].shape == (32,)
    assert arrays["norm.orientation_edges"].shape == (32, 33)
    back = F.FeatureNormalisation.from_arrays(arrays)
    assert back.hash() == oriented.hash()
    np.testing.assert_array_equal(back.orientation_edges, oriented.orientation_edges)
    assert not any("orientation" in k for k in improved.to_arrays())
    assert F.FeatureNormalisation.from_arrays(improved.to_arrays()).hash() == improved.hash()


def test_the_mesh_is_required(human, norms):
    _, pose, _ = human
    spectrum = compute_spectrum(pose, k=200)
    with pytest.raises(ValueError, match="need the mesh"):
        F.features_from_spectrum(spectrum, F.get_recipe("oriented"), norms["oriented"],
                                 rows=np.arange(3))
    with pytest.raises(ValueError, match="training meshes"):
        F.fit_normalisation([spectrum], F.get_recipe("oriented"), n_points=5)


def test_an_oriented_fit_saves_and_loads_to_identical_outputs(tmp_path):
    import torch

    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    torch.set_num_threads(1)
    data = load_synthetic(preset="tiny", n_poses=5)
    pick = lambda split: [r for r in data.split(split) if r.group == "human"]  # noqa: E731
    train, val, test = pick("train"), pick("val"), pick("test")
    desc = TripletCNNDescriptor(recipe="oriented", n_triplets=200, n_val_triplets=50,
                                n_feature_points=100, epochs=1, progress=False, seed=0,
                                amp="off")  # the AMP probe is tested elsewhere
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in val], [r.template_to_vertex for r in val],
             cache=tmp_path / "cache")
    assert desc.model_.conv1.weight.shape[1] == 3
    assert desc.model_.skip is not None  # the recipe's signature residual path
    shape = test[0].shape
    out = desc.compute(shape)
    assert out.shape == (shape.n_vertices, 160) and np.all(np.isfinite(out))
    path = tmp_path / "oriented.safetensors"
    desc.save(path)
    again = TripletCNNDescriptor().load(path)
    assert again.feature_recipe() == F.get_recipe("oriented")
    np.testing.assert_array_equal(again.compute(shape), out)


def test_orientation_histograms_are_those_of_the_samples_binned_alone(human, norms):
    """The third channel's histograms, computed in the same products as the signature's,
    equal the histograms of the orientation samples binned on their own."""
    _, pose, _ = human
    recipe, norm = F.get_recipe("oriented"), norms["oriented"]
    spectrum = compute_spectrum(pose, k=200)
    rows = np.arange(1, pose.n_vertices, 11)
    sig = F.standardized_signature(spectrum, recipe, norm)
    ori = F.scaled_orientation(pose, spectrum, recipe, norm)
    joint = F.region_statistics(sig, spectrum, recipe, norm.bin_edges, rows, block_size=64,
                                orientation=ori, orientation_edges=norm.orientation_edges)
    alone = F.region_statistics(ori, spectrum, recipe, norm.orientation_edges, rows,
                                block_size=64)
    np.testing.assert_array_equal(joint["his_orientation"], alone["his"])
    plain = F.region_statistics(sig, spectrum, recipe, norm.bin_edges, rows, block_size=64)
    np.testing.assert_array_equal(joint["his"], plain["his"])
    np.testing.assert_array_equal(joint["cov"], plain["cov"])


def test_the_registered_defaults_are_oriented_with_the_signature_path():
    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    desc = TripletCNNDescriptor()
    assert desc.recipe == "oriented" and desc.feature_recipe() == F.get_recipe("oriented")
    assert desc._training_setting("signature_skip") is True
    assert desc._training_setting("batch_negatives") is True
    assert TripletCNNDescriptor(recipe="improved")._training_setting("signature_skip") is False
    assert TripletCNNDescriptor(signature_skip=False)._training_setting("signature_skip") is False
    assert TripletCNNDescriptor.info.version == "3"
