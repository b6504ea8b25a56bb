"""Where a fit runs: the torch device, bf16 autocast, and the probe that decides it."""

from __future__ import annotations

import platform
from collections.abc import Callable
from typing import Any

import torch

AMP_MODES = ("auto", "off", "bf16")


def select_device(device: str = "auto") -> torch.device:
    """``"auto"`` -> CUDA if available, else CPU; otherwise ``torch.device(device)``."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device='cuda' asked for, but CUDA is not available")
    return dev


def device_name(device: torch.device) -> str:
    """The GPU's name, or ``"cpu (<processor>, <n> threads)"``."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def resolve_amp(amp: str, device: torch.device, probe: dict | None = None) -> str:
    """The autocast mode to use: ``"off"`` (float32) or ``"bf16"``.

    ``"auto"`` means bf16 only where ``probe`` (a verdict of
    :func:`shapebench.descriptors.kernels.autocast_probe` for this workload on this machine)
    found it faster and close enough to float32; without a probe, float32. bf16 autocast
    trains ~2x faster on CPUs with AMX and on recent GPUs, and can be slower elsewhere.
    """
    if amp not in AMP_MODES:
        raise ValueError(f"amp must be 'auto', 'off' or 'bf16', got {amp!r}")
    if amp != "auto":
        return amp
    return "bf16" if probe is not None and probe.get("use") else "off"


def training_amp(amp: str, device: torch.device, probe: Callable[[], dict[str, Any]]
                 ) -> tuple[str, dict[str, Any] | None]:
    """The autocast mode of a training and the probe verdict behind it.

    ``probe()`` (a cached one-time timing of one training step of the descriptor's network,
    :func:`~shapebench.descriptors.kernels.autocast_probe`) runs only for ``amp="auto"``.

    Returns
    -------
    (mode, verdict) : ``"off"`` or ``"bf16"``, and the probe's verdict (None when not run)
    """
    verdict = probe() if amp == "auto" else None
    return resolve_amp(amp, device, verdict), verdict


def autocast(device: torch.device, amp: str):
    """bf16 autocast on ``device`` when ``amp == "bf16"``, else a no-op context."""
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp == "bf16")
