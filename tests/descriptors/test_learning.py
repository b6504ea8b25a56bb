"""The learning core (``shapebench.descriptors.learning``): the loop on a toy task, and
both learned descriptors fitting exactly as before it existed, under the same fit ids."""

from __future__ import annotations

import hashlib
import math
import platform
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from shapebench.descriptors.learning.loop import (  # noqa: E402
    Budget,
    TrainingTask,
    cosine_lr,
    train_loop,
)
from shapebench.descriptors.learning.state import TrainingCheckpoint  # noqa: E402


# -- the loop on a toy task ----------------------------------------------------------------
class LineTask(TrainingTask):
    """Least squares of a line on noisy points; a random batch of 8 points per step.
    ``validate`` returns the scripted ``val_score`` values in turn (when given)."""

    def __init__(self, model, rng, scripted=None, nan_at=None):
        self.model, self.rng, self.scripted, self.nan_at = model, rng, scripted, nan_at
        x = np.linspace(-1, 1, 64)
        self.x = torch.from_numpy(x[:, None].astype(np.float32))
        self.y = torch.from_numpy((2 * x + 1 + 0.1 * np.sin(7 * x))[:, None].astype(np.float32))
        self.calls = 0

    def loss(self, step):
        rows = torch.from_numpy(self.rng.choice(64, 8, replace=False))
        loss = torch.mean((self.model(self.x[rows]) - self.y[rows]) ** 2)
        return loss * float("nan") if step == self.nan_at else loss

    def validate(self):
        self.calls += 1
        if self.scripted is not None:
            return {"val_score": self.scripted[self.calls - 1]}
        with torch.no_grad():
            return {"val_mse": float(torch.mean((self.model(self.x) - self.y) ** 2))}

    def score(self, row):
        return row["val_score"] if "val_score" in row else -row["val_mse"]


def _fit_line(max_steps=20, eval_every=5, checkpoint=None, scripted=None, nan_at=None,
              max_minutes=1e6, steps_per_epoch=None):
    torch.manual_seed(0)
    model = torch.nn.Linear(1, 1)
    rng = np.random.default_rng(0)
    task = LineTask(model, rng, scripted, nan_at)
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    budget = Budget(max_steps, max_minutes, eval_every, steps_per_epoch)
    result = train_loop(task, model, optimizer, budget, lr=lambda step, elapsed: 0.1, rng=rng,
                        device=torch.device("cpu"), checkpoint=checkpoint, progress=False)
    return model, result


def test_validations_rows_and_the_kept_weights():
    """Rows at 0, every ``eval_every`` steps and at epoch ends; the kept weights are the
    best-scored row's, not the last ones."""
    scores = [0.0, 0.5, 0.9, 0.2, 0.4, 0.3, 0.1]  # rows at steps 0, 4, 5, 8, 10, 12, 14
    model, result = _fit_line(max_steps=14, eval_every=4, scripted=scores, steps_per_epoch=5)
    assert [r["step"] for r in result.history] == [0, 4, 5, 8, 10, 12, 14]
    assert [r["epoch"] for r in result.history] == [0, 1, 1, 2, 2, 3, 3]
    assert result.history[0]["train_loss"] is None and result.history[1]["train_loss"] > 0
    assert result.best["step"] == 5 and result.stopped_by == "steps" and result.steps == 14
    _, to_five = _fit_line(max_steps=5, eval_every=0, scripted=[0.0, 1.0])  # the same steps
    for name, value in model.state_dict().items():
        torch.testing.assert_close(value, to_five.best_state[name], rtol=0, atol=0)
    assert {"train_loss", "lr", "elapsed_s", "val_score"} <= set(result.history[-1])


def test_a_non_finite_loss_stops_before_its_step():
    model, result = _fit_line(max_steps=20, eval_every=5, nan_at=7)
    assert result.stopped_by == "nan-loss" and result.steps == 7
    assert [r["step"] for r in result.history] == [0, 5, 7]  # a last row where it stopped
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_the_wall_clock_ends_the_run():
    _, result = _fit_line(max_steps=1000, max_minutes=0.0)
    assert result.stopped_by == "wall-clock" and result.steps == 0
    assert [r["step"] for r in result.history] == [0]


def test_a_killed_loop_resumes_to_the_same_weights(tmp_path):
    checkpoint = lambda: TrainingCheckpoint(tmp_path, "line", "data", {"lr": 0.1})  # noqa: E731
    whole, whole_result = _fit_line(checkpoint=checkpoint())

    class Killed(Exception):
        pass

    def dying(step):  # killed in the middle of step 13, after the save at step 10
        if step == 13:
            raise Killed
        return real(step)

    torch.manual_seed(0)
    model = torch.nn.Linear(1, 1)
    rng = np.random.default_rng(0)
    task = LineTask(model, rng)
    real, task.loss = task.loss, dying
    with pytest.raises(Killed):
        train_loop(task, model, torch.optim.SGD(model.parameters(), lr=0.1), Budget(20, 1e6, 5),
                   lr=lambda step, elapsed: 0.1, rng=rng, device=torch.device("cpu"),
                   checkpoint=checkpoint(), progress=False)
    resumed, result = _fit_line(checkpoint=checkpoint())
    assert result.resumed_from_step == 10 and whole_result.resumed_from_step is None
    assert [r["step"] for r in result.history] == [0, 5, 10, 15, 20]
    for name, value in whole.state_dict().items():
        torch.testing.assert_close(resumed.state_dict()[name], value, rtol=0, atol=0)
    assert checkpoint().load() is None  # cleared once complete


def test_cosine_lr_follows_steps_or_the_clock():
    assert cosine_lr(0.1, 0, 100, 0.0, 10.0) == pytest.approx(0.1)
    assert cosine_lr(0.1, 50, 100, 0.0, 10.0) == pytest.approx(0.05)
    assert cosine_lr(0.1, 10, 100, 300.0, 10.0) == pytest.approx(0.05)  # half the minutes
    assert cosine_lr(0.1, 10, 100, 300.0, 0.0) == pytest.approx(0.05 * (1 + math.cos(0.1 * math.pi)))
    assert cosine_lr(0.1, 200, 100, 0.0, None) == pytest.approx(0.0, abs=1e-15)


def test_a_missing_model_file_names_its_kind(tmp_path):
    from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor

    with pytest.raises(FileNotFoundError, match="no diffusionnet checkpoint"):
        DiffusionNetDescriptor().load(tmp_path / "missing.safetensors")


def test_diffusionnet_does_not_reach_into_the_triplet_cnn_training():
    code = ("import sys\n"
            "import shapebench.descriptors.diffusionnet.descriptor\n"
            "import shapebench.descriptors.diffusionnet.training\n"
            "assert 'shapebench.descriptors.triplet_cnn.training' not in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True)


# -- bit-identical fits --------------------------------------------------------------------
# Reference values, produced with 558b734's code (before the learning core existed) by
# fitting the descriptors below (one cache shared by the fits; each now gets a fresh one,
# which gives the same digests), one torch thread and one BLAS thread, printing
# ``weights_hash()``, the first 16 hex digits of the SHA-1 of ``compute(test
# shape).tobytes()`` and of :func:`_trajectory` of ``history_``. The same fits through the
# learning core must give the same bytes. The digests depend on the floating-point kernels
# and on numpy's: they are keyed by :func:`_platform`, and on a platform without
# references the test is skipped; new references come from running these fits with
# 558b734's code there, each with a fresh cache, in README's install.
def _platform() -> tuple[str, str, str, str]:
    """torch version, numpy version, machine, torch's CPU capability (``AVX2``...)."""
    return (torch.__version__.split("+")[0], np.__version__, platform.machine(),
            torch.backends.cpu.get_cpu_capability())


DN_SMALL = dict(width=32, n_blocks=2, out_dim=16, k_eig=48, n_wks=32, n_contrastive=256)
TRIPLET_CNN = {
    # the default recipe (cosine rate, grouped batches, batch negatives, signature skip,
    # selection by the validation hit rates): one epoch of 3 batches
    "oriented": dict(n_triplets=320, n_val_triplets=64, n_feature_points=100, epochs=1,
                     eval_every=0),
    # the paper's (constant rate, eq. 10, selection by the validation triplet loss): two
    # epochs of 5 batches, validations every 3 steps and at epoch ends
    "paper": dict(recipe="paper", select_by="val_loss", n_triplets=320, n_val_triplets=64,
                  n_feature_points=100, epochs=2, eval_every=3),
}
DIFFUSIONNET = {
    "contrastive": dict(max_steps=12, eval_every=4),
    "triplet": dict(loss="triplet", n_triplets=1000, n_feature_points=100, batch_triplets=256,
                    max_steps=8, eval_every=4),
    "xyz": dict(input_features="xyz", max_steps=6, eval_every=3),
}
#: platform -> case -> (weights_hash, output digest, trajectory digest), from 558b734's code
#: with one torch thread and one BLAS thread (numpy's matrix products on two BLAS threads
#: sum in another order: the digests of four of these cases then differ, with 558b734's code and
#: the learning core alike, so the check pins both).
REFERENCES = {
    ("2.13.0", "2.4.6", "x86_64", "AVX2"): {
        "triplet_cnn-oriented": ("9e39fe85450b3a201c92a74947e000e096f84c3a", "9334d9ae41f60d01",
                                 "7dee56ccd5d2295a"),
        "triplet_cnn-paper": ("c32e65cf792f524974ba8731fbff038dbe4ca3c3", "abaf3aa3ac2246a3",
                              "8355dcb4edb16bb4"),
        "diffusionnet-contrastive": ("0a0db43e3ce9982381eb3f4d128336e9268398db",
                                     "128dab4f279363bc", "6b322849bceccea8"),
        "diffusionnet-triplet": ("3dd0a78cfd136f03c94167eac79bdb431e874dba",
                                 "6efa774a4c0ebc16", "b14cf2eded06f266"),
        "diffusionnet-xyz": ("a86ffedce4702d61815abb8b830e007aa004712b", "a678a5269fa6d2f6",
                             "a8f1dadb6b5aa50b"),
    },
}
# run settings of every fit: no clock limit that matters (max_minutes=1e9 keeps the cosine
# decay's clock term below float64 resolution), float32, CPU, one thread
RUN = dict(max_minutes=1e9, amp="off", device="cpu", num_threads=1, progress=False)


def _trajectory(history) -> str:
    """Digest of the curves: train loss (NaN for none) and validation metrics, per row."""
    keys = ("train_loss", "val_loss", "val_accuracy", "val_top1", "val_top10", "val_top50")
    rows = [[float("nan") if r.get(k) is None else float(r[k]) for k in keys if k in r]
            for r in history]
    return hashlib.sha1(repr(rows).encode()).hexdigest()[:16]


@pytest.fixture(scope="module")
def humans():
    """3 training, 2 validation and 1 test human of the tiny synthetic set (5 poses)."""
    from shapebench.datasets.synthetic import load_synthetic

    data = load_synthetic(preset="tiny", n_poses=5)
    pick = lambda split: [r for r in data.split(split) if r.group == "human"]  # noqa: E731
    train, val, test = pick("train")[:3], pick("val"), pick("test")
    return ([r.shape for r in train], [r.template_to_vertex for r in train],
            [r.shape for r in val], [r.template_to_vertex for r in val]), test[0].shape


def _check_against_558b734(desc, humans, cache, case):
    """``cache``: a fresh folder (a cache shared with other fits changes what is reused,
    and with it the bytes)."""
    references = REFERENCES.get(_platform())
    if references is None:
        pytest.skip(f"no 558b734 references for platform {_platform()} (recorded on "
                    f"{sorted(REFERENCES)})")
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    data, test_shape = humans
    with threadpool_limits(limits=1):  # numpy's BLAS too: its thread count changes the bytes
        desc.fit(*data, cache=cache)
        out = desc.compute(test_shape)
    got = (desc.weights_hash(), hashlib.sha1(out.tobytes()).hexdigest()[:16],
           _trajectory(desc.history_))
    assert got == references[case]


@pytest.mark.parametrize("case", sorted(TRIPLET_CNN))
def test_triplet_cnn_fits_as_on_558b734(humans, tmp_path, case):
    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    _check_against_558b734(TripletCNNDescriptor(**TRIPLET_CNN[case], **RUN, seed=0), humans,
                           tmp_path / "cache", f"triplet_cnn-{case}")


@pytest.mark.parametrize("case", sorted(DIFFUSIONNET))
def test_diffusionnet_fits_as_on_558b734(humans, tmp_path, case):
    from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor

    _check_against_558b734(DiffusionNetDescriptor(**DN_SMALL, **DIFFUSIONNET[case], **RUN),
                           humans, tmp_path / "cache", f"diffusionnet-{case}")


# -- fit ids -------------------------------------------------------------------------------
def test_fit_ids_of_the_learned_descriptors_are_those_of_558b734():
    """Fits cached under these ids (hours of training) must be found again: the ids hash
    the descriptors' registered class paths, versions and parameters. Printed by
    ``plan_fits`` of this config on 558b734."""
    from shapebench.evaluation.config import config_from_dict
    from shapebench.run.runner import plan_fits

    dn64 = {"width": 64, "n_blocks": 4, "out_dim": 128, "k_eig": 128, "loss": "contrastive",
            "max_minutes": 22.0, "max_steps": 100000, "eval_every": 100, "n_val_shapes": 4,
            "num_threads": 1}  # learned_faust_r's diffusionnet
    config = config_from_dict({
        "datasets": [{"name": "synthetic", "options": {"preset": "tiny"}, "n_pairs": 1}],
        "matchers": [{"name": "nn"}], "seeds": [0, 1],
        "descriptors": [{"name": "triplet_cnn"},
                        {"name": "triplet_cnn", "label": "tcnn paper",
                         "params": {"recipe": "paper", "max_minutes": 30.0}},
                        {"name": "diffusionnet"},
                        {"name": "diffusionnet", "label": "dn64", "params": dn64}]})
    assert [(f.descriptor, f.seed, f.fit_id) for f in plan_fits(config)] == [
        ("triplet_cnn", 0, "triplet_cnn__ecabb9cb8733be08"),
        ("tcnn paper", 0, "triplet_cnn__5f5401ccbe9a62d3"),
        ("diffusionnet", 0, "diffusionnet__93f4ad8bafb5312e"),
        ("dn64", 0, "diffusionnet__47ddd1d326e5584f"),
        ("triplet_cnn", 1, "triplet_cnn__2d1c92c412767994"),
        ("tcnn paper", 1, "triplet_cnn__00cc586e7cf37b19"),
        ("diffusionnet", 1, "diffusionnet__c1dff98aa7d8942a"),
        ("dn64", 1, "diffusionnet__3fab556f60d5a3e4"),
    ]


# -- one fit template ----------------------------------------------------------------------
def test_the_learned_descriptors_fit_through_the_one_template():
    """Neither learned descriptor writes its own ``fit``: both fill the template's hooks."""
    from shapebench.descriptors.diffusionnet import DiffusionNetDescriptor
    from shapebench.descriptors.learning.descriptor import LearnedDescriptor
    from shapebench.descriptors.triplet_cnn import TripletCNNDescriptor

    for cls in (DiffusionNetDescriptor, TripletCNNDescriptor):
        assert "fit" not in vars(cls), cls
        assert cls.fit is LearnedDescriptor.fit
        for hook in ("_fit_data", "_prepare", "_build_model", "_train", "_set_fitted"):
            assert hook in vars(cls), (cls, hook)


def test_the_template_calls_its_hooks_in_order_with_a_seeded_model(tmp_path):
    from shapebench.descriptors.base import DescriptorInfo
    from shapebench.descriptors.learning.descriptor import FitData, LearnedDescriptor
    from shapebench.descriptors.learning.state import TrainingCheckpoint

    calls = []

    class Toy(LearnedDescriptor):
        info = DescriptorInfo(name="toy_learned", version="1", learned=True)

        def __init__(self, width: int = 3, seed: int = 0, device: str = "cpu",
                     num_threads: int | None = None, progress: bool = False) -> None:
            self._store_params(locals())

        def _check_fit_params(self):
            calls.append("check")

        def _fit_data(self, shapes, correspondences, val_shapes, val_correspondences):
            calls.append("data")
            return FitData(shapes[1:], None, shapes[:1], None)

        def _prepare(self, data, cache, timings):
            calls.append("prepare")
            timings["prepare_s"] = 0.0
            return len(data.shapes)

        def _build_model(self, prepared):
            calls.append("model")
            return torch.nn.Linear(prepared, int(self.width))

        def _train(self, model, prepared, checkpoint, timings):
            calls.append("train")
            assert isinstance(checkpoint, TrainingCheckpoint)
            return {"key": checkpoint.key}

        def _set_fitted(self, model, prepared, result, timings, cache):
            calls.append("fitted")
            self.model_, self.history_ = model, []
            self.fit_metadata_ = {"key": result["key"], "timings": dict(timings)}

    from shapebench.geometry.primitives import icosphere

    shapes = [icosphere(1), icosphere(1), icosphere(1)]
    a = Toy().fit(shapes, cache=tmp_path)
    assert calls == ["check", "data", "prepare", "model", "train", "fitted"]
    b = Toy(num_threads=1, progress=True).fit(shapes, cache=tmp_path)
    assert torch.equal(a.model_.weight, b.model_.weight)  # seeded before the model is built
    assert a.fit_metadata_["key"] == b.fit_metadata_["key"]  # runtime settings not in the key
    assert Toy(width=4).fit(shapes, cache=tmp_path).fit_metadata_["key"] != a.fit_metadata_["key"]
    assert set(a.fit_metadata_["timings"]) == {"prepare_s", "fit_total_s"}
    with pytest.raises(TypeError, match="unexpected fit parameters"):
        Toy().fit(shapes, epochs=3)
