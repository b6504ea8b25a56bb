"""CPU seconds beside the wall clock in every timing row (issue 27: comparable on a loaded machine)."""

from __future__ import annotations

import time

import numpy as np

from shapebench.evaluation.timings import CPU_TIME, Timings, fit_timing_rows
from shapebench.geometry.cache import Cache


def _spin(seconds: float) -> None:
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


def test_stage_and_shared_rows_carry_cpu_seconds(tmp_path):
    timings = Timings()
    cache = Cache(tmp_path)

    def compute():
        _spin(0.05)
        return {"x": np.zeros(3)}

    with timings.stage("metrics"):
        _spin(0.05)
        cache.get_or_compute("spectrum", "h1", {}, 1, compute)
        time.sleep(0.1)  # wall, not CPU
    rows = {(r["stage"], r["device"]): r["seconds"] for r in timings.rows}
    assert rows[("metrics", "cpu-wall")] >= 0.15
    assert 0.03 <= rows[("metrics", CPU_TIME)] < 0.09  # its own CPU, the shared part taken out
    shared = timings.shared_rows()
    assert [(r["stage"], r["device"], r["shape"]) for r in shared] == [
        ("shared:spectrum", "cpu-wall", "h1"), ("shared:spectrum", CPU_TIME, "h1")]
    assert shared[1]["seconds"] >= 0.04


def test_fit_rows_carry_cpu_seconds_when_recorded():
    assert fit_timing_rows({"seconds": 3.0, "cpu_seconds": 2.5}) == [
        {"stage": "descriptor_fit", "seconds": 3.0, "device": "cpu-wall"},
        {"stage": "descriptor_fit", "seconds": 2.5, "device": CPU_TIME}]
