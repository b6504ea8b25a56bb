"""What a run records of the machine and the installed packages (``run.json``, and
``shapebench info``)."""

from __future__ import annotations

import importlib.metadata as md
import platform
import sys

from shapebench._version import __version__

PACKAGES = ("numpy", "scipy", "torch", "pymeshlab", "potpourri3d", "robust-laplacian",
            "numba", "pandas", "matplotlib", "scikit-learn")


def package_versions(names: tuple[str, ...] = PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution (``None`` when missing)."""
    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = md.version(name)
        except md.PackageNotFoundError:
            versions[name] = None
    return versions


def torch_devices() -> dict[str, object]:
    """Which torch devices exist (imports torch)."""
    try:
        import torch
    except ImportError:
        return {"torch": False}
    info: dict[str, object] = {"torch": True, "cuda": torch.cuda.is_available()}
    if torch.cuda.is_available():
        info["cuda_devices"] = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
    info["threads"] = torch.get_num_threads()
    return info


def collect_info() -> dict[str, object]:
    from shapebench.geometry.cache import default_cache_dir

    cache = default_cache_dir()
    return {
        "shapebench": __version__,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": package_versions(),
        "devices": torch_devices(),
        "cache_dir": str(cache) if cache is not None else None,
    }
