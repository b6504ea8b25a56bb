"""Compute kernels chosen by measurement: float32 unless a probe on this machine says otherwise.

Reduced-precision kernels (torch's int8 matrix product ``torch._int_mm``, bf16 autocast)
are fast only on some hardware: on CPUs with AMX/VNNI or on recent GPUs they beat float32,
on an AVX-512 or AVX2 CPU without them they are tens to hundreds of times slower. So the
learned descriptors use float32 by default and switch to int8 / bf16 only when a one-time
probe on *this* machine shows the fast path faster **and** exact enough.

A probe times a small but representative workload both ways, compares the results and
stores the verdict as JSON in the cache directory (``<cache>/kernels/``), keyed by the
machine (CPU model, torch version and CPU capability, or the GPU name) and the workload. The
verdict (timings, error, decision) is returned so callers record it with their results
(``fit_metadata_`` / ``train_info_`` of a learned descriptor).

Example
-------
>>> from shapebench.descriptors.kernels import int8_counts_probe
>>> int8_counts_probe()["use"]                                   # doctest: +SKIP
False
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: Bump when a probe's workload or criterion changes (old verdicts are then ignored).
PROBE_VERSION = 1
#: A fast path must be at least this much faster than float32 to be used.
MIN_SPEEDUP = 1.15


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_key(device: str = "cpu") -> dict[str, str]:
    """What a probe's verdict depends on: the CPU (or GPU) and the torch build."""
    import torch

    key = {"torch": torch.__version__, "device": device}
    if device.startswith("cuda"):
        key["gpu"] = torch.cuda.get_device_name(torch.device(device))
    else:
        key["cpu"] = _cpu_model()
        key["capability"] = str(torch.backends.cpu.get_cpu_capability())
        key["threads"] = str(torch.get_num_threads())
    return key


def _probe_path(name: str, key: dict[str, str]) -> Path | None:
    from shapebench.geometry.cache import default_cache_dir

    root = default_cache_dir()
    if root is None:
        return None
    digest = hashlib.sha256(json.dumps([PROBE_VERSION, name, key], sort_keys=True).encode())
    return root / "kernels" / f"{name}-{digest.hexdigest()[:16]}.json"


def _time(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    out = fn()  # warm-up (allocations, kernel selection)
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    return (time.perf_counter() - t0) / repeats, out


def run_probe(name: str, reference: Callable[[], Any], candidate: Callable[[], Any],
              tolerance: float, device: str = "cpu", repeats: int = 3,
              use_cache: bool = True) -> dict[str, Any]:
    """Time ``candidate`` (fast path) against ``reference`` (float32) once per machine.

    Parameters
    ----------
    name : str
        Workload name (part of the cache key).
    reference, candidate : callables returning a tensor or array
        The float32 path and the reduced-precision path of the same computation.
    tolerance : float
        Largest accepted relative error ``max|cand - ref| / max|ref|``.
    device : str
        ``"cpu"`` or ``"cuda..."`` (part of the key).
    repeats : int
        Timed repetitions after one warm-up.
    use_cache : bool
        Read and write the verdict under ``<cache>/kernels/``.

    Returns
    -------
    dict
        ``name``, ``machine``, ``float32_s``, ``fast_s``, ``speedup`` (float32 time / fast
        time), ``rel_error``, ``tolerance``, ``use`` (faster by ``MIN_SPEEDUP`` and within
        tolerance), ``error`` (why the fast path failed, if it did), ``cached``.
    """
    key = machine_key(device)
    path = _probe_path(name, key) if use_cache else None
    if path is not None and path.is_file():
        try:
            verdict = json.loads(path.read_text())
            verdict["cached"] = True
            return verdict
        except (OSError, ValueError) as exc:
            logger.warning("ignoring unreadable kernel probe %s: %s", path, exc)
    verdict: dict[str, Any] = {"name": name, "machine": key, "tolerance": float(tolerance),
                               "min_speedup": MIN_SPEEDUP, "error": None}
    ref_s, ref = _time(reference, repeats)
    verdict["float32_s"] = ref_s
    try:
        fast_s, out = _time(candidate, repeats)
    except (RuntimeError, NotImplementedError) as exc:  # no such kernel in this build
        verdict.update(fast_s=None, speedup=0.0, rel_error=None, use=False, error=str(exc))
    else:
        ref_np = _to_numpy(ref)
        err = float(np.max(np.abs(_to_numpy(out) - ref_np)) / max(np.max(np.abs(ref_np)), 1e-30))
        speedup = ref_s / max(fast_s, 1e-12)
        verdict.update(fast_s=fast_s, speedup=speedup, rel_error=err,
                       use=bool(speedup >= MIN_SPEEDUP and err <= tolerance))
    logger.info("kernel probe %s: float32 %.4f s, fast %s s, speedup %.2f, error %s -> %s",
                name, ref_s, verdict["fast_s"], verdict["speedup"], verdict["rel_error"],
                "fast path" if verdict["use"] else "float32")
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(verdict, indent=1))
            os.replace(tmp, path)
        except OSError as exc:
            logger.warning("could not store kernel probe %s: %s", path, exc)
    verdict["cached"] = False
    return verdict


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().float().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


# -- the probes the descriptors use ---------------------------------------------------
def count_workload(b: int = 64, n: int = 1024, c: int = 512, density: float = 0.05,
                   seed: int = 0):
    """Mask and one-hot int8 tensors shaped like one block of ``features._count_matmul``."""
    import torch

    rng = np.random.default_rng(seed)
    mask = torch.from_numpy((rng.random((b, n)) < density).astype(np.int8))
    onehot = np.zeros((n, c), dtype=np.int8)
    onehot[np.arange(n), rng.integers(0, c, n)] = 1
    return mask, torch.from_numpy(onehot)


@cache
def int8_counts_probe(use_cache: bool = True) -> dict[str, Any]:
    """Is ``torch._int_mm`` faster than float32 for exact region counts on this CPU?

    Workload: a (64, 1024) 0/1 mask times a (1024, 512) one-hot matrix (a scaled-down
    block of the triplet-CNN histograms). Exactness is required (tolerance 0): counts are
    integers.
    """
    import torch

    mask, onehot = count_workload()
    mask_f, onehot_f = mask.float(), onehot.float()
    if not hasattr(torch, "_int_mm"):
        return {"name": "int8_counts", "use": False, "error": "torch has no _int_mm",
                "cached": False}
    return run_probe("int8_counts", lambda: mask_f @ onehot_f,
                     lambda: torch._int_mm(mask, onehot), tolerance=0.0, repeats=2,
                     use_cache=use_cache)


def autocast_probe(name: str, module, inputs, device: str = "cpu", tolerance: float = 3e-2,
                   use_cache: bool = True) -> dict[str, Any]:
    """Is a bf16-autocast training step of ``module`` faster than float32 here?

    Times forward + backward of ``module(*inputs).sum()`` both ways; the error is that of
    the forward output (bf16 keeps ~3 significant digits, so the default tolerance is 3%).

    Parameters
    ----------
    name : str
        Workload name, which should encode the architecture and batch shape.
    module : torch.nn.Module
    inputs : tuple of tensors
    device : str
    """
    import torch

    dev = torch.device(device)
    module = module.to(dev)
    inputs = tuple(x.to(dev) for x in inputs)

    def step(enabled: bool):
        module.zero_grad(set_to_none=True)
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=enabled):
            out = module(*inputs)
        out.float().sum().backward()
        return out.detach().float()

    return run_probe(f"bf16_{name}", lambda: step(False), lambda: step(True),
                     tolerance=tolerance, device=str(dev), use_cache=use_cache)
