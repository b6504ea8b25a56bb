"""DiffusionNet descriptors (Sharp et al., ACM TOG 2022) trained for correspondence.

Modules: :mod:`.operators` (eigenpairs, tangent frames, gradient operator; numpy/scipy),
:mod:`.network` (the network, torch), :mod:`.training` (triplet and contrastive losses,
the training loop, torch) and :mod:`.descriptor` (the registered ``diffusionnet``
descriptor). Importing this package imports no torch: :class:`DiffusionNetDescriptor` is
loaded on first access. See docs/diffusionnet.md.
"""

from __future__ import annotations

from typing import Any

__all__ = ["DiffusionNetDescriptor"]


def __getattr__(name: str) -> Any:
    if name == "DiffusionNetDescriptor":
        from shapebench.descriptors.diffusionnet.descriptor import DiffusionNetDescriptor

        return DiffusionNetDescriptor
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
