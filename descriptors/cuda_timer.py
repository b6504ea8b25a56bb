"""GPU time on CUDA events: the one CUDA timer of the package.

Wall-clock time (``time.perf_counter``) of a GPU computation measures only the launch of
its kernels; :class:`CudaTimer` records CUDA events around it and waits for the device,
so the milliseconds it reports are the GPU's own. Off CUDA it does nothing (and never
imports torch), so callers use it unconditionally::

    timer = CudaTimer(device.type == "cuda")
    timer.start()
    ...                       # GPU work
    ms = timer.stop()         # this interval; timer.ms sums all intervals
"""

from __future__ import annotations

from typing import Any


class CudaTimer:
    """Milliseconds of GPU time between :meth:`start` and :meth:`stop`, summed over intervals.

    Parameters
    ----------
    enabled : bool
        Time on CUDA events (the caller runs on a CUDA device); when false every call is a
        no-op and :attr:`ms` stays 0.

    Attributes
    ----------
    ms : float
        Total GPU milliseconds of the intervals stopped so far.
    """

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = bool(enabled)
        self.ms = 0.0
        self._start: Any = None

    def start(self) -> None:
        """Record the start event of an interval on the current CUDA stream."""
        if not self.enabled:
            return
        import torch

        self._start = torch.cuda.Event(enable_timing=True)
        self._start.record()

    def stop(self) -> float:
        """Record the end event, wait for the device; the interval's milliseconds (added to
        :attr:`ms`), or 0 when disabled or not started."""
        if not self.enabled or self._start is None:
            return 0.0
        import torch

        end = torch.cuda.Event(enable_timing=True)
        end.record()
        torch.cuda.synchronize()
        elapsed = float(self._start.elapsed_time(end))
        self._start = None
        self.ms += elapsed
        return elapsed
