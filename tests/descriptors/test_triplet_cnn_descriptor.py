"""The registered ``triplet_cnn`` descriptor: a short training, save/load, cache keys."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from shapebench.datasets.base import ground_truth_pairs
from shapebench.descriptors.base import NotFittedError

torch = pytest.importorskip("torch")

from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor  # noqa: E402


def test_package_import_does_not_import_torch():
    code = ("import sys, shapebench.descriptors.triplet_cnn as m; "
            "assert 'torch' not in sys.modules, 'torch imported'; "
            "m.TripletCNNDescriptor; assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_registered_under_its_name():
    from shapebench.descriptors.registry import get_descriptor_class

    assert get_descriptor_class("triplet_cnn") is TripletCNNDescriptor
    assert TripletCNNDescriptor.info.learned


def test_compute_before_fit_raises():
    with pytest.raises(NotFittedError):
        TripletCNNDescriptor().compute(__import__("shapebench.geometry.primitives",
                                                  fromlist=["icosphere"]).icosphere(1))


@pytest.fixture(scope="module")
def synthetic():
    """Human class of the tiny synthetic set with 5 poses: train 4, val 2, test 4 shapes."""
    from shapebench.datasets.synthetic import load_synthetic

    data = load_synthetic(preset="tiny", n_poses=5)
    pick = lambda split: [r for r in data.split(split) if r.group == "human"]  # noqa: E731
    return pick("train"), pick("val"), pick("test")


@pytest.fixture(scope="module")
def trained(synthetic):
    torch.set_num_threads(1)
    train, val, _ = synthetic
    desc = TripletCNNDescriptor(recipe="improved", n_triplets=2000, n_val_triplets=400,
                                n_feature_points=300, epochs=2, progress=False, seed=0)
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in val], [r.template_to_vertex for r in val])
    return desc


def _mean_hit_rate(desc, pairs, k):
    from shapebench.matching.cmc import cmc_exact

    out = {}
    rates = []
    for a, b in pairs:
        for rec in (a, b):
            if rec.name not in out:
                out[rec.name] = desc.compute(rec.shape)
        rates.append(cmc_exact(out[a.name], out[b.name], ground_truth_pairs(a, b),
                               max_rank=k).at(k))
    return float(np.mean(rates))


@pytest.mark.slow
def test_training_lowers_validation_loss_and_beats_hks(trained, synthetic):
    from shapebench.descriptors.spectral import HKS

    history = trained.history_
    assert history[0]["epoch"] == 0 and history[-1]["epoch"] == 2
    assert history[-1]["val_loss"] < 0.5 * history[0]["val_loss"]
    info = trained.train_info_
    assert info["triplets"]["n_triplets"] == 2000
    assert info["triplets"]["across_triplets"] + info["triplets"]["within_triplets"] == 2000
    assert info["timings"]["train_triplets_per_s"] > 0
    assert info["inference"]["n_vertices"] > 0
    # held-out poses (never seen in training), same subject and across subjects
    _, _, test = synthetic
    pairs = [(a, b) for i, a in enumerate(test) for b in test[i + 1:]]
    k = int(np.ceil(0.01 * test[0].shape.n_vertices))
    ours = _mean_hit_rate(trained, pairs, k)
    hks = _mean_hit_rate(HKS(), pairs, k)
    assert ours > hks, (ours, hks)


@pytest.mark.slow
def test_save_load_gives_identical_outputs(trained, synthetic, tmp_path):
    _, _, test = synthetic
    shape = test[0].shape
    before = trained.compute(shape)
    assert before.shape == (shape.n_vertices, 160) and before.dtype == np.float32
    path = trained.save(tmp_path / "model.safetensors")
    loaded = TripletCNNDescriptor(device="cpu").load(path)
    assert loaded.weights_hash() == trained.weights_hash()
    assert loaded.get_params()["recipe"] == "improved"
    assert np.array_equal(loaded.compute(shape), before)
    assert loaded.history_ == trained.history_
    # the checkpoint carries the normalisation and the recipe
    assert np.array_equal(loaded.norm_.bin_edges, trained.norm_.bin_edges)
    assert loaded.feature_recipe() == trained.feature_recipe()
    # weights enter the cache key; the two recipes are cached apart
    assert trained.cache_params()["weights"] == trained.weights_hash()
    assert (TripletCNNDescriptor(recipe="paper").cache_params()["recipe"]
            != trained.cache_params()["recipe"])


def test_loading_a_file_that_is_not_a_checkpoint_fails_clearly(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.safetensors"):
        TripletCNNDescriptor().load(bad)
    with pytest.raises(FileNotFoundError, match="no triplet_cnn checkpoint"):
        TripletCNNDescriptor().load(tmp_path / "missing.safetensors")



def test_val_top50_callback_gives_the_hit_rates_of_both_directions(synthetic):
    """``select_by='val_top50'``: the validation callback's numbers are the mean exact-vertex
    CMC of the first two validation shapes, A->B and B->A, on their ground-truth pairs."""
    from shapebench.descriptors.triplet_cnn.features import (
        features_from_spectrum,
        fit_normalisation,
        get_recipe,
        shape_spectrum,
    )
    from shapebench.descriptors.triplet_cnn.network import TripletNetwork
    from shapebench.descriptors.triplet_cnn.training import embed
    from shapebench.matching.cmc import cmc_exact

    torch.set_num_threads(1)
    _, val, _ = synthetic
    desc = TripletCNNDescriptor(recipe="improved", select_by="val_top50", device="cpu",
                                progress=False)
    recipe = get_recipe(desc.recipe)
    spectra = [shape_spectrum(r.shape, recipe, None) for r in val[:2]]
    norm = fit_normalisation(spectra, recipe, seed=0, block_size=desc.block_size)
    torch.manual_seed(0)
    cnn = TripletNetwork(in_channels=recipe.n_channels).cnn.eval()
    callback = desc._val_hit_rate_callback([r.shape for r in val], [r.template_to_vertex for r in val],
                                           recipe, norm, None)
    got = callback(cnn)
    out = [embed(cnn, features_from_spectrum(s, recipe, norm, block_size=desc.block_size)
                 .astype(np.float16), device=torch.device("cpu")) for s in spectra]
    for k in (1, 10, 50):
        expected = np.mean([cmc_exact(out[a], out[b], ground_truth_pairs(val[a], val[b]),
                                      max_rank=k).at(k) for a, b in ((0, 1), (1, 0))])
        assert got[f"val_top{k}"] == pytest.approx(expected)
    assert 0 < got["val_top50"] < 1  # an untrained network: neither perfect nor useless


@pytest.mark.slow  # ~30 s each quiet (three fits); the loop's own resume: test_learning.py
@pytest.mark.parametrize("batch_negatives", [False, True])
def test_a_killed_fit_resumes_where_it_stopped(synthetic, tmp_path, kill_at_call,
                                               batch_negatives):
    """The state saved at each validation (mid-epoch and at epoch ends) takes a new fit on
    from there, to the very weights of an uninterrupted fit (an epoch budget), with the
    plain shuffled batches and with the grouped batches of ``batch_negatives``."""
    import shapebench.descriptors.triplet_cnn.training as training

    torch.set_num_threads(1)
    train, val, _ = synthetic
    data = ([r.shape for r in train], [r.template_to_vertex for r in train],
            [r.shape for r in val], [r.template_to_vertex for r in val])
    params = dict(recipe="improved", n_triplets=640, n_val_triplets=128, n_feature_points=200,
                  epochs=2, eval_every=4, max_minutes=1e6, amp="off", device="cpu",
                  progress=False, seed=0, signature_skip=True, batch_negatives=batch_negatives)
    cache = tmp_path / "cache"
    whole = TripletCNNDescriptor(**params).fit(*data, cache=cache)
    assert whole.fit_metadata_["resumed_from_step"] is None
    assert whole.train_info_["train_config"]["batch_negatives"] is batch_negatives
    steps = whole.fit_metadata_["steps"]
    per_epoch = steps // 2
    if not batch_negatives:
        assert per_epoch == 10  # 640 triplets in batches of 64
    else:  # full batches of one positive shape each: some rows sit each epoch out
        assert 5 <= per_epoch < 10

    loss = "batch_negative_loss" if batch_negatives else "triplet_loss"
    kill = per_epoch + per_epoch // 2 + 1  # in the middle of epoch 2 (the last)
    restore = kill_at_call(training, loss, kill)
    with pytest.raises(kill_at_call.error):
        TripletCNNDescriptor(**params).fit(*data, cache=cache)
    restore()
    assert len(list((cache / "training_state").rglob("*.npz"))) == 1

    resumed = TripletCNNDescriptor(**params).fit(*data, cache=cache)
    # saved every 4 steps and at epoch ends: the last save before the kill
    saves = {*range(4, kill, 4), *range(per_epoch, kill, per_epoch)}
    assert resumed.fit_metadata_["resumed_from_step"] == max(s for s in saves if s < kill)
    assert resumed.weights_hash() == whole.weights_hash()
    assert [r["step"] for r in resumed.history_] == [r["step"] for r in whole.history_]
    assert [r["val_loss"] for r in resumed.history_] == [r["val_loss"] for r in whole.history_]
    assert not list((cache / "training_state").rglob("*.npz"))  # cleared once complete
    # the skip path is saved and found again on loading
    loaded = TripletCNNDescriptor(device="cpu").load(resumed.save(tmp_path / "m.safetensors"))
    assert loaded.model_.skip is not None and loaded.weights_hash() == resumed.weights_hash()
    shape = val[0].shape
    np.testing.assert_array_equal(loaded.compute(shape), resumed.compute(shape))


@pytest.mark.slow  # a triplet CNN fit: ~65 s beside two busy cores
def test_a_converged_fit_records_its_validation_geodesic_error(synthetic):
    """``stop="converged"``: ``val_geo_error`` in every row, the kept weights those of the
    lowest, and the record says whether the rule or a ceiling ended the run."""
    torch.set_num_threads(1)
    train, val, _ = synthetic
    desc = TripletCNNDescriptor(recipe="improved", n_triplets=2000, n_val_triplets=400,
                                n_feature_points=300, epochs=2, eval_every=10, n_val_points=80,
                                stop="converged", select_by="val_geo_error", device="cpu",
                                amp="off", progress=False, seed=0)
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in val], [r.template_to_vertex for r in val])
    errors = [row["val_geo_error"] for row in desc.history_]
    assert all(np.isfinite(errors)) and len(errors) >= 3
    meta = desc.fit_metadata_
    assert meta["best"]["val_geo_error"] == min(errors)
    assert meta["converged"] == (meta["stopped_by"] == "converged")
    assert meta["stopped_by"] in ("converged", "epochs", "cpu-time")
    with pytest.raises(ValueError, match="two validation shapes"):
        TripletCNNDescriptor(stop="converged", progress=False).fit(
            [r.shape for r in train], [r.template_to_vertex for r in train])
