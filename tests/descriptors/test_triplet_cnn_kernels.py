"""Kernels chosen by measurement (shapebench.descriptors.kernels) and their use by triplet_cnn."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from shapebench.descriptors import kernels as K  # noqa: E402
from shapebench.descriptors.triplet_cnn import features as F  # noqa: E402
from shapebench.descriptors.triplet_cnn.training import resolve_amp  # noqa: E402


def test_probe_verdict_is_measured_and_cached():
    calls = []

    def ref():
        calls.append("ref")
        return torch.ones(4)

    v1 = K.run_probe("unit_exact", ref, lambda: torch.ones(4), tolerance=0.0, repeats=1)
    assert v1["cached"] is False and v1["rel_error"] == 0.0
    assert v1["float32_s"] > 0 and v1["fast_s"] > 0
    assert v1["use"] == (v1["speedup"] >= K.MIN_SPEEDUP)
    n_calls = len(calls)
    v2 = K.run_probe("unit_exact", ref, lambda: torch.ones(4), tolerance=0.0, repeats=1)
    assert v2["cached"] is True and len(calls) == n_calls  # nothing re-run
    assert v2["float32_s"] == v1["float32_s"]
    assert list(K._probe_path("unit_exact", K.machine_key()).parent.glob("unit_exact-*.json"))


def test_inexact_or_failing_fast_path_is_rejected():
    import time

    def slow_ref():
        time.sleep(0.02)
        return torch.ones(3)

    wrong = K.run_probe("unit_wrong", slow_ref, lambda: torch.ones(3) * 1.1, tolerance=0.05,
                        repeats=1, use_cache=False)
    assert wrong["speedup"] > K.MIN_SPEEDUP  # faster, but 10% off: not used
    assert wrong["rel_error"] == pytest.approx(0.1, rel=1e-5) and wrong["use"] is False

    def broken():
        raise RuntimeError("no kernel")

    failed = K.run_probe("unit_broken", slow_ref, broken, tolerance=1.0, repeats=1,
                         use_cache=False)
    assert failed["use"] is False and "no kernel" in failed["error"]

    right = K.run_probe("unit_right", slow_ref, lambda: torch.ones(3), tolerance=0.0, repeats=1,
                        use_cache=False)
    assert right["use"] is True


def test_int8_probe_compares_equal_counts():
    v = K.int8_counts_probe(use_cache=False)
    if v.get("error") is None:
        assert v["rel_error"] == 0.0  # integer counts: both paths exact
        assert v["use"] == (v["speedup"] >= K.MIN_SPEEDUP)


def test_count_matmul_float32_and_int8_agree_with_brute_force(rng):
    b, n, c = 20, 61, 40
    mask = rng.random((b, n)) < 0.3
    onehot = np.zeros((n, c), dtype=np.int8)
    onehot[np.arange(n), rng.integers(0, c, n)] = rng.integers(1, 100, n)
    expected = np.array([[int(onehot[mask[i], j].astype(np.int64).sum()) for j in range(c)]
                         for i in range(b)])
    float_path = F._count_matmul(mask, (None, onehot.astype(np.float32)))
    assert float_path.dtype == np.int64
    np.testing.assert_array_equal(float_path, expected)
    padded = torch.zeros((64, c), dtype=torch.int8)
    padded[:n] = torch.from_numpy(onehot)
    np.testing.assert_array_equal(F._count_matmul(mask, (padded, onehot.astype(np.float32))),
                                  expected)


def test_region_statistics_follow_the_probe(monkeypatch):
    """The histogram counts go through _int_mm only when the probe says so; same result."""
    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.geometry.spectrum import compute_spectrum

    shape = load_synthetic(preset="tiny")["human_s0_p1"].shape
    recipe = F.get_recipe("improved")
    spectrum = compute_spectrum(shape, k=recipe.k_eigs)
    norm = F.fit_normalisation([spectrum], recipe, n_points=30, seed=0)
    sig = F.standardized_signature(spectrum, recipe, norm)
    seen = []
    real = F._count_matmul

    def spy(mask, onehot_t):
        seen.append(onehot_t[0] is not None)
        return real(mask, onehot_t)

    monkeypatch.setattr(F, "_count_matmul", spy)
    out = {}
    for use in (False, True):
        monkeypatch.setattr(F, "use_int8_counts", lambda use=use: use)
        out[use] = F.region_statistics(sig, spectrum, recipe, norm.bin_edges, rows=np.arange(40))
        if use:
            assert seen and all(seen)  # every count through the int8 kernel
        else:
            assert not any(seen)  # float32: dense products or the sparse shell sums
        seen.clear()
    np.testing.assert_array_equal(out[False]["his"], out[True]["his"])
    np.testing.assert_allclose(out[False]["cov"], out[True]["cov"], rtol=1e-4, atol=1e-6)


def test_sparse_shell_sums_equal_dense_products(rng):
    n, b, c, m = 300, 25, 12, 5
    d = rng.random((b, n))
    masks = [d <= r for r in (0.01, 0.03, 0.08)]  # nested, sparse
    onehot = rng.integers(0, 4, size=(n, c)).astype(np.float32)
    moments = rng.normal(size=(n, m)).astype(np.float32)
    shells = F._mask_shells(masks)
    assert F._sparse_enough(shells)
    out = F._shell_sums(shells, np.concatenate([onehot, moments], axis=1), c)
    for mask, (counts, sums, size) in zip(masks, out, strict=True):
        np.testing.assert_array_equal(counts, mask.astype(np.int64) @ onehot.astype(np.int64))
        np.testing.assert_allclose(sums, mask.astype(np.float64) @ moments, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(size, mask.sum(axis=1))
    assert F._mask_shells([masks[1], masks[0]]) is None  # not nested
    assert not F._sparse_enough(F._mask_shells([d <= 0.5]))  # dense BLAS wins
    assert not F._sparse_enough(None)


def test_auto_amp_is_float32_unless_the_probe_says_faster():
    cpu = torch.device("cpu")
    assert resolve_amp("auto", cpu) == "off"
    assert resolve_amp("auto", cpu, {"use": False}) == "off"
    assert resolve_amp("auto", cpu, {"use": True}) == "bf16"
    assert resolve_amp("bf16", cpu, {"use": False}) == "bf16"  # explicit wins
    with pytest.raises(ValueError, match="amp must be"):
        resolve_amp("fp8", cpu)


def test_checkpoint_helpers_keep_hash_and_output(tmp_path):
    """Save/load of an untrained triplet_cnn through the shared checkpoint helpers."""
    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor
    from shapebench.descriptors.triplet_cnn.network import DescriptorCNN
    from shapebench.descriptors.triplet_cnn.training import save_checkpoint, weights_digest

    shape = load_synthetic(preset="tiny")["human_s0_p1"].shape
    recipe = F.get_recipe("improved")
    desc = TripletCNNDescriptor(recipe="improved", device="cpu", num_threads=1)
    torch.manual_seed(0)
    desc.model_ = DescriptorCNN(in_channels=recipe.n_channels).eval()
    desc.norm_ = F.fit_normalisation([F.shape_spectrum(shape, recipe)], recipe, n_points=20)
    desc.recipe_ = recipe.to_dict()
    desc.history_, desc.train_info_ = [], {}
    loaded = TripletCNNDescriptor(device="cpu").load(desc.save(tmp_path / "t.safetensors"))
    assert loaded.weights_hash() == desc.weights_hash()
    assert desc.weights_hash() == weights_digest(desc.model_.state_dict(),
                                                 desc.norm_.to_arrays(), desc.recipe_)
    np.testing.assert_array_equal(loaded.compute(shape), desc.compute(shape))
    save_checkpoint(tmp_path / "o.safetensors", {}, {}, {"class": "DiffusionNetDescriptor"})
    with pytest.raises(ValueError, match="not a triplet_cnn checkpoint"):
        TripletCNNDescriptor().load(tmp_path / "o.safetensors")
