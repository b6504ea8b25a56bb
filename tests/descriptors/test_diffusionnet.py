"""The ``diffusionnet`` descriptor: operators against analytic cases, layers, contract, training."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from shapebench.descriptors.diffusionnet import operators as O
from shapebench.geometry.primitives import grid_strip, icosphere
from shapebench.geometry.shape import Shape

torch = pytest.importorskip("torch")

from shapebench.datasets.base import template_pairs  # noqa: E402
from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor  # noqa: E402
from shapebench.descriptors.diffusionnet.network import (  # noqa: E402
    LearnedTimeDiffusion,
    ShapeTensors,
    SpatialGradientFeatures,
)

SMALL = dict(width=32, n_blocks=2, out_dim=32, k_eig=64, n_wks=32, eval_every=20,
             n_contrastive=512, progress=False, device="cpu", amp="off", num_threads=1)


def test_import_loads_no_torch_and_is_registered():
    code = ("import sys, shapebench, shapebench.descriptors.diffusionnet as m; "
            "from shapebench.descriptors.registry import list_descriptors; "
            "assert 'diffusionnet' in [e.name for e in list_descriptors()]; "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    from shapebench.descriptors.registry import get_descriptor_class

    assert get_descriptor_class("diffusionnet") is DiffusionNetDescriptor


# -- operators ---------------------------------------------------------------------------
def _tilted_plane(rng) -> Shape:
    strip = grid_strip(nx=12, ny=9)
    v = strip.vertices.copy()
    v[:, :2] += rng.normal(scale=0.02, size=(v.shape[0], 2))  # irregular triangles
    v[:, 2] = 0.0
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return Shape(v @ q.T, strip.faces)


def test_frames_are_orthonormal_with_the_normal_last(rng):
    sphere = icosphere(2)
    normals = O.vertex_normals(sphere.vertices, sphere.faces)
    frames = O.tangent_frames(normals)
    eye = np.einsum("nij,nkj->nik", frames, frames)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(frames[:, 2], normals)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert np.min(np.sum(normals * radial, axis=1)) > 0.99  # outward, as on a sphere


def test_gradient_of_a_linear_function_on_a_flat_mesh_is_exact(rng):
    plane = _tilted_plane(rng)
    a = rng.normal(size=3)
    f = plane.vertices @ a
    frames = O.tangent_frames(O.vertex_normals(plane.vertices, plane.faces))
    G = O.gradient_operator(plane.vertices, plane.faces, frames)
    n = plane.n_vertices
    g = G @ f
    expected_x = frames[:, 0] @ a
    expected_y = frames[:, 1] @ a
    np.testing.assert_allclose(g[:n], expected_x, atol=1e-10)
    np.testing.assert_allclose(g[n:], expected_y, atol=1e-10)
    np.testing.assert_allclose(G @ np.ones(n), 0.0, atol=1e-10)  # constants have no gradient


def test_gradient_on_a_sphere_converges_to_the_tangent_projection():
    errors = []
    for level in (2, 3, 4):
        sphere = icosphere(level)
        frames = O.tangent_frames(O.vertex_normals(sphere.vertices, sphere.faces))
        G = O.gradient_operator(sphere.vertices, sphere.faces, frames)
        n = sphere.n_vertices
        g = G @ sphere.vertices[:, 2]  # f = z: grad = e_z - n_z n on the unit sphere
        normal = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
        exact = np.array([0.0, 0.0, 1.0]) - normal[:, 2:3] * normal
        got = g[:n, None] * frames[:, 0] + g[n:, None] * frames[:, 1]
        errors.append(np.max(np.linalg.norm(got - exact, axis=1)))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.02


def test_shape_operators_are_unit_area_and_scale_free():
    sphere = icosphere(3)
    ops = O.shape_operators(sphere, k=16)
    big = O.shape_operators(sphere.scaled(3.0), k=16)
    assert ops.mass.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(big.evals, ops.evals, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(np.abs(big.vertices), np.abs(ops.vertices), atol=1e-10)
    np.testing.assert_allclose((big.gradient - ops.gradient).toarray(), 0.0, atol=1e-8)
    gram = ops.evecs.T @ (ops.mass[:, None] * ops.evecs)
    np.testing.assert_allclose(gram, np.eye(16), atol=1e-6)


# -- layers ------------------------------------------------------------------------------
def test_learned_diffusion_of_an_eigenfunction_is_analytic():
    ops = O.shape_operators(icosphere(3), k=16)
    tensors = ShapeTensors.from_operators(ops)
    layer = LearnedTimeDiffusion(3)
    times = torch.tensor([0.0, 0.001, 0.01])
    with torch.no_grad():
        layer.time.copy_(times)
    j = 5
    x = tensors.evecs[:, j:j + 1].repeat(1, 3)
    out = layer(x, tensors)
    expected = x * torch.exp(-tensors.evals[j] * torch.clamp(times, min=1e-8))[None, :]
    np.testing.assert_allclose(out.detach().numpy(), expected.numpy(), atol=1e-4)


def test_gradient_features_do_not_depend_on_the_tangent_frame(rng):
    layer = SpatialGradientFeatures(8)
    gx, gy = torch.randn(50, 8), torch.randn(50, 8)
    theta = torch.from_numpy(rng.uniform(0, 2 * np.pi, size=(50, 1)).astype(np.float32))
    rx = torch.cos(theta) * gx - torch.sin(theta) * gy  # every vertex frame rotated
    ry = torch.sin(theta) * gx + torch.cos(theta) * gy
    np.testing.assert_allclose(layer(gx, gy).detach().numpy(), layer(rx, ry).detach().numpy(),
                               atol=1e-5)


# -- the descriptor ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def humans():
    from shapebench.datasets.synthetic import load_synthetic

    data = load_synthetic(preset="tiny")
    train = [r for r in data.split("train") if r.group == "human"]
    test = [r for r in data.split("test") if r.group == "human"]
    return train, test


def _mean_top(desc, records, k="top10") -> float:
    from shapebench.matching.cmc import hit_rates

    X = [desc.compute(r.shape) for r in records]
    rates = []
    for a in range(len(records)):
        for b in range(len(records)):
            pairs = template_pairs(records[a].template_to_vertex, records[b].template_to_vertex)
            if a != b and pairs.shape[0]:
                rates.append(hit_rates(X[a], X[b], pairs)[k])
    return float(np.mean(rates))


@pytest.fixture(scope="module")
def fitted(humans):
    train, _ = humans
    desc = DiffusionNetDescriptor(max_steps=60, **SMALL)
    return desc.fit([r.shape for r in train], [r.template_to_vertex for r in train])


@pytest.mark.slow  # ~20-40 s on the shared 2-core machine (a 60-step fit)
def test_short_fit_beats_hks_on_held_out_poses(fitted, humans):
    from shapebench.descriptors.spectral import HKS

    _, test = humans
    learned, hks = _mean_top(fitted, test), _mean_top(HKS(), test)
    assert learned > hks + 0.05, (learned, hks)
    assert fitted.history_[0]["step"] == 0 and fitted.history_[-1]["step"] == 60
    info = fitted.fit_metadata_
    assert info["steps"] == 60 and info["kernels"]["amp"] == "off"
    assert set(info["timings"]) >= {"operators_s", "triplets_s", "train_s", "fit_total_s"}


def test_save_load_identity(fitted, humans, tmp_path):
    shape = humans[1][0].shape
    path = fitted.save(tmp_path / "dn.safetensors")
    assert b"pickle" not in path.read_bytes()[:64]
    loaded = DiffusionNetDescriptor(device="cpu").load(path)
    assert loaded.weights_hash() == fitted.weights_hash()
    assert loaded.get_params()["width"] == SMALL["width"]
    np.testing.assert_array_equal(loaded.compute(shape), fitted.compute(shape))
    assert [r["step"] for r in loaded.history_] == [r["step"] for r in fitted.history_]
    np.testing.assert_array_equal([r["train_loss"] for r in loaded.history_],
                                  [r["train_loss"] for r in fitted.history_])  # NaN at step 0
    with pytest.raises(ValueError, match="not a diffusionnet checkpoint"):
        from shapebench.descriptors.learning.model_file import save_checkpoint

        save_checkpoint(tmp_path / "other.safetensors", {}, {}, {"class": "Other"})
        DiffusionNetDescriptor().load(tmp_path / "other.safetensors")


def test_validation_score_averages_the_cmc_at_1_10_50():
    from shapebench.descriptors.diffusionnet.training import validation_score

    early = {"val_top1": 0.29, "val_top10": 0.86, "val_top50": 0.980, "train_loss": 2.2}
    late = {"val_top1": 0.32, "val_top10": 0.90, "val_top50": 0.978, "train_loss": 1.5}
    assert validation_score(early) == pytest.approx((0.29 + 0.86 + 0.980) / 3)
    assert validation_score(late) > validation_score(early)  # top-50 alone says the opposite
    assert validation_score(late, "val_top50") < validation_score(early, "val_top50")
    assert validation_score({"train_loss": 1.5}) == -1.5  # no validation pairs
    assert validation_score({"train_loss": float("nan")}) == -np.inf
    with pytest.raises(ValueError, match="select_by"):
        validation_score(late, "val_top5")
    with pytest.raises(ValueError, match="select_by"):
        DiffusionNetDescriptor(select_by="top50", **SMALL).fit(
            [icosphere(1)] * 2, [np.arange(42)] * 2)


@pytest.mark.parametrize("select_by, kept_step", [("val_cmc", 20), ("val_top50", 10)])
def test_the_kept_checkpoint_is_the_best_validation_row(humans, monkeypatch, select_by,
                                                        kept_step):
    """Validation scores scripted so that the two criteria disagree: top-50 peaks at step
    10, the mean of ranks 1/10/50 at step 20; the fit must keep that step's weights."""
    from shapebench.descriptors.diffusionnet import training

    scripted = iter([(0.10, 0.40, 0.60), (0.20, 0.60, 0.80), (0.25, 0.70, 0.95),
                     (0.30, 0.80, 0.90), (0.40, 0.90, 0.93), (0.30, 0.85, 0.94),
                     (0.30, 0.80, 0.91)])  # steps 0, 5, ..., 30
    weights = {}

    def fake_validate(model, val, pairs, geodesic=None):
        top1, top10, top50 = next(scripted)
        weights[len(weights) * 5] = {k: v.clone() for k, v in model.state_dict().items()}
        return {"val_top1": top1, "val_top10": top10, "val_top50": top50}

    monkeypatch.setattr(training, "validate", fake_validate)
    train, test = humans
    desc = DiffusionNetDescriptor(select_by=select_by, **{**SMALL, "max_steps": 30,
                                                          "eval_every": 5})
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in test], [r.template_to_vertex for r in test])
    assert [row["step"] for row in desc.history_] == [0, 5, 10, 15, 20, 25, 30]
    assert desc.fit_metadata_["best"]["step"] == kept_step
    for name, value in desc.model_.state_dict().items():
        torch.testing.assert_close(value, weights[kept_step][name], rtol=0, atol=0)


def test_a_converged_fit_stops_on_its_validation_geodesic_error(humans):
    """``stop="converged"``: a constant rate lowered at plateaus of ``val_geo_error``, the
    run ending at the plateau after the second decay (or reported as not converged at its
    ceiling), the kept weights those of the lowest error."""
    train, test = humans
    desc = DiffusionNetDescriptor(stop="converged", select_by="val_geo_error", n_val_points=60,
                                  **{**SMALL, "max_steps": 600, "eval_every": 10})
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train],
             [r.shape for r in test], [r.template_to_vertex for r in test])
    info = desc.fit_metadata_
    errors = [row["val_geo_error"] for row in desc.history_]
    assert all(np.isfinite(errors)) and min(errors) < errors[0]
    assert info["best"]["val_geo_error"] == min(errors)
    assert info["converged"] == (info["stopped_by"] == "converged")
    if info["converged"]:
        assert len(info["lr_decay_steps"]) == 2 and info["steps"] < 600
        assert info["final_change"] < 0.005
    else:  # the ceiling ended it: said so
        assert info["stopped_by"] == "steps" and info["steps"] == 600
    assert info["val_geodesic_solver"].startswith("heat")
    assert "val_geodesics_s" in info["timings"]
    with pytest.raises(ValueError, match="stop must be one of"):
        DiffusionNetDescriptor(stop="never", **SMALL).fit([r.shape for r in train],
                                                          [r.template_to_vertex for r in train])


def test_output_is_float32_per_vertex_and_unit_length(fitted, humans):
    shape = humans[1][0].shape
    X = fitted.compute(shape)
    assert X.shape == (shape.n_vertices, SMALL["out_dim"]) and X.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(X, axis=1), 1.0, atol=1e-5)  # contrastive


def test_triplet_recipe_uses_both_strategies(humans):
    train, test = humans
    desc = DiffusionNetDescriptor(loss="triplet", max_steps=25, n_triplets=3000,
                                  n_feature_points=200, batch_triplets=512, **SMALL)
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train])
    info = desc.train_info_["triplets"]
    assert info["across_triplets"] > 0 and info["within_triplets"] > 0
    rows = desc.history_
    assert all(np.isfinite(r["train_loss"]) for r in rows[1:])
    assert not desc.model_.l2_normalize  # eq. 10 on raw Euclidean distances
    import json

    json.dumps(desc.fit_metadata_)  # what the runner writes to fit.json


def test_xyz_input_with_random_rotations(humans):
    train, _ = humans
    desc = DiffusionNetDescriptor(input_features="xyz", max_steps=5, **SMALL)
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train])
    assert desc.model_.first.in_features == 3
    assert desc.train_info_["train_config"]["random_rotations"] is True


def test_rotation_about_an_axis_keeps_that_axis():
    from shapebench.descriptors.diffusionnet.training import random_rotation

    rng = np.random.default_rng(3)
    for axis, i in (("x", 0), ("y", 1), ("z", 2)):
        angles = []
        for _ in range(200):
            q = random_rotation(rng, axis).numpy().astype(np.float64)
            np.testing.assert_allclose(q @ q.T, np.eye(3), atol=1e-6)
            assert np.linalg.det(q) == pytest.approx(1.0, abs=1e-6)
            e = np.eye(3)[i]
            np.testing.assert_allclose(q @ e, e, atol=1e-7)  # the axis stays put
            u = np.eye(3)[(i + 1) % 3]
            angles.append(np.arctan2(np.cross(u, q @ u) @ e, u @ (q @ u)))
        # the angle is spread over the whole circle, not a narrow band
        hist, _ = np.histogram(angles, bins=4, range=(-np.pi, np.pi))
        assert hist.min() > 20
    q = random_rotation(rng).numpy()
    assert not np.allclose(np.abs(q), np.eye(3), atol=0.05)  # uniform SO(3): no axis kept
    with pytest.raises(ValueError, match="rotation_axis"):
        random_rotation(rng, "up")


def test_rotation_within_degrees_about_an_axis():
    """``degrees`` bounds the angle about the axis; without an axis it is an error."""
    from shapebench.descriptors.diffusionnet.training import random_rotation

    rng = np.random.default_rng(5)
    angles = []
    for _ in range(400):
        q = random_rotation(rng, "y", degrees=90.0).numpy().astype(np.float64)
        np.testing.assert_allclose(q @ np.eye(3)[1], np.eye(3)[1], atol=1e-7)
        angles.append(np.degrees(np.arctan2(q[0, 2], q[0, 0])))  # the angle about y
    angles = np.abs(angles)
    assert angles.max() <= 90.0 + 1e-4
    assert angles.max() > 80.0 and np.median(angles) < 60.0  # spread over [-90, 90]
    with pytest.raises(ValueError, match="rotation_axis"):
        random_rotation(rng, None, degrees=30.0)


def test_augmentation_draws_and_applies_rotation_noise_and_scale():
    """Rotation alone draws what it drew before noise and scaling existed; with them, the
    input becomes ``(x R^T + noise) * scale``, the noise clipped at 5 std and the scales
    within ``[1 - s, 1 + s]``."""
    import torch

    from shapebench.descriptors.diffusionnet.training import (
        FitConfig,
        augmentation,
        random_rotation,
    )

    assert augmentation(np.random.default_rng(0), 10, FitConfig()) is None  # rotations off
    plain = FitConfig(random_rotations=True, rotation_axis="y")
    a = augmentation(np.random.default_rng(1), 10, plain)
    np.testing.assert_array_equal(a.rotation.numpy(),
                                  random_rotation(np.random.default_rng(1), "y").numpy())
    assert a.noise is None and a.scale is None
    unrotated = augmentation(np.random.default_rng(1), 10, FitConfig(noise_std=0.01))
    assert unrotated.rotation is None and unrotated.noise.shape == (10, 3)  # noise alone
    config = FitConfig(random_rotations=True, rotation_axis="y", noise_std=0.01,
                       scale_jitter=0.1)
    rng = np.random.default_rng(2)
    aug = augmentation(rng, 5000, config)
    noise, scale = aug.noise.numpy(), aug.scale.numpy()
    assert noise.shape == (5000, 3) and np.abs(noise).max() <= 0.05 + 1e-7
    assert 0.008 < noise.std() < 0.012
    assert scale.shape == (3,) and np.all((scale >= 0.9) & (scale <= 1.1))
    x = torch.from_numpy(np.random.default_rng(3).normal(size=(5000, 3)).astype(np.float32))
    expected = (x.numpy() @ aug.rotation.numpy().T + noise) * scale
    np.testing.assert_allclose(aug.apply(x).numpy(), expected, rtol=1e-5, atol=1e-6)
    for bad, match in (({"rotation_degrees": 30.0}, "rotation_axis"),
                       ({"rotation_axis": "y", "rotation_degrees": 200.0}, r"\[0, 180\]"),
                       ({"scale_jitter": 1.0}, "scale_jitter"),
                       ({"noise_std": -0.1}, "noise_std")):
        with pytest.raises(ValueError, match=match):
            FitConfig(**bad)


def _fit_with_state_keys(humans, *descriptors):
    """Fit each of ``descriptors`` on the training humans; return them and the training
    state keys (parameter dicts) their checkpoints were opened with, in order."""
    from shapebench.descriptors.learning import state as S

    keys = []
    real = S.TrainingCheckpoint.__init__

    def spy(self, cache, kind, data_hash, params, *a, **k):
        keys.append(dict(params))
        real(self, cache, kind, data_hash, params, *a, **k)

    train, _ = humans
    shapes, gts = [r.shape for r in train], [r.template_to_vertex for r in train]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(S.TrainingCheckpoint, "__init__", spy)
        fitted = [desc.fit(shapes, gts) for desc in descriptors]
    return fitted, keys


def test_xyz_augmentations_fit_and_are_recorded_and_keyed(humans):
    """The three augmentations train, are recorded in the fit's train config, enter the
    state key only when set, and are refused for the WKS input (naming them)."""
    (desc,), keys = _fit_with_state_keys(humans, DiffusionNetDescriptor(
        input_features="xyz", rotation_axis="y", rotation_degrees=90.0, noise_std=0.01,
        scale_jitter=0.1, max_steps=3, **SMALL))
    config = desc.train_info_["train_config"]
    assert (config["rotation_degrees"], config["noise_std"], config["scale_jitter"]) == \
        (90.0, 0.01, 0.1)
    assert keys[0]["noise_std"] == 0.01 and keys[0]["rotation_degrees"] == 90.0
    shapes = [r.shape for r in humans[0]]
    assert np.isfinite(desc.compute(shapes[0])).all()
    with pytest.raises(ValueError, match=r"rotation_degrees must be in \[0, 180\]"):
        DiffusionNetDescriptor(input_features="xyz", rotation_axis="y", rotation_degrees=270.0,
                               max_steps=2, **SMALL).fit(shapes, [r.template_to_vertex
                                                                  for r in humans[0]])
    with pytest.raises(ValueError, match="scale_jitter, noise_std: augmentations of the xyz"):
        DiffusionNetDescriptor(input_features="wks", noise_std=0.01, scale_jitter=0.1,
                               max_steps=2, **SMALL).fit(shapes, [r.template_to_vertex
                                                                  for r in humans[0]])


def test_rotation_axis_enters_the_state_key_only_when_set(humans, tmp_path):
    """A fit begun before ``rotation_axis`` (or the other augmentations) existed resumes:
    each parameter enters the training state's key only when it is set."""
    (_, desc), keys = _fit_with_state_keys(
        humans, DiffusionNetDescriptor(input_features="xyz", max_steps=2, **SMALL),
        DiffusionNetDescriptor(input_features="xyz", rotation_axis="y", max_steps=2, **SMALL))
    for name in ("rotation_axis", "rotation_degrees", "scale_jitter", "noise_std"):
        assert name not in keys[0]
    assert keys[1]["rotation_axis"] == "y"
    assert desc.train_info_["train_config"]["rotation_axis"] == "y"


def test_stretched_copies_change_proportions_and_keep_connectivity(humans):
    from shapebench.descriptors.diffusionnet.descriptor import stretched_copies

    shapes = [r.shape for r in humans[0][:2]]
    copies = stretched_copies(shapes, 2, 0.3, seed=4)
    assert [c.name for c in copies] == [f"{s.name}~stretch{j}" for s in shapes for j in range(2)]
    again = stretched_copies(shapes, 2, 0.3, seed=4)
    assert [c.hash for c in copies] == [c.hash for c in again]  # seeded
    for copy, original in zip(copies, [s for s in shapes for _ in range(2)], strict=True):
        np.testing.assert_array_equal(copy.faces, original.faces)
        # a linear map x -> A x: the covariance of the vertices is A S A^T, and A is
        # symmetric with eigenvalues exp(u), |u| <= 0.3, not all 1
        a = np.linalg.lstsq(original.vertices - original.vertices.mean(0),
                            copy.vertices - copy.vertices.mean(0), rcond=None)[0]
        np.testing.assert_allclose(a, a.T, atol=1e-9)
        factors = np.linalg.eigvalsh(a)
        assert np.all(np.abs(np.log(factors)) <= 0.3 + 1e-9)
        assert np.abs(np.log(factors)).max() > 0.01
    assert stretched_copies(shapes, 0, 0.3, seed=4) == []
    with pytest.raises(ValueError, match=">= 0"):
        stretched_copies(shapes, -1, 0.3, seed=4)


def test_fit_with_stretched_copies_trains_on_them(humans, monkeypatch):
    import shapebench.descriptors.diffusionnet.training as training

    seen = {}
    real = training.train_diffusionnet

    def spy(model, train_items, *args, **kwargs):
        seen["n_items"] = len(train_items)
        return real(model, train_items, *args, **kwargs)

    monkeypatch.setattr(training, "train_diffusionnet", spy)
    train, _ = humans
    desc = DiffusionNetDescriptor(max_steps=4, n_stretched=1, stretch=0.2, **SMALL)
    desc.fit([r.shape for r in train], [r.template_to_vertex for r in train])
    info = desc.train_info_
    assert seen["n_items"] == 2 * info["n_train_shapes"]  # the originals and one copy each
    assert info["n_stretched_copies"] == info["n_train_shapes"]
    assert info["n_train_shapes"] + info["n_val_shapes"] == len(train)
    assert info["device_name"].startswith("cpu (")  # "cuda:<GPU>" rows use it on a GPU


def test_a_killed_fit_resumes_where_it_stopped(humans, tmp_path, kill_at_call):
    """The training state saved at each validation takes a new fit on from there, to the
    very weights of an uninterrupted fit (a step budget: nothing depends on the clock)."""
    import shapebench.descriptors.diffusionnet.training as training

    train, _ = humans
    shapes, corr = [r.shape for r in train], [r.template_to_vertex for r in train]
    params = dict(SMALL, max_steps=20, eval_every=5, max_minutes=1e6)
    cache = tmp_path / "cache"
    whole = DiffusionNetDescriptor(**params).fit(shapes, corr, cache=cache)
    assert whole.train_info_["resumed_from_step"] is None

    restore = kill_at_call(training, "contrastive_loss", 13)  # killed at step 13
    with pytest.raises(kill_at_call.error):
        DiffusionNetDescriptor(**params).fit(shapes, corr, cache=cache)
    states = list((cache / "training_state").rglob("*.npz"))
    assert len(states) == 1  # saved at steps 5 and 10, under one key
    restore()

    resumed = DiffusionNetDescriptor(**dict(params, progress=True)).fit(shapes, corr,
                                                                         cache=cache)
    assert resumed.train_info_["resumed_from_step"] == 10
    assert resumed.fit_metadata_["resumed_from_step"] == 10
    assert resumed.weights_hash() == whole.weights_hash()
    assert [r["step"] for r in resumed.history_] == [0, 5, 10, 15, 20]
    np.testing.assert_array_equal([r["train_loss"] for r in resumed.history_],
                                  [r["train_loss"] for r in whole.history_])  # NaN at step 0
    assert not list((cache / "training_state").rglob("*.npz"))  # cleared once complete
    # other parameters (or other data) never pick up that state
    other = DiffusionNetDescriptor(**dict(params, lr=2e-3)).fit(shapes, corr, cache=cache)
    assert other.train_info_["resumed_from_step"] is None


def test_bad_input_is_named():
    shapes = [icosphere(1), icosphere(1)]
    with pytest.raises(ValueError, match="ground-truth correspondences"):
        DiffusionNetDescriptor(**SMALL).fit(shapes)
    with pytest.raises(ValueError, match="input_features"):
        DiffusionNetDescriptor(input_features="hks", **SMALL).fit(shapes, [np.arange(42)] * 2)


@pytest.mark.slow  # the whole suite with a 30-step fit: ~10-20 s
def test_conformance():
    from shapebench.kinds.testing import assert_conforms

    assert_conforms("diffusionnet", quick=True)
