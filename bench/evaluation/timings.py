"""Per-stage timings of a cell, with shared per-shape work reported as its own stage."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from shapebench.descriptors.cuda_timer import CudaTimer
from shapebench.geometry.cache import computed_log

#: The ``device`` of CPU-time rows: this process's CPU seconds (all its threads) in a
#: stage, beside its wall clock (``cpu-wall``). On a loaded machine the wall clock grows
#: with the load and the CPU time does not: compare runs on a shared machine by it.
CPU_TIME = "cpu-time"


@dataclass
class Timings:
    """Accumulates (stage, seconds, device) rows; CUDA events when a GPU is in use.

    Work shared between cells (cache misses: spectra, geodesic rows, descriptor
    outputs of a shape) is not charged to the stage that happened to trigger it: its
    time is subtracted from that stage's CPU wall time and reported by :meth:`shared_rows`
    as a ``shared:<kind>`` stage of its own, one row per shape (column ``shape``).
    """

    rows: list[dict] = field(default_factory=list)
    _log_start: int = field(default_factory=lambda: len(computed_log()))

    def shared_rows(self) -> list[dict]:
        """Per-shape rows of the shared work this cell computed (and forget it)."""
        log = computed_log()
        rows = []
        for entry in log[self._log_start:]:
            stage = "shared:" + entry["kind"].split("/")[0]
            rows.append({"stage": stage, "seconds": entry["seconds"], "device": "cpu-wall",
                         "shape": entry["hash"]})
            if "cpu_seconds" in entry:
                rows.append({"stage": stage, "seconds": entry["cpu_seconds"],
                             "device": CPU_TIME, "shape": entry["hash"]})
        del log[self._log_start:]
        return rows

    @contextlib.contextmanager
    def stage(self, name: str, cuda: bool = False) -> Iterator[None]:
        log = computed_log()
        n_before = len(log)
        timer = CudaTimer(cuda)
        timer.start()
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            if cuda:
                import torch  # heavy optional dependency: only when a CUDA descriptor runs

                self.rows.append({"stage": name, "seconds": timer.stop() / 1e3,
                                  "device": f"cuda:{torch.cuda.get_device_name(0)}"})
            shared = sum(entry["seconds"] for entry in log[n_before:])
            shared_cpu = sum(entry.get("cpu_seconds", 0.0) for entry in log[n_before:])
            self.rows.append({"stage": name, "seconds": max(0.0, time.perf_counter() - t0 - shared),
                              "device": "cpu-wall"})
            self.rows.append({"stage": name, "device": CPU_TIME,
                              "seconds": max(0.0, time.process_time() - c0 - shared_cpu)})


def fit_timing_rows(fit_info: dict) -> list[dict]:
    """``timings`` rows of a learned descriptor's fit (its ``fit.json``).

    Stage ``descriptor_fit``: the fit's wall seconds (device ``cpu-wall``) and, for a fit
    that trained on a GPU, the CUDA-event time of its training steps
    (``metadata.timings.train_step_cuda_ms``) on device ``cuda:<GPU name>``, the same
    pairing of a wall row and a CUDA row as :meth:`Timings.stage` writes.
    """
    rows = [{"stage": "descriptor_fit", "seconds": float(fit_info["seconds"]),
             "device": "cpu-wall"}]
    if fit_info.get("cpu_seconds") is not None:
        rows.append({"stage": "descriptor_fit", "seconds": float(fit_info["cpu_seconds"]),
                     "device": CPU_TIME})
    meta = fit_info.get("metadata") or {}
    fit_timings = meta.get("timings") or {}
    cuda_ms = fit_timings.get("train_step_cuda_ms")
    if cuda_ms is not None:
        gpu = fit_timings.get("train_device_name") or meta.get("device_name") or "cuda"
        rows.append({"stage": "descriptor_fit", "seconds": float(cuda_ms) / 1e3,
                     "device": f"cuda:{gpu}"})
    return rows


def uses_cuda(component) -> bool:
    """Whether a descriptor (or method) asks for a CUDA device that is available."""
    device = getattr(component, "device", None)
    if device is None or not isinstance(device, str):
        return False
    try:
        import torch  # heavy optional dependency: only for components with a device
    except ImportError:
        return False
    return torch.cuda.is_available() and (device in ("auto", "cuda") or device.startswith("cuda:"))
