"""Fits trained to the end: the convergence rule, the loop stopping on it, and the
geodesic validation metric against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse import csgraph

from shapebench.descriptors.learning.convergence import (
    Convergence,
    plateaued,
    relative_change,
)


# -- the rule ------------------------------------------------------------------------------
def test_relative_change_is_the_running_best_over_the_window():
    steps = [0, 100, 200, 300, 400, 500]
    values = [10.0, 5.0, 4.0, 4.5, 3.9, 3.96]
    # before step 400 (= 0.8 * 500) the best is 4.0 (rows 0-400 include 400: 3.9)
    assert relative_change(steps, values, 0.2) == pytest.approx(0.0)
    # window 0.5: before step 250 the best is 4.0; now 3.9
    assert relative_change(steps, values, 0.5) == pytest.approx((4.0 - 3.9) / 4.0)
    # higher is better: the sign flips
    assert relative_change([0, 10], [0.5, 0.6], 0.5, lower_is_better=False) == \
        pytest.approx(0.2)
    assert relative_change([10], [1.0], 0.2) is None  # nothing before the window
    assert relative_change([0, 10, 20], [np.nan, np.nan, 1.0], 0.2) is None


def test_an_exponential_curve_plateaus_where_its_slope_says():
    """e(s) = 1 + exp(-s / 400): the running best improves by (e(0.8 s) - e(s)) / e(0.8 s)
    over the window, which drops under 0.5 % between s = 2400 and s = 2500."""
    rule = Convergence(metric="m")
    steps = np.arange(0, 4001, 100)
    values = 1.0 + np.exp(-steps / 400.0)
    first = next(int(s) for i, s in enumerate(steps)
                 if plateaued(steps[: i + 1], values[: i + 1], rule))
    expected = next(int(s) for s in steps if s and (
        (1 + np.exp(-0.8 * s / 400)) - (1 + np.exp(-s / 400))) / (1 + np.exp(-0.8 * s / 400))
        < 0.005 and s >= 1000)  # the exact threshold, rows at multiples of 100
    assert first == expected
    assert first == 2500


def test_a_straight_descent_never_plateaus_and_a_flat_curve_does():
    rule = Convergence(metric="m")
    steps = np.arange(0, 5001, 100)
    assert not any(plateaued(steps[: i + 1], 10.0 - 0.001 * steps[: i + 1], rule)
                   for i in range(len(steps)))
    assert plateaued(steps[:41], np.full(41, 2.0), rule)
    # a worse last row does not hide a plateau: the rule follows the running best
    assert plateaued(steps[:41], np.r_[np.full(40, 2.0), 2.5], rule)


def test_the_window_needs_rows_and_starts_after_a_decay():
    rule = Convergence(metric="m", min_rows=3)
    # a flat curve, but only two rows inside the last 20 %
    assert not plateaued([0, 400, 450, 500], [1.0, 1.0, 1.0, 1.0], rule)
    assert plateaued([0, 100, 200, 300, 400, 450, 480, 500], [1.0] * 8, rule)
    # after a decay at step 450 the window [400, 500] starts before it
    assert not plateaued([0, 100, 200, 300, 400, 450, 480, 500], [1.0] * 8, rule,
                         since_step=450)
    with pytest.raises(ValueError, match="window"):
        Convergence(window=1.0)


# -- the loop stopping on it ----------------------------------------------------------------
torch = pytest.importorskip("torch")


class _Scripted:
    """A one-parameter task whose validation curve is a function of the step."""

    def __init__(self, curve):
        from shapebench.descriptors.learning.loop import TrainingTask

        class Task(TrainingTask):
            def __init__(inner, model):
                inner.model, inner.step = model, 0

            def loss(inner, step):
                inner.step = step + 1
                return (inner.model.weight ** 2).sum()

            def validate(inner):
                return {"val_geo_error": float(curve(inner.step))}

            def score(inner, row):
                return -row["val_geo_error"]

        self.model = torch.nn.Linear(1, 1, bias=False)
        self.task = Task(self.model)


def _run(curve, max_steps=100_000, eval_every=50, rule=None, max_minutes=1e9):
    from shapebench.descriptors.learning.loop import Budget, train_loop

    run = _Scripted(curve)
    opt = torch.optim.SGD(run.model.parameters(), lr=1.0)
    seen = []

    def record(row):
        seen.append((row["step"], opt.param_groups[0]["lr"]))

    budget = Budget(max_steps, max_minutes, eval_every, convergence=rule or Convergence())
    result = train_loop(run.task, run.model, opt, budget, lr=lambda step, elapsed: 1.0,
                        rng=np.random.default_rng(0), device=torch.device("cpu"),
                        progress=False, on_validation=record)
    return result, seen


def test_a_plateau_lowers_the_rate_twice_then_stops_the_run():
    """A curve that flattens at 1 + exp(-s/400): decays at the first plateaus, and the
    run stops (converged) at the plateau after the second decay, long before max_steps."""
    result, seen = _run(lambda s: 1.0 + np.exp(-s / 400.0))
    assert result.converged is True and result.stopped_by == "converged"
    d1, d2 = result.lr_decay_steps
    assert d1 == 2500 and d1 < d2 and d2 >= 1.25 * d1  # the next window starts after the decay
    assert result.steps >= 1.25 * d2 and result.steps < 100_000
    assert result.history[-1]["step"] == result.steps
    # the learning rate of the steps after each decay
    lr_after = {step: lr for step, lr in seen}
    assert lr_after[d1 + 50] == pytest.approx(0.1) and lr_after[d2 + 50] == pytest.approx(0.01)
    assert result.final_change < 0.005
    assert all("load_1m" in row for row in result.history)


def test_a_run_that_keeps_improving_is_not_converged():
    result, _ = _run(lambda s: 10.0 - 0.001 * s, max_steps=3000)
    assert result.converged is False and result.stopped_by == "steps"
    assert result.lr_decay_steps == [] and result.final_change > 0.005


# -- the geodesic validation metric --------------------------------------------------------
def _reference_error(shapes, t2v, points, descs):
    """Independent: Dijkstra on the edge graph with scipy, brute-force nearest neighbours
    in float64, distances over sqrt(area)."""
    errors = []
    for a in range(len(shapes)):
        for b in range(len(shapes)):
            if a == b:
                continue
            shape = shapes[b]
            f = shape.faces
            edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
            length = np.linalg.norm(shape.vertices[edges[:, 0]] - shape.vertices[edges[:, 1]],
                                    axis=1)
            graph = sp.coo_matrix((length, (edges[:, 0], edges[:, 1])),
                                  shape=(shape.n_vertices,) * 2).tocsr()
            truth = t2v[b][points]
            dist = csgraph.dijkstra(graph, directed=False, indices=truth)
            q = descs[a][t2v[a][points]].astype(np.float64)
            d2 = ((q[:, None, :] - descs[b][None].astype(np.float64)) ** 2).sum(-1)
            mapped = d2.argmin(1)
            v, faces = shape.vertices, shape.faces
            area = 0.5 * np.linalg.norm(np.cross(v[faces[:, 1]] - v[faces[:, 0]],
                                                 v[faces[:, 2]] - v[faces[:, 0]]), axis=1).sum()
            errors.append(dist[np.arange(points.size), mapped] / np.sqrt(area))
    return float(np.mean(np.concatenate(errors)))


def test_geodesic_validation_equals_an_independent_dijkstra():
    from shapebench.datasets.synthetic import load_synthetic
    from shapebench.descriptors.learning.validation import GeodesicValidation
    from shapebench.descriptors.spectral import WKS

    data = load_synthetic(preset="tiny")
    records = [r for r in data.split("test") if r.group == "human"][:3]
    shapes = [r.shape for r in records]
    t2v = [r.template_to_vertex for r in records]
    metric = GeodesicValidation(shapes, t2v, n_points=80, seed=3, method="dijkstra")
    assert metric.points_.size == 80 and metric.solver_.startswith("dijkstra")
    descs = [WKS().compute(s) for s in shapes]
    got = metric(descs)["val_geo_error"]
    assert got == pytest.approx(_reference_error(shapes, t2v, metric.points_, descs), rel=1e-5)
    # perfect descriptors (the template index itself) give zero error
    perfect = []  # each vertex described by the template point it is (-1e6: none)
    for s, t in zip(shapes, t2v, strict=True):
        assert np.unique(t[t >= 0]).size == np.count_nonzero(t >= 0)  # one-to-one here
        x = np.full((s.n_vertices, 1), -1e6, dtype=np.float32)
        x[t[t >= 0], 0] = np.flatnonzero(t >= 0)
        perfect.append(x)
    assert metric(perfect)["val_geo_error"] == 0.0
    with pytest.raises(ValueError, match="descriptors of 3 shapes"):
        metric(descs[:2])


def test_the_ceiling_of_a_converging_run_is_cpu_time_not_the_wall_clock(monkeypatch):
    """Load stretches the wall clock, not the CPU seconds: a converging run whose wall
    clock passed ``max_minutes`` goes on; one whose CPU time did stops, not converged."""
    import time as real_time

    from shapebench.descriptors.learning import loop

    class Clock:  # wall time runs 1000x faster than the CPU time
        def __init__(self):
            self.t = 0.0

        def perf_counter(self):
            self.t += 10.0
            return self.t

        def process_time(self):
            return self.t / 1000.0

        def __getattr__(self, name):
            return getattr(real_time, name)

    monkeypatch.setattr(loop, "time", Clock())
    # 400 steps: the wall clock passes 30 s (the ceiling) long before the CPU time does
    result, _ = _run(lambda s: 10.0 - 0.001 * s, max_steps=400, max_minutes=0.5)
    assert result.stopped_by == "steps" and result.steps == 400
    assert result.elapsed_s > 60 * 0.5 > result.cpu_s
    # no step budget: the CPU time reaches the ceiling and ends the run, not converged
    result, _ = _run(lambda s: 10.0 - 0.001 * s, max_minutes=0.5)
    assert result.stopped_by == "cpu-time" and result.converged is False
    assert result.cpu_s > 60 * 0.5
