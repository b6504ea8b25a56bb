"""Training helpers of the triplet CNN: the learning-rate schedule, the training loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from shapebench.descriptors.triplet_cnn.network import TripletNetwork  # noqa: E402
from shapebench.descriptors.triplet_cnn.training import (  # noqa: E402
    TrainConfig,
    scheduled_lr,
    train,
)


def test_constant_schedule_is_the_papers_rate():
    config = TrainConfig(lr=0.01)
    assert {scheduled_lr(config, s, 100, 0.0) for s in (0, 50, 99)} == {0.01}


def test_cosine_schedule_follows_steps_or_wall_clock_whichever_is_further():
    config = TrainConfig(lr=0.02, lr_schedule="cosine", max_minutes=10.0)
    assert scheduled_lr(config, 0, 100, 0.0) == pytest.approx(0.02)
    assert scheduled_lr(config, 50, 100, 0.0) == pytest.approx(0.01)
    assert scheduled_lr(config, 25, 100, 0.0) == pytest.approx(0.01 * (1 + math.cos(math.pi / 4)))
    # 5 of 10 minutes used but only 10% of the steps: the clock decides
    assert scheduled_lr(config, 10, 100, 300.0) == pytest.approx(0.01)
    assert scheduled_lr(config, 100, 100, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert scheduled_lr(config, 10, 100, 10_000.0) == pytest.approx(0.0, abs=1e-12)


def test_training_records_the_rate_it_used_and_refuses_unknown_schedules():
    rng = np.random.default_rng(0)
    bank = rng.standard_normal((40, 64, 64)).astype(np.float16)
    index = rng.integers(0, 40, size=(256, 3))
    config = TrainConfig(epochs=2, batch_size=64, eval_every=0, lr_schedule="cosine",
                         max_minutes=60.0, device="cpu", amp="off", progress=False)
    result = train(TripletNetwork(), bank, index, bank, index[:64], config)
    lrs = [row["lr"] for row in result.history]
    assert lrs[0] == pytest.approx(0.01)  # before any step
    assert lrs[1] == pytest.approx(0.01 * 0.5 * (1 + math.cos(math.pi * 3 / 8)), rel=1e-3)
    assert lrs[-1] < lrs[1]
    with pytest.raises(ValueError, match="lr_schedule"):
        train(TripletNetwork(), bank, index, None, None,
              TrainConfig(lr_schedule="step", device="cpu", progress=False))


def test_expected_steps_follow_the_pace_or_the_step_budget():
    """The progress bars' total: the step budget, or where the clock will stop the run."""
    from shapebench.descriptors.training_state import expected_steps

    assert expected_steps(1000, 10.0, 0, 0.0) == 1000  # nothing measured yet
    assert expected_steps(1000, 10.0, 50, 60.0) == 500  # 50 steps a minute, 10 minutes
    assert expected_steps(100, 10.0, 50, 60.0) == 100  # the step budget ends first
    assert expected_steps(1000, None, 50, 60.0) == 1000  # no clock limit
    assert expected_steps(1000, 1.0, 80, 70.0) == 80  # past the clock: never below `step`


def test_grouped_order_makes_full_batches_of_one_group_each():
    from shapebench.descriptors.triplet_cnn.training import grouped_batches, grouped_order

    groups = np.repeat([0, 1, 2, 3], [10, 7, 3, 12])  # group 2 is smaller than a batch
    order = grouped_order(groups, 4, np.random.default_rng(0))
    assert order.size == 4 * (10 // 4 + 7 // 4 + 12 // 4) == 4 * grouped_batches(groups, 4)
    assert np.unique(order).size == order.size  # no row twice
    batches = order.reshape(-1, 4)
    assert all(np.unique(groups[batch]).size == 1 for batch in batches)
    assert set(groups[batches[:, 0]]) == {0, 1, 3}
    assert not np.array_equal(order, grouped_order(groups, 4, np.random.default_rng(1)))
    with pytest.raises(ValueError, match="full batch"):
        grouped_order(np.arange(3), 4, np.random.default_rng(0))
