"""The built-in metrics (registry wrappers) against references: a brute-force CMC loop and an
analytic geodesic-error case; what they yield is what the report's columns name."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
import pytest

from shapebench.evaluation.metrics import (
    DEFAULT_METRICS,
    Metric,
    get_metric_class,
    make_metric,
    report_columns,
)
from shapebench.evaluation.pair import PairCorrespondence
from shapebench.evaluation.timings import Timings


@dataclass
class LinePair:
    """A stand-in for :class:`shapebench.evaluation.pair.Pair`: target vertices on a line,
    geodesic |i - j|."""

    ground_truth: np.ndarray
    da: np.ndarray | None = None
    db: np.ndarray | None = None
    n_target: int = 5
    symmetric_targets: np.ndarray | None = None
    timings: Timings = field(default_factory=Timings)

    def __post_init__(self) -> None:
        self.queries = np.arange(len(self.ground_truth))
        self.target = SimpleNamespace(shape=SimpleNamespace(n_vertices=self.n_target))

    def descriptors(self):
        return self.da, self.db

    def geodesic_rows(self, sources):
        sources = np.asarray(sources)
        return np.abs(sources[:, None] - np.arange(self.n_target)[None, :]).astype(np.float32), "line"

    def normalisers(self):
        return {"sqrt_area": 2.0, "geodesic_diameter": float(self.n_target - 1)}

    def ensure_geodesic_rows(self, sources):
        self.__dict__.setdefault("ensured", []).append(np.asarray(sources).tolist())
        return True


def test_geodesic_error_metric_on_an_analytic_case():
    gt = np.array([[0, 0], [1, 1], [2, 2], [3, 3]])
    pair = LinePair(gt)
    metric = make_metric("geodesic_error")
    rows = metric.update(pair, PairCorrespondence(np.arange(4), np.array([0, 1, 4, 3])))
    per_pair = {r["metric"]: r["value"] for r in rows}
    # one match off by 2 of 4 vertices: 2/2 = 1 in sqrt-area units, 2/4 = 0.5 in diameters
    assert per_pair["mean_error/sqrt_area"] == pytest.approx(1 / 4)
    assert per_pair["mean_error/geodesic_diameter"] == pytest.approx(0.5 / 4)
    assert per_pair["correct@0.25/geodesic_diameter"] == pytest.approx(3 / 4)
    scores = {(s["metric"], s["normalization"]): s for s in metric.compute()["scores"]}
    assert scores[("correct@0.3", "geodesic_diameter")]["value"] == pytest.approx(3 / 4)
    assert scores[("correct@0.05", "sqrt_area")]["value"] == pytest.approx(3 / 4)
    assert scores[("mean_error", "geodesic_diameter")]["value"] == pytest.approx(0.125)
    assert scores[("mean_error", "geodesic_diameter")]["geodesic_solver"] == "line"
    assert scores[("mean_error", "sqrt_area")]["n"] == 4
    assert not any(m.startswith("sym_") for m, _ in scores)  # no symmetric map given


def test_cmc_metric_equals_a_brute_force_loop():
    rng = np.random.default_rng(3)
    da, db = rng.normal(size=(30, 4)), rng.normal(size=(40, 4))
    gt = np.stack([np.arange(30), rng.permutation(40)[:30]], axis=1)
    metric = make_metric("cmc", {"cmc_max_rank": 40, "unrelated": 1})
    metric.update(LinePair(gt, da, db, n_target=40), None)
    ranks = []
    for i, j in gt:
        d = np.linalg.norm(db - da[i], axis=1)
        ranks.append(1 + int(np.sum(d < d[j])))
    ranks = np.array(ranks)
    out = metric.compute()
    scores = {s["metric"]: s["value"] for s in out["scores"]}
    for k in (1, 10, 50):
        assert scores[f"cmc@{k}"] == pytest.approx(np.mean(ranks <= k))
    curve = [r["y"] for r in out["curves"] if r["curve"] == "cmc"]
    assert len(curve) == 40 and curve[-1] == pytest.approx(1.0)
    assert curve[9] == pytest.approx(np.mean(ranks <= 10))


def test_report_columns_come_from_the_metrics():
    assert DEFAULT_METRICS == ("cmc", "roc", "geodesic_error")
    descriptor = report_columns("descriptor")
    assert [c.metric for c in descriptor[:5]] == ["cmc@1", "cmc@10", "cmc@50", "roc_auc", "roc_eer"]
    assert [c.higher_is_better for c in descriptor[:5]] == [True, True, True, True, False]
    match = {c.metric: c for c in report_columns("match")}
    assert match["mean_error"].higher_is_better is False and match["mean_error"].unit == ""
    assert match["correct@0.25"].unit == "%" and match["correct@0.25"].normalization == "geodesic_diameter"
    for name in DEFAULT_METRICS:  # every column is a score the metric computes
        assert get_metric_class(name).info.columns


def test_warm_caches_the_rows_update_reads_and_accumulates_nothing():
    """``GeodesicError.warm`` and ``SymmetryFlips.warm`` (what a map shard runs) ask for
    the rows ``update`` reads, at the matched queries' true and mirrored targets, without
    reading them or adding the pair to the metric; a metric without its own ``warm``
    runs ``update``."""
    gt = np.array([[0, 0], [1, 1], [2, 2], [3, 3]])
    pair = LinePair(gt, symmetric_targets=np.array([3, 2, 1, 0]))
    matched = PairCorrespondence(np.array([0, 2, 3]), np.array([0, 4, 3]))
    for name in ("geodesic_error", "symmetry_flips"):
        pair.ensured = []
        metric = make_metric(name)
        metric.warm(pair, matched)
        assert pair.ensured == [[0, 2, 3], [3, 1, 0]]  # the rows' sources, true then mirrored
        assert not (metric.compute() or {}).get("scores")  # nothing accumulated
    pair.ensured = []
    make_metric("symmetry_flips").warm(LinePair(gt), matched)  # no mirror: nothing to read
    seen = []

    class Plain(Metric):
        def update(self, pair, correspondence):
            seen.append(correspondence)
            return []

    Plain().warm(pair, matched)
    assert seen == [matched]
