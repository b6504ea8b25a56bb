"""The one CUDA timer: a no-op off CUDA, GPU milliseconds summed over intervals on CUDA."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from shapebench.descriptors.cuda_timer import CudaTimer


def test_disabled_timer_is_a_no_op_and_imports_no_torch():
    code = ("import sys\nfrom shapebench.descriptors.cuda_timer import CudaTimer\n"
            "t = CudaTimer(False); t.start(); assert t.stop() == 0.0 and t.ms == 0.0\n"
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


class _ClockEvent:
    """A stand-in for ``torch.cuda.Event``: records ``time.perf_counter`` (a known clock)."""

    synchronized = 0

    def __init__(self, enable_timing: bool = False) -> None:
        assert enable_timing
        self.t: float | None = None

    def record(self) -> None:
        self.t = time.perf_counter()

    def elapsed_time(self, end: _ClockEvent) -> float:
        assert _ClockEvent.synchronized, "elapsed_time read before torch.cuda.synchronize()"
        return (end.t - self.t) * 1e3


def test_intervals_are_summed_between_start_and_stop(monkeypatch):
    torch = pytest.importorskip("torch")

    def synchronize() -> None:
        _ClockEvent.synchronized += 1

    monkeypatch.setattr(torch.cuda, "Event", _ClockEvent)
    monkeypatch.setattr(torch.cuda, "synchronize", synchronize)
    timer = CudaTimer(True)
    assert timer.stop() == 0.0  # never started
    intervals = []
    for pause in (0.02, 0.05):
        t0 = time.perf_counter()
        timer.start()
        time.sleep(pause)
        intervals.append(timer.stop())
        wall = (time.perf_counter() - t0) * 1e3
        assert pause * 1e3 <= intervals[-1] <= wall  # only the time inside the interval
        time.sleep(0.03)  # between intervals: not counted
    assert timer.ms == pytest.approx(sum(intervals))
    assert _ClockEvent.synchronized == 2


def test_real_cuda_time_is_within_the_wall_time():
    torch = pytest.importorskip("torch")
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    x = torch.randn(2048, 2048, device="cuda")
    torch.cuda.synchronize()
    timer = CudaTimer(True)
    t0 = time.perf_counter()
    timer.start()
    for _ in range(20):
        x = x @ x / 2048.0
    ms = timer.stop()
    wall = (time.perf_counter() - t0) * 1e3
    assert 0.0 < ms <= wall * 1.01
